"""t2mjax body GPT variables -> T2M-GPT's `net_last.pth` ({'trans': state_dict} of Text2Motion_Transformer).

    python -m convert.export_gpt GPT_COMPONENT_DIR OUT.pth [--force] [--like ORIGINAL.pth]

The inverse of convert/gpt.py, with the keys and order of T2M_GPT_SPEC.md Appendix A / 2.3 so that the file
loads with strict=True into the original layout. Each block's fused `qkv` is split back into query, key and
value. The tensors t2mjax recomputes are written as the original holds them: every `attn.mask` as the causal
lower triangle (1, 1, block, block), `trans_base.pos_embed.embed` as the sinusoid (block, 1, D). The learned
`trans_base.pos_embedding.weight` is never read by the model; it is copied from `--like` (a checkpoint this
model was finetuned from) when given, else drawn N(0, 0.02) as the original's init leaves it.
"""

import argparse
import sys

import numpy as np

from convert.export_table import StateDictWriter, save_pth, split_dense
from t2mjax.persistence import checkpoint
from t2mjax import gpt
from t2mjax.core import argtypes

WRAPPER_KEY = "trans"
POS_EMBEDDING = "trans_base.pos_embedding.weight"


def _block(writer, prefix, params, cfg):
    writer.layer_norm(f"{prefix}.ln1", params["ln1"])
    writer.layer_norm(f"{prefix}.ln2", params["ln2"])
    writer.raw(f"{prefix}.attn.mask", np.tril(np.ones((cfg.block_size, cfg.block_size), np.float32))[None, None])
    # torch registers key, query, value in that order; the fused kernel's columns are q, k, v.
    query, key, value = split_dense(params["attn"]["qkv"], 3)
    writer.linear(f"{prefix}.attn.key", key)
    writer.linear(f"{prefix}.attn.query", query)
    writer.linear(f"{prefix}.attn.value", value)
    writer.linear(f"{prefix}.attn.proj", params["attn"]["proj"])
    writer.linear(f"{prefix}.mlp.0", params["mlp"]["0"])
    writer.linear(f"{prefix}.mlp.2", params["mlp"]["2"])


def state_dict(variables, cfg, pos_embedding=None, seed=0):
    """{torch key: float32 array} of `variables` ({'params': ...}) for config `cfg`.

    pos_embedding: the unused learned table (block_size, embed_dim) to write; None draws N(0, 0.02) from `seed`.
    """
    checkpoint.check_tree_matches(variables, gpt.abstract(cfg), "GPT export")
    if pos_embedding is None:
        pos_embedding = np.random.default_rng(seed).normal(0.0, gpt.INIT_STD, (cfg.block_size, cfg.embed_dim))
    elif np.shape(pos_embedding) != (cfg.block_size, cfg.embed_dim):
        raise ValueError(f"pos_embedding: expected shape ({cfg.block_size}, {cfg.embed_dim}), got "
                         f"{np.shape(pos_embedding)}")
    base, head = variables["params"]["trans_base"], variables["params"]["trans_head"]
    writer = StateDictWriter("GPT export")
    writer.embed("trans_base.tok_emb", base["tok_emb"])
    writer.linear("trans_base.cond_emb", base["cond_emb"])
    writer.raw(POS_EMBEDDING, pos_embedding)
    for index in range(cfg.num_layers):
        _block(writer, f"trans_base.blocks.{index}", base[f"blocks_{index}"], cfg)
    writer.raw("trans_base.pos_embed.embed", gpt.sinusoid_table(cfg.block_size, cfg.embed_dim)[:, None, :])
    for index in range(cfg.num_layers):
        _block(writer, f"trans_head.blocks.{index}", head[f"blocks_{index}"], cfg)
    writer.layer_norm("trans_head.ln_f", head["ln_f"])
    writer.linear("trans_head.head", head["head"], bias=False)
    return writer.state


def save(path, variables, cfg, pos_embedding=None, force=False):
    """Write `path` as train_t2m_trans.py saves: {'trans': state_dict}; returns the absolute path."""
    return save_pth(path, WRAPPER_KEY, state_dict(variables, cfg, pos_embedding), force=force)


def main(argv=None):
    from convert.torch_io import load_state_dict
    from t2mjax.persistence import components

    parser = argparse.ArgumentParser(prog="python -m convert.export_gpt", description=__doc__.split("\n\n")[0])
    parser.add_argument("component", help="a GPT component directory (component.json + params/)")
    parser.add_argument("out", help="the .pth file to write")
    parser.add_argument("--like", default=None, help=f"a T2M-GPT checkpoint to copy {POS_EMBEDDING} from")
    parser.add_argument("--force", action="store_true", help="overwrite `out`")
    args = parser.parse_args(argv)

    def run():
        loaded = components.load(args.component, kind="gpt")
        table = None
        if args.like is not None:
            like = load_state_dict(args.like, wrapper_key=WRAPPER_KEY)
            if POS_EMBEDDING not in like:
                raise ValueError(f"{args.like}: has no {POS_EMBEDDING}")
            table = like[POS_EMBEDDING]
        state = state_dict(loaded.variables, loaded.config, table)
        path = save_pth(args.out, WRAPPER_KEY, state, force=args.force)
        print(f"{args.component} -> {path} ({len(state)} keys)")

    return argtypes.exit_status(run)


if __name__ == "__main__":
    sys.exit(main())
