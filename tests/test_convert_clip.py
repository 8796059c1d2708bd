"""convert/clip.py: both checkpoint layouts -> orbax -> t2mjax.text.clip, against transformers and OpenAI in PyTorch.

The oracle is transformers' CLIPTextModelWithProjection with random weights. Its weights are also written in
OpenAI's layout, with a mapping written here independently of the converter, and checked by loading them into
OpenAI's own clip/model.py (strict) before anything is converted.
"""

import importlib.util
import os
import pathlib

import numpy as np
import pytest
import torch
import transformers

from convert import clip as convert_clip
from t2mjax.persistence import components
from t2mjax.text.clip import VIT_B32, encode_text
from t2mjax.text.tokenizer import tokenize

pytestmark = pytest.mark.torch

CLIP_DIR = pathlib.Path(importlib.util.find_spec("clip").submodule_search_locations[0])
PARITY_ATOL = 1e-4  # the bound on the max abs difference, fp32 on CPU

CAPTIONS = [
    "a person walks forward",
    "a man jogs in a circle and then stops",
    "someone waves with the right hand, twice!",
    "the person walks 3 steps back, turns 90° and sits down",
    "naïve café walk — “quoted” &amp; emoji 😀",
    "",
    "JUMPS",
    "a person slowly walks forward while swinging both arms, then turns to the left, " * 6,  # > 77 tokens
    "a person crawls",
    "stand still",
]


