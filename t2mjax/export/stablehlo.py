"""The engine's first pass and follow-up round as StableHLO (jax.export), one pair per (frame, waypoint) bucket.

Axis letters: B batch (1, padded to the batch bucket), T frames, K waypoints, N tokens.

The weights are arguments (weights.npz, in the order of manifest["weights"]), not constants, so each file holds
the program only; inputs and outputs are dicts of arrays, so a reader needs jax alone (docs/EXPORT.md,
examples/stablehlo_generate.py).
"""

import json
import pathlib

import jax
import numpy as np
from jax import export

from t2mjax.core import buckets
from t2mjax.runtime import pipeline
from t2mjax.export.request import REQUEST_FIELDS

FORMAT = "t2mjax-stablehlo-1"
PASS_FIELDS = tuple(field.name for field in pipeline.PassOutput.__dataclass_fields__.values())


def frame_buckets(engine, frames=None):
    """The engine's frame buckets (all, or those asked for, each checked)."""
    every = sorted({buckets.frame_bucket(f, engine.max_frames) for f in buckets.FRAME_BUCKETS + (engine.max_frames,)})
    return _chosen("frames", every, frames)


def waypoint_buckets(engine, waypoints=None):
    every = sorted({buckets.waypoint_bucket(k, engine.max_waypoints)
                    for k in buckets.WAYPOINT_BUCKETS + (engine.max_waypoints,)})
    return _chosen("waypoints", every, waypoints)


def _chosen(field, every, asked):
    if asked is None:
        return every
    unknown = [value for value in asked if value not in every]
    if unknown:
        raise ValueError(f"{field}: {unknown} are not buckets of this bundle; its buckets are {every}")
    return sorted(set(asked))


def _request_specs(engine, waypoints):
    """ShapeDtypeStructs of the request dict for one bucket: what Engine._request would hand the pass."""
    padded = buckets.batch_bucket(1, engine.sharding.count)
    specs = {"caption": ((padded, engine.captions.width), np.float32),
             "waypoints": ((padded, waypoints, 3), np.float32),
             "mask": ((padded, waypoints), np.bool_), "T": ((padded,), np.int32), "keys": ((padded, 2), np.uint32)}
    if engine._own_controller_features:
        specs["controller_caption"] = ((padded, engine.configs["controller"].caption_dim), np.float32)
    return {name: jax.ShapeDtypeStruct(shape, dtype) for name, (shape, dtype) in specs.items()}


def _programs(engine, frames):
    spec = engine.spec(frames)
    treedef = jax.tree_util.tree_structure(engine.weights)

    def request_of(arrays):
        return pipeline.Request(**{field: arrays.get(field) for field in REQUEST_FIELDS})

    def first(weight_leaves, request):
        weights = jax.tree_util.tree_unflatten(treedef, weight_leaves)
        out = pipeline.first_pass(spec, weights, request_of(request))
        return {field: getattr(out, field) for field in PASS_FIELDS}

    def extend(weight_leaves, request, previous, grow_B, round_index):
        weights = jax.tree_util.tree_unflatten(treedef, weight_leaves)
        out = pipeline.extend(spec, weights, request_of(request), pipeline.PassOutput(**previous), grow_B, round_index)
        return {field: getattr(out, field) for field in PASS_FIELDS}

    return spec, jax.jit(first), jax.jit(extend)


def export_stablehlo(engine, out_dir, frames=None, waypoints=None, log=print):
    """Write first_pass / extend .stablehlo files per bucket, weights.npz and manifest.json into out_dir."""
    out = pathlib.Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    leaves = [np.asarray(leaf) for leaf in jax.tree_util.tree_leaves(engine.weights)]
    np.savez(out / "weights.npz", **{f"w{index:04d}": leaf for index, leaf in enumerate(leaves)})
    weight_specs = [jax.ShapeDtypeStruct(leaf.shape, leaf.dtype) for leaf in leaves]
    entries = []
    for T in frame_buckets(engine, frames):
        spec, first, extend = _programs(engine, T)
        for K in waypoint_buckets(engine, waypoints):
            request = _request_specs(engine, K)
            first_exported = export.export(first)(weight_specs, request)
            previous = jax.tree_util.tree_unflatten(first_exported.out_tree, first_exported.out_avals)
            grow = jax.ShapeDtypeStruct(request["T"].shape, np.bool_)
            extend_exported = export.export(extend)(weight_specs, request, previous, grow,
                                                    jax.ShapeDtypeStruct((), np.int32))
            names = {"first_pass": f"first_pass_T{T}_K{K}.stablehlo", "extend": f"extend_T{T}_K{K}.stablehlo"}
            (out / names["first_pass"]).write_bytes(first_exported.serialize())
            (out / names["extend"]).write_bytes(extend_exported.serialize())
            entries.append({"frames": T, "waypoints": K, **names,
                            "request": {n: [list(s.shape), str(s.dtype)] for n, s in request.items()}})
            log(f"stablehlo: T {T}, K {K}: {names['first_pass']}, {names['extend']}")
    manifest = {"format": FORMAT, "jax": jax.__version__, "follow_up_rounds": pipeline.FOLLOW_UP_ROUNDS,
                "max_frames": engine.max_frames, "outputs": list(PASS_FIELDS),
                "weights": [[f"w{i:04d}", list(leaf.shape), str(leaf.dtype)] for i, leaf in enumerate(leaves)],
                "buckets": entries}
    (out / "manifest.json").write_text(json.dumps(manifest, indent=1) + "\n")
    return manifest
