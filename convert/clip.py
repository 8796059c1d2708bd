"""CLIP text tower checkpoints -> an orbax tree of t2mjax.text.clip parameters.

Two layouts are read, both found by their keys:
- OpenAI (`ViT-B-32.pt`, a TorchScript archive, or a plain state dict of `clip.model.CLIP`): `token_embedding`,
  `positional_embedding`, `transformer.resblocks.N.attn.in_proj_*` (fused q/k/v), `ln_1`, `mlp.c_fc`,
  `mlp.c_proj`, `ln_2`, `ln_final`, `text_projection` (D x E, applied as x @ P).
- transformers (`CLIPModel` / `CLIPTextModelWithProjection`, a .bin/.pt state dict, a .safetensors file or a
  model directory): `text_model.embeddings.*`, `text_model.encoder.layers.N.self_attn.{q,k,v,out}_proj`,
  `layer_norm1/2`, `mlp.fc1/fc2`, `text_model.final_layer_norm`, `text_projection.weight` (a Linear: E x D).

Only the text tower is kept. Image-tower and bookkeeping keys are ignored by name (IGNORED_PREFIXES,
IGNORED_KEYS); every other key must be consumed, or the conversion fails listing missing and unexpected keys.
Sizes come from the shapes. The head count is not in the weights: it is `--heads`, else a transformers model
directory's config.json, else `width // 64` (the rule of OpenAI's `build_model`; 8 for ViT-B/32).

    python -m convert.clip IN OUT_DIR [--force] [--heads H]

OUT_DIR is a component directory (t2mjax.persistence.components; the source file's name, layout and md5 in its meta).
"""

import argparse
import json
import os
import re
import sys
import warnings
import zipfile

import numpy as np

from t2mjax.persistence.key_table import KeyConsumer
from convert.torch_io import load_state_dict, md5sum
from t2mjax.persistence import checkpoint, components
from t2mjax.text.clip import CLIPTextConfig
from t2mjax.core import argtypes

# OpenAI publishes sha256s (in the download URL that clip.load checks), not md5s.
KNOWN_SHA256 = {"ViT-B-32.pt": "40d365715913c9da98579312b702a82c18be219cc2a73407c4526f58eba950af"}

IGNORED_PREFIXES = ("visual.", "vision_model.")
IGNORED_KEYS = (
    "logit_scale",
    "visual_projection.weight",
    # plain ints saved in OpenAI's TorchScript archives (build_model deletes them too)
    "input_resolution",
    "context_length",
    "vocab_size",
    # transformers' position-id buffers: arange(context_length), recomputed
    "text_model.embeddings.position_ids",
    "vision_model.embeddings.position_ids",
)
OPENAI_MARKER = "token_embedding.weight"
HF_MARKER = "text_model.embeddings.token_embedding.weight"
HF_CHECKPOINT_FILES = ("model.safetensors", "pytorch_model.bin")


def is_torchscript_archive(path):
    """TorchScript zips hold `constants.pkl` and `code/`; torch.save zips hold only `data.pkl` and tensors."""
    if not zipfile.is_zipfile(path):
        return False
    with zipfile.ZipFile(path) as archive:
        return any(name.endswith("/constants.pkl") for name in archive.namelist())


def _load_torchscript(path):
    import torch  # converters only

    # torch.load refuses TorchScript with weights_only=True; jit.load runs no pickled Python, only the
    # archive's TorchScript, and nothing of the module is called here but state_dict().
    with warnings.catch_warnings():  # "jit.load is deprecated": it is still the only reader of these files
        warnings.simplefilter("ignore", DeprecationWarning)
        module = torch.jit.load(path, map_location="cpu")
    state = {}
    for key, value in module.state_dict().items():
        name = key[len("module."):] if key.startswith("module.") else key
        value = value.detach().cpu()
        state[name] = value.float().numpy() if value.is_floating_point() else value.numpy()
    return state


def resolve_checkpoint(path):
    """A transformers model directory -> its weights file; any other path as it is."""
    if os.path.isdir(path):
        for name in HF_CHECKPOINT_FILES:
            candidate = os.path.join(path, name)
            if os.path.isfile(candidate):
                return candidate
        raise FileNotFoundError(f"{path}: a directory, but it holds none of {', '.join(HF_CHECKPOINT_FILES)}")
    if not os.path.isfile(path):
        raise FileNotFoundError(f"{path}: checkpoint file not found")
    return path


