"""Convert a controller checkpoint (the layout of tests/reference/controller.py) into an orbax tree.

    python -m convert.controller IN.pth OUT_DIR [--force] [--wrapper-key KEY] [--set FIELD=VALUE ...]

OUT_DIR is a component directory (t2mjax.persistence.components; the source file name and md5 in its meta). Sizes are inferred from the tensor shapes; the fields a state dict cannot carry
(max_frames, max_waypoints, fps, the scales) are the ControllerConfig defaults unless given with --set.

The published `ctrl_head_v18/ctrl_best.pth` has an unpublished layout. t2mjax defines its own controller and
this converter reads that layout; the published file will fail here, listing its missing and unexpected
keys, until its layout is known. A file with the published name is md5-checked first.
"""

import argparse
import dataclasses
import os
import sys

import numpy as np

from t2mjax.persistence.key_table import KeyConsumer
from convert.torch_io import KNOWN_MD5, TRUST_FLAG, load_state_dict, md5sum
from t2mjax.persistence import checkpoint, components
from t2mjax import controller as ctrl
from t2mjax.core import argtypes

PUBLISHED_NAME = "ctrl_head_v18/ctrl_best.pth"
# The published controller reads the CLIP caption feature (model card: "the CLIP caption feature"); so does the
# layout this converter reads.
CAPTION_FEATURES = {"kind": "clip"}
MEMORY_LAYERS = ("embed", "query", "key", "value", "out")


def params_from_state_dict(state, what="controller"):
    """{'params': tree} from a torch state dict; raises listing missing and unexpected keys."""
    table = KeyConsumer(state, what)
    memory = {name: table.linear(f"memory.{name}") for name in MEMORY_LAYERS}
    params = {
        "caption_proj": table.linear("caption_proj"),
        "state_proj": table.linear("state_proj"),
        "next_proj": table.linear("next_proj"),
        "memory": memory,
        "gru": {
            "input_kernel": _transposed(table.raw("gru.weight_ih")),
            "hidden_kernel": _transposed(table.raw("gru.weight_hh")),
            "input_bias": table.raw("gru.bias_ih"),
            "hidden_bias": table.raw("gru.bias_hh"),
        },
        "head_hidden": table.linear("head_hidden"),
        "head_out": table.linear("head_out"),
    }
    table.finish()
    return {"params": params}


def _transposed(weight):
    return None if weight is None else np.ascontiguousarray(weight.T)


def infer_config(state, **fields):
    """ControllerConfig whose sizes match the tensors (call after params_from_state_dict succeeded)."""
    hidden = state["gru.weight_hh"].shape[1]
    next_inputs = state["next_proj.weight"].shape[1]
    if next_inputs % ctrl.SLOT_FEATURES:
        raise ValueError(f"next_proj.weight: {next_inputs} inputs is not a multiple of {ctrl.SLOT_FEATURES} per slot")
    sizes = dict(
        caption_dim=state["caption_proj.weight"].shape[1],
        caption_embed_dim=state["caption_proj.weight"].shape[0],
        hidden_dim=hidden,
        state_embed_dim=state["state_proj.weight"].shape[0],
        next_embed_dim=state["next_proj.weight"].shape[0],
        num_next=next_inputs // ctrl.SLOT_FEATURES,
        memory_dim=state["memory.embed.weight"].shape[0],
        memory_out_dim=state["memory.out.weight"].shape[0],
        head_hidden_dim=state["head_hidden.weight"].shape[0],
    )
    clash = sorted(set(sizes) & set(fields))
    if clash:
        raise ValueError(f"--set: {clash} are read from the tensor shapes and cannot be set")
    return ctrl.ControllerConfig(**{k: int(v) for k, v in sizes.items()}, **fields)


def convert(in_path, out_dir, force=False, wrapper_key=None, trusted=False, **fields):
    """Convert into the component directory out_dir (staged, checked by reloading). Returns (cfg, variables)."""
    checkpoint.refuse_existing(out_dir, force)
    normalised = in_path.replace(os.sep, "/")
    expected_md5 = KNOWN_MD5[PUBLISHED_NAME] if normalised.endswith(PUBLISHED_NAME) else None
    state = load_state_dict(in_path, wrapper_key=wrapper_key, expected_md5=expected_md5, trusted=trusted)
    variables = params_from_state_dict(state, what=in_path)
    cfg = infer_config(state, **fields)
    # Shapes that disagree with each other (e.g. a GRU input width that is not the sum of the projections).
    checkpoint.check_tree_matches(variables, ctrl.abstract(cfg), in_path)
    meta = {"source": {"file": os.path.basename(in_path), "md5": md5sum(in_path)},
            "num_parameters": ctrl.num_parameters(variables), "caption_features": CAPTION_FEATURES}
    components.save(out_dir, "controller", variables, cfg, meta, force=force)
    return cfg, variables


def _parse_fields(pairs):
    types = {f.name: f.type for f in dataclasses.fields(ctrl.ControllerConfig)}
    fields = {}
    for pair in pairs:
        name, _, value = pair.partition("=")
        if name not in types:
            raise ValueError(f"--set {pair}: unknown ControllerConfig field {name!r}")
        fields[name] = int(value) if types[name] in (int, "int") else float(value)
    return fields


def main(argv=None):
    parser = argparse.ArgumentParser(prog="python -m convert.controller", description=__doc__.split("\n\n")[0])
    parser.add_argument("input", help="controller .pth (a state dict, or wrapped: see --wrapper-key)")
    parser.add_argument("out_dir")
    parser.add_argument("--force", action="store_true", help="overwrite out_dir")
    parser.add_argument("--wrapper-key", default=None, help="unwrap {KEY: state_dict} checkpoints")
    parser.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                        help="a ControllerConfig field the tensors do not carry (max_frames, fps, ...)")
    parser.add_argument(TRUST_FLAG, action="store_true", help="unpickle fully (only for files you trust)")
    args = parser.parse_args(argv)

    def run():
        cfg, params = convert(args.input, args.out_dir, args.force, args.wrapper_key, args.trust_checkpoint,
                              **_parse_fields(args.set))
        print(f"wrote {args.out_dir}: {ctrl.num_parameters(params)} parameters, config {cfg.to_dict()}")

    return argtypes.exit_status(run)


if __name__ == "__main__":
    sys.exit(main())
