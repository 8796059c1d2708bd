"""Benchmark (not a test): the cost of refinement through the recompose (t2mjax.runtime.refine) per 200-frame clip.

The clip: 05_root_path on its own path scaled 1.5x, facing not following the body (tests/skate_cases.py, the
cleanup benchmark's clip), with waypoints on frames 0, 100 and 199 of that path. Jitted t2mjax.runtime.refine.refine
with the default objectives, at each batch size and step count: median ms per call after a warm-up, ms per
clip, and the XLA compilations each call made (the step count and the weights are traced, so only a new batch
size compiles). Writes a markdown table to --out (default bench/results/refine_cost.md).

    .venv/bin/python -m bench.refine [--batches 1 64] [--steps 50 200] [--repeats 3] [--out bench/results/refine_cost.md]
"""

import argparse
import os
import pathlib
import platform
import time

import jax
import jax.numpy as jnp
import numpy as np

from bench.timing import measure
from t2mjax.geometry import motion
from t2mjax.runtime import objectives, refine
from t2mjax import warp
from tests.skate_cases import load_clips, scaled_path_controls

REPO = pathlib.Path(__file__).resolve().parents[1]
SHARED = pathlib.Path(os.environ.get("T2MJAX_SHARED", REPO.parent / "shared"))
EXAMPLES = SHARED / "data" / "kimodo-soma30-examples"
FRAMES = 200
BACKEND_COMPILE_EVENT = "/jax/core/compile/backend_compile_duration"


class CompileEvents:
    def __init__(self):
        self.count = 0

    def __call__(self, event, duration_secs, **kwargs):
        if event == BACKEND_COMPILE_EVENT:
            self.count += 1


def placement(batch):
    body = load_clips(EXAMPLES, ["05_root_path"])[0]
    P, head, delta = (np.asarray(x) for x in scaled_path_controls(body, 1.5, "fixed"))
    P, head, delta = P[:FRAMES], head[:FRAMES], delta[:FRAMES]
    s_body, s_ctrl = warp.arc_length(motion.root(body)[:, (0, 2)]), warp.arc_length(P)
    valid = int(warp.valid_length(s_body, s_ctrl))
    tau = np.array(warp.a_warp(s_body, s_ctrl))
    tau[valid:] = tau[valid - 1]
    frames = np.array([0, 100, FRAMES - 1])
    waypoints = np.concatenate([frames[:, None], P[frames]], axis=1).astype(np.float32)
    one = refine.Placement(body=body, body_end=np.float32(len(body) - 1), P=P, head=head, delta=delta, tau=tau,
                           valid_len=np.int32(valid), waypoints=waypoints, mask=np.ones(3, bool))
    return jax.tree_util.tree_map(lambda x: jnp.asarray(np.broadcast_to(x, (batch,) + np.shape(x))), one), valid


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--batches", type=int, nargs="+", default=[1, 64])
    parser.add_argument("--steps", type=int, nargs="+", default=[50, 200])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--out", default=str(REPO / "bench" / "results" / "refine_cost.md"))
    args = parser.parse_args(argv)
    events = CompileEvents()
    jax.monitoring.register_event_duration_secs_listener(events)
    rows = []
    for batch in args.batches:
        inputs, valid = placement(batch)
        for steps in args.steps:
            before = events.count
            start = time.perf_counter()
            jax.block_until_ready(refine.refine(inputs, objectives.DEFAULT, steps).after)
            first_s = time.perf_counter() - start
            compiled = events.count - before
            stats = measure(lambda: jax.block_until_ready(refine.refine(inputs, objectives.DEFAULT, steps).after),
                            runs=args.repeats, warmup=0, budget_s=120)
            rows.append((batch, steps, stats["median_ms"], stats["median_ms"] / batch, stats["runs"], compiled, first_s))
            print(f"batch {batch:3d}, {steps:3d} steps: {stats['median_ms']:.0f} ms/call, "
                  f"{stats['median_ms'] / batch:.1f} ms/clip, {compiled} compilations on the first call ({first_s:.1f} s)")
    lines = ["# Refinement cost (bench/refine.py)", "",
             f"Command: `.venv/bin/python -m bench.refine --batches {' '.join(map(str, args.batches))} --steps "
             f"{' '.join(map(str, args.steps))} --repeats {args.repeats}`", "",
             f"- clip: 05_root_path on its own path scaled 1.5x, {FRAMES} frames ({valid} valid), default objectives "
             f"and options (path, timing, yaw free)",
             f"- jax {jax.__version__} on {jax.devices()[0].platform}, {os.cpu_count()} CPU cores "
             f"({platform.processor() or platform.machine()}), shared with other jobs: medians of {args.repeats} calls",
             "- compilations: XLA backend compilations during the first call of that row (jax.monitoring); the step "
             "count is traced, so a batch size compiles once for every step count", "",
             "| batch | steps | ms per call | ms per clip | timed calls | compilations | first call s |",
             "|---|---|---|---|---|---|---|"]
    lines += [f"| {b} | {s} | {ms:.0f} | {per:.1f} | {runs} | {c} | {first:.1f} |" for b, s, ms, per, runs, c, first in rows]
    pathlib.Path(args.out).write_text("\n".join(lines) + "\n", encoding="utf-8")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