def heads_from_model_directory(path):
    """`num_attention_heads` of the text tower from a transformers model directory's config.json, else None."""
    config_path = os.path.join(path, "config.json")
    if not (os.path.isdir(path) and os.path.isfile(config_path)):
        return None
    with open(config_path) as handle:
        config = json.load(handle)
    heads = config.get("text_config", config).get("num_attention_heads")
    return None if heads is None else int(heads)


def load_clip_state_dict(path, trusted=False):
    """{key: np.ndarray} from a TorchScript archive, a .safetensors file or a torch state dict."""
    path = resolve_checkpoint(path)
    expected = KNOWN_SHA256.get(os.path.basename(path))
    if expected is not None:
        actual = checkpoint.file_hash(path)
        if actual != expected:
            raise ValueError(f"{path}: sha256 is {actual}, expected {expected} (a different or damaged file)")
    if path.endswith(".safetensors"):
        from safetensors.numpy import load_file

        return dict(load_file(path))
    if is_torchscript_archive(path):
        return _load_torchscript(path)
    return load_state_dict(path, trusted=trusted)


def detect_layout(state, what):
    for marker, layout in ((OPENAI_MARKER, "openai"), (HF_MARKER, "transformers")):
        if marker in state:
            if np.ndim(state[marker]) != 2:
                raise ValueError(
                    f"{what}: not a CLIP text tower: {marker!r} has shape {np.shape(state[marker])}, "
                    "expected (vocab, width)"
                )
            return layout
    shown = ", ".join(sorted(state)[:8]) + (", ..." if len(state) > 8 else "")
    raise ValueError(
        f"{what}: not a CLIP text tower: it has neither {OPENAI_MARKER!r} (OpenAI layout) nor {HF_MARKER!r} "
        f"(transformers layout); its {len(state)} keys begin {shown}"
    )


def _count_layers(state, pattern, what):
    indices = {int(m.group(1)) for key in state if (m := re.match(pattern, key))}
    if not indices:
        raise ValueError(f"{what}: not a CLIP text tower: no transformer layers (keys matching {pattern!r})")
    return max(indices) + 1  # a gap in the numbering then shows up as missing keys


