"""T2M-GPT VQ-VAE checkpoint (.pth) -> orbax tree + config JSON.

    python -m convert.vq vqvae.pth OUT_DIR [--force] [--no-md5-check | --md5 HASH]

Accepts `{'net': state_dict}` (how train_vq.py saves), a bare state dict, keys with or without `vqvae.`
(HumanVQVAE around VQVAE_251) and `module.` (DataParallel). Sizes come from the tensors' shapes
(VQConfig.from_state_dict); every key is consumed by the table below or the conversion fails listing missing and
unexpected keys. OUT_DIR is a component directory (t2mjax.persistence.components; the source file's name and md5 in its meta),
read back without torch by t2mjax.persistence.components.load.

md5: a file named `vqvae.pth` must be the published one (KNOWN_MD5) unless --no-md5-check; any other
name is converted as is, its md5 recorded, and reported as the published file when it happens to match.
`--md5 HASH` requires a given md5 whatever the name.
"""

import argparse
import json
import os
import sys

import jax
import numpy as np

from convert import torch_io
from t2mjax.persistence.key_table import KeyConsumer
from t2mjax.persistence import checkpoint, components
from t2mjax import vq
from t2mjax.core import argtypes

PUBLISHED_NAME = "vqvae.pth"
WRAPPER_KEY = "net"


def _resnet(consumer, prefix, cfg):
    return {
        f"model_{j}": {
            "conv1": consumer.conv1d(f"{prefix}.model.{j}.conv1"),
            "conv2": consumer.conv1d(f"{prefix}.model.{j}.conv2"),
        }
        for j in range(cfg.depth)
    }


def _table(consumer, cfg, p):
    """The mapping, torch key (after prefix `p`) -> Flax path, in the order of the spec's listing."""
    d = cfg.down_t
    encoder = {"model_0": consumer.conv1d(f"{p}encoder.model.0")}
    for i in range(2, 2 + d):
        encoder[f"model_{i}"] = {
            "layers_0": consumer.conv1d(f"{p}encoder.model.{i}.0"),
            "layers_1": _resnet(consumer, f"{p}encoder.model.{i}.1", cfg),
        }
    encoder[f"model_{2 + d}"] = consumer.conv1d(f"{p}encoder.model.{2 + d}")

    decoder = {"model_0": consumer.conv1d(f"{p}decoder.model.0")}
    for i in range(2, 2 + d):
        decoder[f"model_{i}"] = {
            "layers_0": _resnet(consumer, f"{p}decoder.model.{i}.0", cfg),
            # torch index 1 is the nn.Upsample: no weights
            "layers_2": consumer.conv1d(f"{p}decoder.model.{i}.2"),
        }
    decoder[f"model_{2 + d}"] = consumer.conv1d(f"{p}decoder.model.{2 + d}")
    decoder[f"model_{4 + d}"] = consumer.conv1d(f"{p}decoder.model.{4 + d}")

    params = {"encoder": encoder, "decoder": decoder}
    if cfg.quantizer == "orig":
        params["quantizer"] = consumer.embed(f"{p}quantizer.embedding")
        return {"params": params}
    return {"params": params, "vq_stats": {"codebook": consumer.raw(f"{p}quantizer.codebook")}}


def convert_state_dict(state, what="VQ-VAE checkpoint", **unstored):
    """{torch key: array} -> (variables, VQConfig), validated against the config's eval_shape tree.

    Keys may carry `vqvae.` and/or `module.`; errors name them as the file does.
    `unstored`: dilation_growth_rate / activation / mu when they are not T2M-GPT's defaults.
    """
    state = {key: np.asarray(value) for key, value in state.items()}
    cfg = vq.VQConfig.from_state_dict(state, **unstored)
    consumer = KeyConsumer(state, what)
    variables = _table(consumer, cfg, vq.key_prefix(state))
    consumer.finish()
    checkpoint.check_tree_matches(variables, vq.abstract(cfg), what)
    return variables, cfg


def check_md5(path, required_md5=None, check_published=True):
    """(md5, matches_published) for `path`; raises ValueError when a required md5 does not match."""
    actual = torch_io.md5sum(path)
    published = torch_io.KNOWN_MD5[PUBLISHED_NAME]
    if required_md5 is not None and actual != required_md5.lower():
        raise ValueError(f"{path}: md5 is {actual}, --md5 asked for {required_md5}")
    if required_md5 is None and check_published and os.path.basename(path) == PUBLISHED_NAME and actual != published:
        raise ValueError(
            f"{path}: md5 is {actual}, but the published {PUBLISHED_NAME} has {published}; the file is different "
            f"or damaged. To convert your own checkpoint of that name, pass --no-md5-check (or rename it)."
        )
    return actual, actual == published


def convert_file(path, out_dir, force=False, required_md5=None, check_published=True, trusted=False, **unstored):
    """Convert `path` into the component directory `out_dir` (staged, checked by reloading); (variables, cfg, meta)."""
    checkpoint.refuse_existing(out_dir, force)
    if not os.path.isfile(path):
        raise FileNotFoundError(f"{path}: checkpoint file not found")
    md5, is_published = check_md5(path, required_md5, check_published)
    state = torch_io.load_state_dict(path, wrapper_key=WRAPPER_KEY, trusted=trusted)
    variables, cfg = convert_state_dict(state, what=path, **unstored)
    meta = {"source": {"file": os.path.basename(path), "md5": md5, "published": is_published}}
    components.save(out_dir, "vq", variables, cfg, meta, force=force)
    return variables, cfg, meta


def _parser():
    parser = argparse.ArgumentParser(prog="python -m convert.vq", description=__doc__.split("\n\n")[0])
    parser.add_argument("checkpoint", help="the .pth file ({'net': state_dict} or a bare state dict)")
    parser.add_argument("out_dir", help="output component directory")
    parser.add_argument("--force", action="store_true", help="replace out_dir if it exists")
    md5 = parser.add_mutually_exclusive_group()
    md5.add_argument("--no-md5-check", action="store_true", help=f"convert a file named {PUBLISHED_NAME} that is not the published one")
    md5.add_argument("--md5", help="require this md5, whatever the file name")
    parser.add_argument("--dilation-growth-rate", type=int, default=3, help="not stored in the weights (default 3)")
    parser.add_argument("--activation", default="relu", choices=sorted(vq.ACTIVATIONS), help="not stored (default relu)")
    parser.add_argument("--mu", type=float, default=0.99, help="EMA decay, not stored (default 0.99)")
    parser.add_argument(torch_io.TRUST_FLAG, action="store_true", help="unpickle fully (only for files you trust)")
    return parser


def main(argv=None):
    args = _parser().parse_args(argv)

    def run():
        variables, cfg, meta = convert_file(
            args.checkpoint, args.out_dir, force=args.force, required_md5=args.md5,
            check_published=not args.no_md5_check, trusted=args.trust_checkpoint,
            dilation_growth_rate=args.dilation_growth_rate,
            activation=args.activation, mu=args.mu,
        )
        count = sum(int(np.prod(np.shape(leaf))) for leaf in jax.tree_util.tree_leaves(variables))
        source = meta["source"]
        status = f"the published {PUBLISHED_NAME}" if source["published"] else f"not the published {PUBLISHED_NAME}"
        print(f"{args.checkpoint}: md5 {source['md5']} ({status})")
        print(f"config: {json.dumps(cfg.to_dict())}")
        print(f"{count:,} values (weights and codebook) -> {os.path.abspath(args.out_dir)}")

    return argtypes.exit_status(run)


if __name__ == "__main__":
    sys.exit(main())
