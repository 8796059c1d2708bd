"""Convert a controller checkpoint (the layout of tests/reference/controller.py) into an orbax tree.

    python -m convert.controller IN.pth OUT_DIR [--force] [--wrapper-key KEY] [--set FIELD=VALUE ...]

OUT_DIR gets `controller/` (the orbax parameter tree) and `controller.json` (the ControllerConfig, the source
file name and its md5). Sizes are inferred from the tensor shapes; the fields a state dict cannot carry
(max_frames, max_waypoints, fps, the scales) are the ControllerConfig defaults unless given with --set.

The published `ctrl_head_v18/ctrl_best.pth` has an unpublished layout. t2mjax defines its own controller and
this converter reads that layout; the published file will fail here, listing its missing and unexpected
keys, until its layout is known. A file with the published name is md5-checked first.
"""

import argparse
import dataclasses
import json
import os
import sys

import numpy as np

from convert.output import refuse_existing, write_component
from convert.table import KeyConsumer
from convert.torch_io import KNOWN_MD5, load_state_dict, md5sum
from t2mjax import checkpoint
from t2mjax import controller as ctrl

PUBLISHED_NAME = "ctrl_head_v18/ctrl_best.pth"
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


def convert(in_path, out_dir, force=False, wrapper_key=None, **fields):
    """Convert, save to out_dir (staged, renamed at the end), reload and compare. Returns (cfg, params)."""
    out_dir = refuse_existing(out_dir, force)
    normalised = in_path.replace(os.sep, "/")
    expected_md5 = KNOWN_MD5[PUBLISHED_NAME] if normalised.endswith(PUBLISHED_NAME) else None
    state = load_state_dict(in_path, wrapper_key=wrapper_key, expected_md5=expected_md5)
    params = params_from_state_dict(state, what=in_path)
    cfg = infer_config(state, **fields)
    # Shapes that disagree with each other (e.g. a GRU input width that is not the sum of the projections).
    checkpoint.check_tree_matches(params, ctrl.param_shapes(cfg), in_path)

    manifest = {"config": cfg.to_dict(), "source": os.path.basename(in_path), "source_md5": md5sum(in_path),
                "num_parameters": ctrl.num_parameters(params)}
    write_component(out_dir, "controller", params, ctrl.param_shapes(cfg), "controller.json", manifest, force=force,
                    what=in_path)
    return cfg, params


def load(out_dir):
    """(cfg, params) from a converted (or trained) directory."""
    with open(os.path.join(out_dir, "controller.json")) as handle:
        cfg = ctrl.ControllerConfig.from_dict(json.load(handle)["config"])
    return cfg, checkpoint.restore_tree(os.path.join(out_dir, "controller"), ctrl.param_shapes(cfg))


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
    args = parser.parse_args(argv)
    try:
        cfg, params = convert(args.input, args.out_dir, args.force, args.wrapper_key, **_parse_fields(args.set))
    except (ValueError, FileExistsError, FileNotFoundError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 1
    print(f"wrote {args.out_dir}: {ctrl.num_parameters(params)} parameters, config {cfg.to_dict()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
