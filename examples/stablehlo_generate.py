"""Run an exported first pass (+ follow-up rounds) with jax alone: no t2mjax import (docs/EXPORT.md).

    python examples/stablehlo_generate.py EXPORT_DIR REQUEST.npz OUT.npz [REQUEST.npz OUT.npz ...]

REQUEST.npz: a request file of t2mjax.export.request (caption features, padded waypoints, mask, T, keys).
OUT.npz: the pass's outputs after the follow-up rounds (features [B, T, 369], joints, valid_len, P, tau, ...).
"""

import json
import pathlib
import sys

import jax
import numpy as np
from jax import export


_LOADED = {}  # (export dir, file) -> the deserialised program, jitted: one compilation per bucket in a process


def _program(export_dir, name):
    if (export_dir, name) not in _LOADED:
        _LOADED[export_dir, name] = jax.jit(export.deserialize((export_dir / name).read_bytes()).call)
    return _LOADED[export_dir, name]


def generate(export_dir, request):
    """The engine's generate (cleanup=False) for the request's rows: the first pass, then rounds for the rows that
    need more."""
    export_dir = pathlib.Path(export_dir)
    manifest = json.loads((export_dir / "manifest.json").read_text())
    frames, count = int(request.pop("frames")), request["waypoints"].shape[1]
    entry = next((e for e in manifest["buckets"] if e["frames"] == frames and e["waypoints"] == count), None)
    if entry is None:
        raise SystemExit(f"request: no exported bucket for {frames} frames and {count} waypoints")
    request = {name: request[name] for name in entry["request"]}
    if (export_dir, "weights.npz") not in _LOADED:  # on the device once, as the engine holds them
        with np.load(export_dir / "weights.npz") as stored:
            _LOADED[export_dir, "weights.npz"] = [jax.device_put(stored[name]) for name, _, _ in manifest["weights"]]
    weights = _LOADED[export_dir, "weights.npz"]
    first, extend = _program(export_dir, entry["first_pass"]), _program(export_dir, entry["extend"])
    out = first(weights, request)
    rounds = np.zeros(request["T"].shape, np.int32)
    for round_index in range(1, manifest["follow_up_rounds"] + 1):
        grow = np.asarray(out["needs_more"])
        if not grow.any():
            break
        rounds += grow
        out = extend(weights, request, out, grow, np.int32(round_index))
    return {**{name: np.asarray(value) for name, value in out.items()}, "follow_up_rounds": rounds}


def main(argv):
    if len(argv) < 3 or len(argv) % 2 != 1:
        raise SystemExit(__doc__)
    for request_path, out_path in zip(argv[1::2], argv[2::2]):
        with np.load(request_path) as stored:
            request = dict(stored)
        np.savez(out_path, **generate(argv[0], request))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
