"""Benchmark (not a test): where the `controller` system's foot skate comes from, its path or its facing.

On the benchmark cases (8 clips x 5 modes x N seeds), the window's body is recomposed (A-warp) three ways:
- controller: the controller's path and facing (the `controller` system);
- controller path, body facing: the controller's path and travel heading, with the body's own facing offset
  (facing - travel) at the body frame the A-warp shows, as tests/skate_cases.py's "follow";
- GT path, controller facing: the window's own path, with the controller's facing offset.
Prints the mean foot skate (m/s, Kimodo's skate from predicted contacts) per mode, beside gt's.

    .venv/bin/python -m bench.eval_facing --dataset DIR --controller RUN/controller [--seeds 4]
"""

import argparse
import collections

import jax
import jax.numpy as jnp
import numpy as np

from t2mjax.text import caption_features
from t2mjax.geometry import metrics, motion
from t2mjax import warp
from t2mjax.data import store
from t2mjax.evaluation import batches, runner, systems
from t2mjax.evaluation import cases as cases_io

FPS = 30.0


def _interpolate_on_circle(angle_BF, tau_BF):
    unit = jnp.stack([jnp.cos(angle_BF), jnp.sin(angle_BF)], -1)
    lower = jnp.clip(jnp.floor(tau_BF).astype(jnp.int32), 0, angle_BF.shape[1] - 2)
    frac = (tau_BF - lower)[..., None]
    below = jnp.take_along_axis(unit, lower[..., None], axis=1)
    above = jnp.take_along_axis(unit, lower[..., None] + 1, axis=1)
    mixed = (1 - frac) * below + frac * above
    return jnp.arctan2(mixed[..., 1], mixed[..., 0])


@jax.jit
def _skates(body_BF, frames_B, P_BF2, head_BF, delta_BF):
    def skate(controls):
        features, valid = systems.recompose_on(body_BF, frames_B, *controls, FPS)
        return metrics.foot_skate(motion.features_to_joints(features), motion.contacts(features), FPS, valid_len=valid)

    own_P, own_head, own_delta = systems.own_path(body_BF)
    tau_BF = warp.a_warp(warp.arc_length(own_P), warp.arc_length(P_BF2))
    body_facing = _interpolate_on_circle(own_delta, tau_BF)
    return {"controller": skate((P_BF2, head_BF, delta_BF)),
            "controller path, body facing": skate((P_BF2, head_BF, body_facing)),
            "GT path, controller facing": skate((own_P, own_head, delta_BF)),
            "gt": metrics.foot_skate(motion.features_to_joints(body_BF), motion.contacts(body_BF), FPS,
                                     valid_len=frames_B)}


def main(argv=None):
    parser = argparse.ArgumentParser(prog="python -m bench.eval_facing", description=__doc__.split("\n\n")[0])
    parser.add_argument("--dataset", required=True)
    parser.add_argument("--controller", required=True)
    parser.add_argument("--seeds", type=int, default=4)
    args = parser.parse_args(argv)
    dataset = store.MotionDataset(args.dataset)
    controller = runner.load_controller(args.controller)
    cases = cases_io.build_cases(dataset, seeds=args.seeds)
    positions = cases_io.check_against(cases, dataset)
    path_fn = jax.jit(systems.controller_path, static_argnums=(1, 6))
    sums = collections.defaultdict(list)
    for chunk in batches.plan_chunks(cases, max(case.frames for case in cases), runner.DEFAULT_BATCH_SIZE):
        arrays = batches.chunk_arrays(chunk, cases, dataset, positions)
        members = list(chunk.cases) + [chunk.cases[0]] * (chunk.rows - len(chunk.cases))
        caption_BC = caption_features.controller_caption_features([cases[i].caption for i in members],
                                                                  controller.meta, controller.cfg.caption_dim)
        body_BF = systems.in_case_frame(jnp.asarray(arrays.body), jnp.asarray(arrays.canonical))
        paths = path_fn(controller.variables, controller.cfg, caption_BC, arrays.waypoints, arrays.mask,
                        arrays.frames, chunk.frames)
        skates = jax.device_get(_skates(body_BF, jnp.asarray(arrays.frames), *paths))
        for row, index in enumerate(chunk.cases):
            for name, values in skates.items():
                sums[(name, cases[index].mode)].append(float(values[row]))
                sums[(name, "overall")].append(float(values[row]))
    modes = list(dict.fromkeys(case.mode for case in cases)) + ["overall"]
    names = ["gt", "controller", "controller path, body facing", "GT path, controller facing"]
    print(f"{len(cases)} cases; foot skate m/s (mean over cases)\n")
    print("| recomposed with | " + " | ".join(modes) + " |\n" + "|---" * (len(modes) + 1) + "|")
    for name in names:
        print(f"| {name} | " + " | ".join(f"{np.mean(sums[(name, mode)]):.3f}" for mode in modes) + " |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
