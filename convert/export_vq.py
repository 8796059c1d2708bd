"""t2mjax VQ-VAE variables -> T2M-GPT's `vqvae.pth` ({'net': state_dict}, HumanVQVAE's `vqvae.` keys).

    python -m convert.export_vq VQ_COMPONENT_DIR OUT.pth [--force]

The inverse of convert/vq.py: the keys and shapes of T2M_GPT_SPEC.md 1.5 (input width from the config, 1.6),
in the order HumanVQVAE registers them, loading with strict=True into the original layout. The ema_reset
codebook becomes the `vqvae.quantizer.codebook` buffer; the EMA sums and counts are not saved (torch does not
keep them either). The orig quantizer writes `vqvae.quantizer.embedding.weight`.
"""

import argparse
import sys

from convert.export_table import StateDictWriter, save_pth
from t2mjax.persistence import checkpoint
from t2mjax import vq
from t2mjax.core import argtypes

WRAPPER_KEY = "net"
PREFIX = "vqvae."


def _resnet(writer, prefix, params, cfg):
    for j in range(cfg.depth):
        writer.conv1d(f"{prefix}.model.{j}.conv1", params[f"model_{j}"]["conv1"])
        writer.conv1d(f"{prefix}.model.{j}.conv2", params[f"model_{j}"]["conv2"])


def state_dict(variables, cfg, prefix=PREFIX):
    """{torch key: float32 array} of `variables` (training state or inference tree) for config `cfg`."""
    variables = vq.inference_variables(variables)
    checkpoint.check_tree_matches(variables, vq.abstract(cfg), "VQ-VAE export")
    writer = StateDictWriter("VQ-VAE export")
    d = cfg.down_t
    encoder, decoder = variables["params"]["encoder"], variables["params"]["decoder"]
    writer.conv1d(f"{prefix}encoder.model.0", encoder["model_0"])
    for i in range(2, 2 + d):
        writer.conv1d(f"{prefix}encoder.model.{i}.0", encoder[f"model_{i}"]["layers_0"])
        _resnet(writer, f"{prefix}encoder.model.{i}.1", encoder[f"model_{i}"]["layers_1"], cfg)
    writer.conv1d(f"{prefix}encoder.model.{2 + d}", encoder[f"model_{2 + d}"])
    writer.conv1d(f"{prefix}decoder.model.0", decoder["model_0"])
    for i in range(2, 2 + d):
        _resnet(writer, f"{prefix}decoder.model.{i}.0", decoder[f"model_{i}"]["layers_0"], cfg)
        writer.conv1d(f"{prefix}decoder.model.{i}.2", decoder[f"model_{i}"]["layers_2"])  # .1 is the Upsample
    writer.conv1d(f"{prefix}decoder.model.{2 + d}", decoder[f"model_{2 + d}"])
    writer.conv1d(f"{prefix}decoder.model.{4 + d}", decoder[f"model_{4 + d}"])
    if cfg.quantizer == "orig":
        writer.embed(f"{prefix}quantizer.embedding", variables["params"]["quantizer"])
    else:
        writer.raw(f"{prefix}quantizer.codebook", variables["vq_stats"]["codebook"])
    return writer.state


def save(path, variables, cfg, force=False):
    """Write `path` as train_vq.py saves: {'net': state_dict}; returns the absolute path."""
    return save_pth(path, WRAPPER_KEY, state_dict(variables, cfg), force=force)


def main(argv=None):
    from t2mjax.persistence import components

    parser = argparse.ArgumentParser(prog="python -m convert.export_vq", description=__doc__.split("\n\n")[0])
    parser.add_argument("component", help="a VQ component directory (component.json + params/)")
    parser.add_argument("out", help="the .pth file to write")
    parser.add_argument("--force", action="store_true", help="overwrite `out`")
    args = parser.parse_args(argv)

    def run():
        loaded = components.load(args.component, kind="vq")
        state = state_dict(loaded.variables, loaded.config)
        path = save_pth(args.out, WRAPPER_KEY, state, force=args.force)
        print(f"{args.component} -> {path} ({len(state)} keys)")

    return argtypes.exit_status(run)


if __name__ == "__main__":
    sys.exit(main())