def infer_config(state, layout, what, heads=None):
    """The CLIPTextConfig the shapes imply; `heads` defaults to width // 64 (OpenAI's rule)."""
    if layout == "openai":
        vocab_size, width = state["token_embedding.weight"].shape
        context = _shape(state, "positional_embedding", what)[0]
        embed_dim = _shape(state, "text_projection", what)[1]
        hidden = _shape(state, "transformer.resblocks.0.mlp.c_fc.weight", what)[0]
        layers = _count_layers(state, r"transformer\.resblocks\.(\d+)\.", what)
    else:
        vocab_size, width = state[HF_MARKER].shape
        context = _shape(state, "text_model.embeddings.position_embedding.weight", what)[0]
        embed_dim = _shape(state, "text_projection.weight", what)[0]
        hidden = _shape(state, "text_model.encoder.layers.0.mlp.fc1.weight", what)[0]
        layers = _count_layers(state, r"text_model\.encoder\.layers\.(\d+)\.", what)
    if hidden % width:
        raise ValueError(f"{what}: MLP width {hidden} is not a multiple of the model width {width}")
    heads = width // 64 if heads is None else heads
    return CLIPTextConfig(
        vocab_size=int(vocab_size), context_length=int(context), width=int(width), heads=int(heads),
        layers=int(layers), embed_dim=int(embed_dim), mlp_ratio=int(hidden // width),
    )


def _shape(state, key, what):
    if key not in state:
        raise ValueError(f"{what}: not a CLIP text tower: key {key!r} is missing")
    return state[key].shape


def _transposed(array):
    return None if array is None else array.T


def _consume_ignored(table):
    for key in list(table.state):
        if key.startswith(IGNORED_PREFIXES) or key in IGNORED_KEYS:
            table.ignore(key)


def openai_params(table, cfg):
    blocks = {}
    for index in range(cfg.layers):
        prefix = f"transformer.resblocks.{index}."
        blocks[f"resblocks_{index}"] = {
            "ln_1": table.layer_norm(prefix + "ln_1"),
            "attn": {
                "in_proj": {
                    "kernel": _transposed(table.take(prefix + "attn.in_proj_weight")),
                    "bias": table.take(prefix + "attn.in_proj_bias"),
                },
                "out_proj": table.linear(prefix + "attn.out_proj"),
            },
            "ln_2": table.layer_norm(prefix + "ln_2"),
            "mlp": {"c_fc": table.linear(prefix + "mlp.c_fc"), "c_proj": table.linear(prefix + "mlp.c_proj")},
        }
    return {
        "token_embedding": table.embed("token_embedding"),
        "positional_embedding": table.raw("positional_embedding"),
        "transformer": blocks,
        "ln_final": table.layer_norm("ln_final"),
        "text_projection": table.raw("text_projection"),
    }


def transformers_params(table, cfg):
    blocks = {}
    for index in range(cfg.layers):
        prefix = f"text_model.encoder.layers.{index}."
        attention = prefix + "self_attn."
        blocks[f"resblocks_{index}"] = {
            "ln_1": table.layer_norm(prefix + "layer_norm1"),
            "attn": {
                "in_proj": table.fused_linear([attention + f"{name}_proj" for name in "qkv"]),
                "out_proj": table.linear(attention + "out_proj"),
            },
            "ln_2": table.layer_norm(prefix + "layer_norm2"),
            "mlp": {"c_fc": table.linear(prefix + "mlp.fc1"), "c_proj": table.linear(prefix + "mlp.fc2")},
        }
    return {
        "token_embedding": table.embed("text_model.embeddings.token_embedding"),
        "positional_embedding": table.raw("text_model.embeddings.position_embedding.weight"),
        "transformer": blocks,
        "ln_final": table.layer_norm("text_model.final_layer_norm"),
        # a Linear (E, D) computing x W^T: OpenAI's P is W^T
        "text_projection": _transposed(table.take("text_projection.weight")),
    }


def state_dict_to_variables(state, what="CLIP checkpoint", heads=None):
    """(variables, cfg, layout) from a CLIP state dict of either layout; fails listing unconsumed keys."""
    layout = detect_layout(state, what)
    cfg = infer_config(state, layout, what, heads=heads)
    table = KeyConsumer(state, f"{what} ({layout} layout CLIP text tower)")
    _consume_ignored(table)
    params = (openai_params if layout == "openai" else transformers_params)(table, cfg)
    table.finish()
    return {"params": params}, cfg, layout


def convert(source_path, out_dir, force=False, heads=None, trusted=False):
    """Convert `source_path` into the component directory `out_dir`; returns (variables, cfg) as restored."""
    checkpoint.refuse_existing(out_dir, force)
    source = resolve_checkpoint(source_path)
    if heads is None:
        heads = heads_from_model_directory(source_path)
    variables, cfg, layout = state_dict_to_variables(load_clip_state_dict(source, trusted), what=source, heads=heads)
    meta = {"source": {"file": os.path.basename(source), "md5": md5sum(source)}, "layout": layout}
    saved = components.save(out_dir, "clip", variables, cfg, meta, force=force)
    return saved.variables, cfg


def main(argv=None):
    parser = argparse.ArgumentParser(prog="python -m convert.clip", description="CLIP text tower -> orbax tree")
    parser.add_argument(
        "checkpoint", help="ViT-B-32.pt (OpenAI), a transformers CLIP .bin/.safetensors, or its model directory"
    )
    parser.add_argument("out_dir", help="output component directory")
    parser.add_argument("--force", action="store_true", help="overwrite out_dir if it exists")
    parser.add_argument("--heads", type=int, default=None, help="attention heads (default: width // 64)")
    parser.add_argument("--trust-checkpoint", action="store_true", help="unpickle fully (only for files you trust)")
    args = parser.parse_args(argv)

    def run():
        _, cfg = convert(args.checkpoint, args.out_dir, force=args.force, heads=args.heads, trusted=args.trust_checkpoint)
        print(f"wrote {args.out_dir}: {json.dumps(cfg.to_dict())}")

    return argtypes.exit_status(run)


if __name__ == "__main__":
    sys.exit(main())
