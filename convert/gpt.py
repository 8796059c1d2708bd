"""T2M-GPT Text2Motion_Transformer checkpoint ({'trans': state_dict}) -> orbax tree + GPTConfig.

Sizes come from the shapes: layers per half from the block indices, width from tok_emb, vocabulary from
tok_emb and head, clip width from cond_emb, block size from the sinusoid table, fc_rate from mlp.0. The
head count is not in any shape: it comes from --heads or a config file, else the model card's 8.

Skipped by name: every `attn.mask` (checked to be the causal triangle), the unused learned
`trans_base.pos_embedding.weight`, and `trans_base.pos_embed.embed` once it is checked to equal the
recomputed sinusoid. Tensors outside the T2M layout (the constraint-conditioning inputs the published body
may carry, zero-initialised and unused) are accepted only when all zero, and listed in the report; any
other unknown or missing key fails the conversion.

    python -m convert.gpt IN.pth OUT_DIR --heads 8 [--config gpt.json] [--force]

writes the component directory OUT_DIR (t2mjax.persistence.components; the conversion report in its meta).
"""

import argparse
import json
import os
import re
import sys

import numpy as np

from t2mjax.persistence.key_table import KeyConsumer
from convert.torch_io import KNOWN_MD5, TRUST_FLAG, load_state_dict, md5sum
from t2mjax.persistence import checkpoint, components
from t2mjax import gpt
from t2mjax.core import argtypes

DEFAULT_HEADS = 8  # the published body GPT's model card: "4 layers / 512 d / 8 heads"
SINUSOID_ATOL = 1e-5
_BLOCK_KEY = re.compile(r"^trans_(base|head)\.blocks\.(\d+)\.")


def _shape(state, key, what):
    if key not in state:
        raise ValueError(f"{what}: key {key} is missing, so the size it carries cannot be inferred")
    return tuple(np.shape(state[key]))


def infer_config(state, n_head, what="gpt checkpoint"):
    """GPTConfig from the state dict's shapes and the given head count."""
    blocks = {"base": set(), "head": set()}
    for key in state:
        match = _BLOCK_KEY.match(key)
        if match:
            blocks[match.group(1)].add(int(match.group(2)))
    for half, indices in blocks.items():
        if not indices or indices != set(range(len(indices))):
            raise ValueError(f"{what}: trans_{half}.blocks indices must be 0..n-1, got {sorted(indices)}")
    if len(blocks["base"]) != len(blocks["head"]):
        raise ValueError(
            f"{what}: trans_base has {len(blocks['base'])} blocks but trans_head has {len(blocks['head'])}; "
            "Text2Motion_Transformer builds num_layers in each half"
        )
    vocab_in, embed_dim = _shape(state, "trans_base.tok_emb.weight", what)
    vocab_out, _ = _shape(state, "trans_head.head.weight", what)
    if vocab_out != vocab_in - 1:
        raise ValueError(
            f"{what}: head has {vocab_out} outputs, tok_emb {vocab_in} rows; expected num_vq + 1 and num_vq + 2"
        )
    _, clip_dim = _shape(state, "trans_base.cond_emb.weight", what)
    block_size = _shape(state, "trans_base.pos_embed.embed", what)[0]
    hidden = _shape(state, "trans_base.blocks.0.mlp.0.weight", what)[0]
    if hidden % embed_dim:
        raise ValueError(f"{what}: mlp.0 has {hidden} outputs, not a multiple of embed_dim = {embed_dim}")
    return gpt.GPTConfig(
        num_vq=vocab_in - 2, embed_dim=embed_dim, clip_dim=clip_dim, block_size=block_size,
        num_layers=len(blocks["base"]), n_head=n_head, fc_rate=hidden // embed_dim,
    )


def _check_equal(consumer, key, expected, atol, what):
    """Mark a recomputable tensor consumed after checking it equals what t2mjax recomputes."""
    if not consumer.has(key):
        consumer.take(key)  # records it as missing
        return
    stored = np.asarray(consumer.state[key], np.float32)
    if stored.shape != expected.shape or not np.allclose(stored, expected, atol=atol, rtol=0):
        diff = "shape " + str(stored.shape) if stored.shape != expected.shape else f"max |diff| {np.abs(stored - expected).max():.3g}"
        raise ValueError(f"{what}: {key} differs from the recomputed table ({diff}); t2mjax would not reproduce it")
    consumer.ignore(key)


def _block(consumer, prefix, cfg, what):
    mask = np.tril(np.ones((cfg.block_size, cfg.block_size), np.float32))[None, None]
    _check_equal(consumer, f"{prefix}.attn.mask", mask, 0.0, what)
    return {
        "ln1": consumer.layer_norm(f"{prefix}.ln1"),
        "ln2": consumer.layer_norm(f"{prefix}.ln2"),
        "attn": {"qkv": consumer.fused_linear([f"{prefix}.attn.{name}" for name in ("query", "key", "value")]),
                 "proj": consumer.linear(f"{prefix}.attn.proj")},
        "mlp": {"0": consumer.linear(f"{prefix}.mlp.0"), "2": consumer.linear(f"{prefix}.mlp.2")},
    }