@pytest.fixture(scope="module")
def openai_model_module():
    spec = importlib.util.spec_from_file_location("openai_clip_model", CLIP_DIR / "model.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def hf_text_model(width, heads, layers, embed_dim, seed, with_vision=False):
    """transformers CLIP with random weights; eos_token_id 49407 pools at the first EOT (= the argmax of ids)."""
    text_config = dict(
        vocab_size=49408, hidden_size=width, intermediate_size=4 * width, num_hidden_layers=layers,
        num_attention_heads=heads, max_position_embeddings=77, hidden_act="quick_gelu", layer_norm_eps=1e-5,
        projection_dim=embed_dim, bos_token_id=49406, eos_token_id=49407, attention_dropout=0.0,
    )
    torch.manual_seed(seed)
    if with_vision:
        vision_config = dict(hidden_size=64, intermediate_size=128, num_hidden_layers=1, num_attention_heads=2,
                             image_size=32, patch_size=16, projection_dim=embed_dim)
        config = transformers.CLIPConfig(text_config=text_config, vision_config=vision_config, projection_dim=embed_dim)
        model = transformers.CLIPModel(config)
    else:
        model = transformers.CLIPTextModelWithProjection(transformers.CLIPTextConfig(**text_config))
    generator = torch.Generator().manual_seed(seed + 1)
    with torch.no_grad():  # the default init leaves LayerNorms at 1/0 and biases at 0; a mapping slip must show
        for name, parameter in model.named_parameters():
            if "norm" in name or name.endswith("bias"):
                parameter.add_(0.1 * torch.randn(parameter.shape, generator=generator))
    return model.eval()


def hf_features(model, ids):
    with torch.no_grad():
        input_ids = torch.from_numpy(ids).long()
        if isinstance(model, transformers.CLIPModel):
            pooled = model.text_model(input_ids=input_ids).pooler_output
            return model.text_projection(pooled).numpy()
        return model(input_ids=input_ids).text_embeds.numpy()


def openai_layout_from_hf(hf_state, layers):
    """transformers text-tower weights renamed/fused into OpenAI's CLIP layout (written from both sources)."""
    hf = {k: v.detach().clone() for k, v in hf_state.items()}
    out = {
        "token_embedding.weight": hf["text_model.embeddings.token_embedding.weight"],
        "positional_embedding": hf["text_model.embeddings.position_embedding.weight"],
        "ln_final.weight": hf["text_model.final_layer_norm.weight"],
        "ln_final.bias": hf["text_model.final_layer_norm.bias"],
        "text_projection": hf["text_projection.weight"].t().contiguous(),
    }
    renames = {"layer_norm1": "ln_1", "layer_norm2": "ln_2", "mlp.fc1": "mlp.c_fc", "mlp.fc2": "mlp.c_proj",
               "self_attn.out_proj": "attn.out_proj"}
    for i in range(layers):
        src, dst = f"text_model.encoder.layers.{i}.", f"transformer.resblocks.{i}."
        for hf_name, openai_name in renames.items():
            for kind in ("weight", "bias"):
                out[f"{dst}{openai_name}.{kind}"] = hf[f"{src}{hf_name}.{kind}"]
        for kind in ("weight", "bias"):
            out[f"{dst}attn.in_proj_{kind}"] = torch.cat([hf[f"{src}self_attn.{p}_proj.{kind}"] for p in "qkv"], dim=0)
    return out


def openai_model_from_hf(openai_model_module, hf_model, width, heads, layers, embed_dim):
    """OpenAI's CLIP (tiny image tower) carrying the transformers text weights; strict load proves the key set."""
    torch.manual_seed(0)
    model = openai_model_module.CLIP(
        embed_dim=embed_dim, image_resolution=32, vision_layers=1, vision_width=64, vision_patch_size=16,
        context_length=77, vocab_size=49408, transformer_width=width, transformer_heads=heads,
        transformer_layers=layers,
    ).float()
    state = {k: v for k, v in model.state_dict().items() if k.startswith("visual.") or k == "logit_scale"}
    state.update(openai_layout_from_hf(hf_model.state_dict(), layers))
    model.load_state_dict(state, strict=True)
    return model.eval()


def openai_features(model, ids):
    with torch.no_grad():
        return model.encode_text(torch.from_numpy(ids).long()).numpy()


def max_abs_diff(a, b):
    return float(np.abs(np.asarray(a, dtype=np.float64) - np.asarray(b, dtype=np.float64)).max())


@pytest.fixture(scope="module")
def ids():
    token_ids = tokenize(CAPTIONS)
    assert (token_ids[:, -1] == 49407).sum() == 1  # exactly one caption is truncated
    return token_ids


@pytest.fixture(scope="module")
def vit_b32(openai_model_module, ids, tmp_path_factory):
    """The full-size B/32 text tower, once: transformers oracle, its OpenAI-layout twin, and both files."""
    hf = hf_text_model(width=512, heads=8, layers=12, embed_dim=512, seed=0)
    openai = openai_model_from_hf(openai_model_module, hf, width=512, heads=8, layers=12, embed_dim=512)
    folder = tmp_path_factory.mktemp("vit_b32")
    hf_path = folder / "hf_clip_text.bin"
    torch.save(hf.state_dict(), hf_path)
    openai_state = openai.state_dict()
    for name, value in (("input_resolution", 224), ("context_length", 77), ("vocab_size", 49408)):
        openai_state[name] = torch.tensor(value)  # as in OpenAI's released archives
    openai_path = folder / "openai_clip.pt"
    torch.save(openai_state, openai_path)
    return {"hf": hf_features(hf, ids), "openai": openai_features(openai, ids), "hf_path": hf_path,
            "openai_path": openai_path, "folder": folder}


@pytest.mark.slow
def test_reference_models_agree(vit_b32):
    # OpenAI's model and transformers' model on the same weights: validates the test's own mapping.
    assert np.abs(vit_b32["hf"]).max() > 0.1
    np.testing.assert_allclose(vit_b32["openai"], vit_b32["hf"], atol=PARITY_ATOL, rtol=0)


@pytest.mark.slow
@pytest.mark.parametrize("source", ["hf_path", "openai_path"])
def test_vit_b32_parity_through_each_converter(vit_b32, ids, source):
    out = vit_b32["folder"] / f"converted_{source}"
    convert_clip.convert(str(vit_b32[source]), str(out))
    loaded = components.load(str(out), "clip")
    params, cfg = loaded.variables, loaded.config
    assert cfg == VIT_B32
    got = np.asarray(encode_text(params, cfg, ids))
    diff = max_abs_diff(got, vit_b32["hf"])
    print(f"ViT-B/32 {source}: max |jax - transformers| = {diff:.2e} over {len(CAPTIONS)} captions")
    np.testing.assert_allclose(got, vit_b32["hf"], atol=PARITY_ATOL, rtol=0)
    np.testing.assert_allclose(got, vit_b32["openai"], atol=PARITY_ATOL, rtol=0)


TINY = dict(width=128, heads=2, layers=2, embed_dim=64)  # heads = width // 64, the converter's default rule


@pytest.mark.slow
@pytest.mark.filterwarnings("ignore::torch.jit.TracerWarning")
@pytest.mark.filterwarnings("ignore:`torch.jit.:DeprecationWarning")  # the format OpenAI's file is in
def test_torchscript_archive(openai_model_module, ids, tmp_path):
    hf = hf_text_model(**TINY, seed=3)
    openai = openai_model_from_hf(openai_model_module, hf, **TINY)
    openai.register_buffer("input_resolution", torch.tensor(32))  # the released archives carry this int
    image = torch.zeros(1, 3, 32, 32)
    archive = torch.jit.trace(openai, (image, torch.from_numpy(ids[:2]).long()), check_trace=False)
    path = tmp_path / "ViT-tiny.pt"
    torch.jit.save(archive, str(path))
    assert convert_clip.is_torchscript_archive(str(path))
    params, cfg = convert_clip.convert(str(path), str(tmp_path / "out"))
    got = np.asarray(encode_text(params, cfg, ids))
    np.testing.assert_allclose(got, hf_features(hf, ids), atol=PARITY_ATOL, rtol=0)


def test_clip_model_directory_with_safetensors(ids, tmp_path):
    # 4 heads, not width // 64 = 2: the count must come from the directory's config.json.
    hf = hf_text_model(**{**TINY, "heads": 4}, seed=4, with_vision=True)
    hf.save_pretrained(tmp_path / "clip-model")
    assert (tmp_path / "clip-model" / "model.safetensors").is_file()
    state_keys = set(hf.state_dict())
    assert any(k.startswith("vision_model.") for k in state_keys) and "visual_projection.weight" in state_keys
    params, cfg = convert_clip.convert(str(tmp_path / "clip-model"), str(tmp_path / "out"))
    assert (cfg.width, cfg.heads, cfg.layers, cfg.embed_dim) == (128, 4, 2, 64)
    got = np.asarray(encode_text(params, cfg, ids))
    np.testing.assert_allclose(got, hf_features(hf, ids), atol=PARITY_ATOL, rtol=0)


@pytest.fixture(scope="module")
def tiny_hf_state():
    return {k: v.numpy() for k, v in hf_text_model(**TINY, seed=5).state_dict().items()}


def test_not_a_clip_text_tower_is_an_error(tmp_path):
    path = tmp_path / "vqvae.pth"
    torch.save({"vqvae.encoder.model.0.weight": torch.zeros(3, 3, 3), "vqvae.quantizer.codebook": torch.zeros(4)}, path)
    with pytest.raises(ValueError, match=r"not a CLIP text tower: it has neither 'token_embedding.weight'"):
        convert_clip.convert(str(path), str(tmp_path / "out"))
    assert not (tmp_path / "out").exists()


def test_text_model_without_projection_is_an_error(tiny_hf_state):
    state = {k: v for k, v in tiny_hf_state.items() if k != "text_projection.weight"}
    with pytest.raises(ValueError, match=r"not a CLIP text tower: key 'text_projection.weight' is missing"):
        convert_clip.state_dict_to_variables(state)


def test_missing_and_unexpected_keys_are_listed(tiny_hf_state):
    state = dict(tiny_hf_state)
    del state["text_model.final_layer_norm.bias"]
    state["text_model.encoder.layers.0.adapter.weight"] = np.zeros(3, dtype=np.float32)
    with pytest.raises(ValueError) as error:
        convert_clip.state_dict_to_variables(state)
    message = str(error.value)
    assert "missing keys (1): text_model.final_layer_norm.bias" in message
    assert "unexpected keys (1): text_model.encoder.layers.0.adapter.weight" in message


def test_wrong_shape_is_an_error(tiny_hf_state, tmp_path):
    state = dict(tiny_hf_state)
    state["text_model.encoder.layers.1.mlp.fc2.bias"] = np.zeros(5, dtype=np.float32)
    path = tmp_path / "bad.bin"
    torch.save({k: torch.from_numpy(v) for k, v in state.items()}, path)
    expected = r"does not match its config(.|\n)*resblocks_1.*c_proj.*bias.*\(5,\).*\(128,\)"
    with pytest.raises(ValueError, match=expected):
        convert_clip.convert(str(path), str(tmp_path / "out"))


def test_known_file_name_with_wrong_checksum_is_an_error(tmp_path):
    path = tmp_path / "ViT-B-32.pt"
    torch.save({"token_embedding.weight": torch.zeros(2, 2)}, path)
    with pytest.raises(ValueError, match="ViT-B-32.pt: sha256 is"):
        convert_clip.load_clip_state_dict(str(path))


def test_command_line_refuses_to_overwrite_without_force(tiny_hf_state, tmp_path, capsys):
    path = tmp_path / "tiny.bin"
    torch.save({k: torch.from_numpy(v) for k, v in tiny_hf_state.items()}, path)
    out = tmp_path / "clip"
    assert convert_clip.main([str(path), str(out)]) == 0
    assert sorted(os.listdir(out)) == ["component.json", "params"]
    assert convert_clip.main([str(path), str(out)]) == 1
    assert "already exists (pass --force" in capsys.readouterr().err
    assert convert_clip.main([str(path), str(out), "--force"]) == 0
    assert not [name for name in os.listdir(tmp_path) if name.startswith(".staging")]
