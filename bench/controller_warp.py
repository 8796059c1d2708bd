"""Benchmark (not a test): the A-warp rate of the `controller` system on the `t2mjax eval` cases.

For each case the window's body is A-warped onto the controller's path (as the controller system does);
the figure is the mean |dtau/dt - 1| over the frames within the body's travel: how much the path makes the
body play faster or slower than its own cadence (0: the body's own speed). Printed as the median over
cases per mode, beside the share of frames within the body's travel (valid).

    .venv/bin/python -m bench.controller_warp --dataset DIR --controller RUN/controller [--only-clips ID,ID]
"""

import argparse
import collections

import jax
import jax.numpy as jnp
import numpy as np

from t2mjax.text import caption_features
from t2mjax.geometry import motion
from t2mjax import warp
from t2mjax.data import store
from t2mjax.evaluation import batches, runner, systems
from t2mjax.evaluation import cases as cases_io


@jax.jit
def _rates(body_BF, frames_B, P_BF2):
    s_body = warp.arc_length(motion.root(body_BF)[..., (0, 2)])
    s_ctrl = warp.arc_length(P_BF2)
    tau = warp.a_warp(s_body, s_ctrl)
    s_end = jnp.take_along_axis(s_body, frames_B[:, None] - 1, axis=1)
    frames = jnp.arange(body_BF.shape[1])[None, :]
    valid = jnp.maximum(jnp.sum((s_ctrl <= s_end) & (frames < frames_B[:, None]), axis=1), 1)
    steps = frames[:, 1:] < valid[:, None]
    deviation = jnp.abs(jnp.diff(tau, axis=1) - 1.0)
    rate = jnp.sum(deviation * steps, axis=1) / jnp.maximum(jnp.sum(steps, axis=1), 1)
    return rate, valid / frames_B


def main(argv=None):
    parser = argparse.ArgumentParser(prog="python -m bench.controller_warp", description=__doc__.split("\n\n")[0])
    parser.add_argument("--dataset", required=True)
    parser.add_argument("--controller", required=True)
    parser.add_argument("--seeds", type=int, default=4)
    parser.add_argument("--only-clips", default=None, help="comma-separated clip ids (a run's held-out clips)")
    args = parser.parse_args(argv)
    dataset = store.MotionDataset(args.dataset)
    controller = runner.load_controller(args.controller)
    clips = None if args.only_clips is None else args.only_clips.split(",")
    cases = cases_io.build_cases(dataset, seeds=args.seeds, clips=clips)
    positions = cases_io.check_against(cases, dataset)
    path_fn = jax.jit(systems.controller_path, static_argnums=(1, 6))
    figures = collections.defaultdict(list)
    for chunk in batches.plan_chunks(cases, max(case.frames for case in cases), runner.DEFAULT_BATCH_SIZE):
        arrays = batches.chunk_arrays(chunk, cases, dataset, positions)
        members = list(chunk.cases) + [chunk.cases[0]] * (chunk.rows - len(chunk.cases))
        caption_BC = caption_features.controller_caption_features([cases[i].caption for i in members],
                                                                  controller.meta, controller.cfg.caption_dim)
        body_BF = systems.in_case_frame(jnp.asarray(arrays.body), jnp.asarray(arrays.canonical))
        P_BF2, _, _ = path_fn(controller.variables, controller.cfg, caption_BC, arrays.waypoints, arrays.mask,
                              arrays.frames, chunk.frames)
        rate, valid = jax.device_get(_rates(body_BF, jnp.asarray(arrays.frames), P_BF2))
        for row, index in enumerate(chunk.cases):
            for mode in (cases[index].mode, "overall"):
                figures[(mode, "rate")].append(float(rate[row]))
                figures[(mode, "valid")].append(float(valid[row]))
    modes = list(dict.fromkeys(case.mode for case in cases)) + ["overall"]
    print(f"{len(cases)} cases; median over cases of mean |dtau/dt - 1| (valid: share of frames in the body's travel)\n")
    print("| figure | " + " | ".join(modes) + " |\n" + "|---" * (len(modes) + 1) + "|")
    for name in ("rate", "valid"):
        print(f"| {name} | " + " | ".join(f"{np.median(figures[(mode, name)]):.3f}" for mode in modes) + " |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