def convert_state_dict(state, n_head=DEFAULT_HEADS, what="gpt checkpoint"):
    """(variables, GPTConfig, report) from a Text2Motion_Transformer state dict of numpy arrays."""
    cfg = infer_config(state, n_head, what)
    consumer = KeyConsumer(state, what)
    base = {
        "tok_emb": consumer.embed("trans_base.tok_emb"),
        "cond_emb": consumer.linear("trans_base.cond_emb"),
    }
    head = {}
    for index in range(cfg.num_layers):
        base[f"blocks_{index}"] = _block(consumer, f"trans_base.blocks.{index}", cfg, what)
        head[f"blocks_{index}"] = _block(consumer, f"trans_head.blocks.{index}", cfg, what)
    head["ln_f"] = consumer.layer_norm("trans_head.ln_f")
    head["head"] = consumer.linear("trans_head.head", bias=False)
    consumer.ignore("trans_base.pos_embedding.weight")  # learned table the original never reads
    table = gpt.sinusoid_table(cfg.block_size, cfg.embed_dim)[:, None, :]
    _check_equal(consumer, "trans_base.pos_embed.embed", table, SINUSOID_ATOL, what)

    zero_extras = []
    for key in consumer.unexpected():
        if not np.any(np.asarray(state[key])):
            zero_extras.append(f"{key} {tuple(np.shape(state[key]))}")
            consumer.ignore(key)
    consumer.finish()  # fails on missing keys and on non-zero unknown tensors, listing them

    variables = {"params": {"trans_base": base, "trans_head": head}}
    checkpoint.check_tree_matches(variables, gpt.abstract(cfg), what)
    report = {
        "num_keys": len(state),
        "skipped_by_name": ["attn.mask (x%d, causal triangle verified)" % cfg.num_blocks,
                            "trans_base.pos_embedding.weight (unused in forward)",
                            "trans_base.pos_embed.embed (verified equal to the recomputed sinusoid)"],
        "ignored_all_zero": zero_extras,
    }
    return variables, cfg, report


def heads_from(heads, config_path):
    """The head count: --heads, else the config file's n_head, else DEFAULT_HEADS (with a notice)."""
    if heads is not None and config_path is not None:
        raise ValueError("heads: give --heads or --config, not both")
    if heads is not None:
        return heads, "--heads"
    if config_path is not None:
        with open(config_path) as handle:
            values = json.load(handle)
        values = values.get("config", values)
        if "n_head" not in values:
            raise ValueError(f"{config_path}: has no n_head field")
        return int(values["n_head"]), config_path
    return DEFAULT_HEADS, f"default {DEFAULT_HEADS} (model card); heads are not in the shapes"


def convert_file(in_path, out_dir, heads=None, config_path=None, force=False, trusted=False):
    """Convert into the component directory out_dir (staged, checked by reloading); returns (cfg, report)."""
    checkpoint.refuse_existing(out_dir, force)
    md5 = None
    for name, known in KNOWN_MD5.items():
        if os.path.abspath(in_path).endswith(os.sep + name) or os.path.basename(in_path) == name:
            md5 = known
    state = load_state_dict(in_path, wrapper_key="trans", expected_md5=md5, trusted=trusted)
    n_head, head_source = heads_from(heads, config_path)
    variables, cfg, report = convert_state_dict(state, n_head, what=in_path)
    report.update(source=os.path.basename(in_path), md5=md5 or md5sum(in_path), md5_verified=md5 is not None,
                  n_head_from=head_source)
    components.save(out_dir, "gpt", variables, cfg, {"conversion": report}, force=force)
    return cfg, report


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("checkpoint", help="the .pth file ({'trans': state_dict} or a bare state dict)")
    parser.add_argument("out_dir", help="output component directory")
    parser.add_argument("--heads", type=int, default=None, help=f"attention heads (default {DEFAULT_HEADS})")
    parser.add_argument("--config", default=None, help="a JSON file with n_head (a GPTConfig dict)")
    parser.add_argument("--force", action="store_true", help="overwrite an existing conversion")
    parser.add_argument(TRUST_FLAG, action="store_true", help="unpickle fully (only for files you trust)")
    args = parser.parse_args(argv)

    def run():
        cfg, report = convert_file(args.checkpoint, args.out_dir, args.heads, args.config, args.force,
                                   args.trust_checkpoint)
        print(json.dumps({"config": cfg.to_dict(), "conversion": report}, indent=2))
        if report["ignored_all_zero"]:
            print(f"note: {len(report['ignored_all_zero'])} all-zero tensors outside the T2M layout were ignored",
                  file=sys.stderr)

    return argtypes.exit_status(run)


if __name__ == "__main__":
    sys.exit(main())
