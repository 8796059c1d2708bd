"""t2mjax.text.clip on tiny configs: layer and end-to-end parity with OpenAI's clip/model.py, jit, shapes, errors."""

import dataclasses
import importlib.util
import pathlib

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import torch

from convert.clip import state_dict_to_variables
from t2mjax.core import buckets
from t2mjax.text import clip
from t2mjax.text.clip import CLIPTextConfig
from t2mjax.testing.configs import tiny_clip

pytestmark = pytest.mark.torch

TINY = tiny_clip()

CLIP_DIR = pathlib.Path(importlib.util.find_spec("clip").submodule_search_locations[0])
ATOL, RTOL = 2e-5, 1e-5


@pytest.fixture(scope="module")
def openai_model_module():
    # OpenAI's own model code, loaded by path (`import clip` pulls in torchvision, which is not installed).
    spec = importlib.util.spec_from_file_location("openai_clip_model", CLIP_DIR / "model.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _perturb(module, seed):
    # Default inits leave LayerNorms at 1/0 and biases at 0: noise makes a mapping slip visible.
    generator = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for parameter in module.parameters():
            parameter.add_(0.05 * torch.randn(parameter.shape, generator=generator))
    return module


def _random_ids(cfg, batch, seed):
    """Ids in [0, vocab - 2] with the highest id (the end token) at a random position per row."""
    rng = np.random.default_rng(seed)
    ids = rng.integers(0, cfg.vocab_size - 1, size=(batch, cfg.context_length))
    eot = rng.integers(1, cfg.context_length, size=batch)
    ids[np.arange(batch), eot] = cfg.vocab_size - 1
    ids[np.arange(cfg.context_length)[None] > eot[:, None]] = 0
    return ids.astype(np.int32)


@pytest.fixture(scope="module")
def tiny_openai(openai_model_module):
    torch.manual_seed(0)
    model = openai_model_module.CLIP(
        embed_dim=TINY.embed_dim, image_resolution=32, vision_layers=1, vision_width=64, vision_patch_size=16,
        context_length=TINY.context_length, vocab_size=TINY.vocab_size, transformer_width=TINY.width,
        transformer_heads=TINY.heads, transformer_layers=TINY.layers,
    )
    return _perturb(model.float().eval(), seed=1)


def test_quick_gelu_matches_openai(openai_model_module):
    x = np.linspace(-6, 6, 101, dtype=np.float32)
    expected = openai_model_module.QuickGELU()(torch.from_numpy(x)).numpy()
    np.testing.assert_allclose(np.asarray(clip.quick_gelu(x)), expected, atol=1e-6, rtol=1e-6)


def test_layer_norm_matches_torch_on_a_large_mean():
    x = (1000.0 + np.random.default_rng(0).normal(size=(4, 512))).astype(np.float32)
    expected = torch.nn.LayerNorm(512)(torch.from_numpy(x)).detach().numpy()
    module = clip.layer_norm(clip.VIT_B32, "ln")
    got = module.apply(module.init(jax.random.PRNGKey(0), x), x)
    np.testing.assert_allclose(np.asarray(got), expected, atol=1e-3, rtol=0)


@pytest.mark.slow
def test_residual_block_matches_openai(openai_model_module):
    width, heads, tokens = 64, 4, 10
    torch.manual_seed(2)
    mask = torch.full((tokens, tokens), float("-inf")).triu_(1)
    block = _perturb(openai_model_module.ResidualAttentionBlock(width, heads, attn_mask=mask).eval(), seed=3)
    sd = {k: v.detach().numpy() for k, v in block.state_dict().items()}
    dense = lambda name: {"kernel": sd[f"{name}.weight"].T, "bias": sd[f"{name}.bias"]}
    norm = lambda name: {"scale": sd[f"{name}.weight"], "bias": sd[f"{name}.bias"]}
    params = {
        "ln_1": norm("ln_1"),
        "attn": {
            "in_proj": {"kernel": sd["attn.in_proj_weight"].T, "bias": sd["attn.in_proj_bias"]},
            "out_proj": dense("attn.out_proj"),
        },
        "ln_2": norm("ln_2"),
        "mlp": {"c_fc": dense("mlp.c_fc"), "c_proj": dense("mlp.c_proj")},
    }
    x = np.random.default_rng(4).normal(size=(3, tokens, width)).astype(np.float32)
    with torch.no_grad():
        expected = block(torch.from_numpy(x).permute(1, 0, 2)).permute(1, 0, 2).numpy()  # OpenAI runs [N, B, D]
    cfg = dataclasses.replace(TINY, width=width, heads=heads)
    got = clip.ResidualAttentionBlock(cfg).apply({"params": params}, x)
    np.testing.assert_allclose(np.asarray(got), expected, atol=ATOL, rtol=RTOL)


def test_encode_text_matches_openai_encode_text(tiny_openai):
    sd = {k: v.detach().numpy() for k, v in tiny_openai.state_dict().items()}
    params, cfg, layout = state_dict_to_variables(sd, heads=TINY.heads)
    assert layout == "openai" and cfg == TINY
    ids = _random_ids(TINY, batch=5, seed=5)
    with torch.no_grad():
        expected = tiny_openai.encode_text(torch.from_numpy(ids).long()).numpy()
    got = clip.encode_text(params, cfg, ids)
    assert got.dtype == jnp.float32 and got.shape == (5, TINY.embed_dim)
    np.testing.assert_allclose(np.asarray(got), expected, atol=ATOL, rtol=RTOL)


def test_parameter_tree_mirrors_openai_names():
    shapes = clip.abstract(TINY)["params"]
    assert set(shapes) == {"token_embedding", "positional_embedding", "transformer", "ln_final", "text_projection"}
    assert set(shapes["transformer"]) == {f"resblocks_{i}" for i in range(TINY.layers)}
    block = shapes["transformer"]["resblocks_0"]
    assert block["attn"]["in_proj"]["kernel"].shape == (TINY.width, 3 * TINY.width)
    assert block["mlp"]["c_fc"]["kernel"].shape == (TINY.width, TINY.mlp_ratio * TINY.width)
    assert shapes["text_projection"].shape == (TINY.width, TINY.embed_dim)
    full = clip.abstract(clip.VIT_B32)
    count = sum(int(np.prod(leaf.shape)) for leaf in jax.tree_util.tree_leaves(full))
    block_count = (512 * 1536 + 1536) + (512 * 512 + 512) + 2 * 1024 + (512 * 2048 + 2048) + (2048 * 512 + 512)
    assert count == 49408 * 512 + 77 * 512 + 12 * block_count + 1024 + 512 * 512  # 63.4 M, 37.8 M of them in blocks


@pytest.mark.slow
@pytest.mark.usefixtures("users_compile_options")  # the 1e-6 tolerance holds for XLA's optimised program
def test_jit_equals_no_jit():
    params = clip.init(jax.random.PRNGKey(0), TINY)
    ids = _random_ids(TINY, batch=3, seed=6)
    jitted = clip.encode_text(params, TINY, ids)
    with jax.disable_jit():
        eager = clip.encode_text(params, TINY, ids)
    chex.assert_trees_all_close(jitted, eager, atol=1e-6, rtol=1e-6)


@pytest.mark.slow
def test_batch_padding_changes_nothing_and_new_captions_do_not_recompile():
    params = clip.init(jax.random.PRNGKey(1), TINY)
    ids = _random_ids(TINY, batch=7, seed=7)
    batched = np.asarray(clip.encode_text(params, TINY, ids))
    single = np.concatenate([np.asarray(clip.encode_text(params, TINY, ids[i : i + 1])) for i in range(7)])
    # Rows are independent; only the matmul blocking differs with the batch size (float rounding).
    np.testing.assert_allclose(batched, single, atol=1e-5, rtol=1e-5)
    compiled = clip._encode._cache_size()
    for seed, batch in [(8, 5), (9, 6), (10, 8), (11, 1)]:  # buckets 8 and 1 are compiled already
        clip.encode_text(params, TINY, _random_ids(TINY, batch=batch, seed=seed))
    assert clip._encode._cache_size() == compiled
    assert [buckets.power_of_two(b) for b in (1, 2, 3, 8, 9, 100)] == [1, 2, 4, 8, 16, 128]


@pytest.mark.slow
def test_tokens_after_the_end_token_do_not_matter_and_before_it_do():
    params = clip.init(jax.random.PRNGKey(2), TINY)
    ids = np.zeros((1, TINY.context_length), dtype=np.int32)
    ids[0, :5] = [1, 7, 9, 11, TINY.vocab_size - 1]
    base = np.asarray(clip.encode_text(params, TINY, ids))
    after, before = ids.copy(), ids.copy()
    after[0, 8] = 42
    before[0, 2] = 42
    np.testing.assert_array_equal(np.asarray(clip.encode_text(params, TINY, after)), base)  # causal mask
    assert np.abs(np.asarray(clip.encode_text(params, TINY, before)) - base).max() > 1e-3


def test_config_validation_and_round_trip():
    assert CLIPTextConfig.from_dict(TINY.to_dict()) == TINY
    assert hash(TINY) == hash(CLIPTextConfig.from_dict(TINY.to_dict()))
    with pytest.raises(ValueError, match="CLIPTextConfig.width: 64 must be divisible by heads = 3"):
        dataclasses.replace(TINY, heads=3)
    with pytest.raises(ValueError, match="CLIPTextConfig.layers: must be a positive int"):
        dataclasses.replace(TINY, layers=0)
    with pytest.raises(ValueError, match="CLIPTextConfig.matmul_precision"):
        dataclasses.replace(TINY, matmul_precision="fast")
    with pytest.raises(ValueError, match=r"unknown fields \['depth'\]"):
        CLIPTextConfig.from_dict({**TINY.to_dict(), "depth": 3})
