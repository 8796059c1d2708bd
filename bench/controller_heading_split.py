"""Measurement (not a test): a trained controller's held-out heading error and jitter, split by whether the
window's GT root travels (t2mjax.geometry.angles.travels) and by the clip's content label.

    .venv/bin/python -m bench.controller_heading_split --run runs/captured/controller --dataset runs/data/captured \
        [--corpus-facing] [--out figures.json]

The rows are the trainer's own held-out set (train/controller_eval.eval_sets: every window of the held-out
clips, sparse-trajectory waypoints) with the run's cached caption features. The heading error here is over
every window, the one the trainer reported before it left standing windows out, so the two parts show where
a median comes from.
"""

import argparse
import collections
import json
import sys

import numpy as np

from bench import controller_run
from t2mjax.geometry import angles, metrics
from t2mjax import controller as ctrl


def measure(run_dir, dataset_dir):
    run = controller_run.load(run_dir, dataset_dir)
    rows, dataset, T = run.rows, run.dataset, run.window
    out = ctrl.rollout(run.component.variables, run.component.config, rows["caption"], rows["waypoints"],
                       rows["mask"], T, num_steps=T)
    facing = (out.head + out.delta)[:, :T]
    heading = np.asarray(metrics.heading_error(facing, rows["facing"][:, :T]))
    jitter = np.asarray(metrics.jitter(facing))
    travels = np.asarray(angles.travels(rows["path"]))
    labels = {clip["id"]: clip.get("labels", {}).get("content", "?") for clip in dataset.clips}
    by_label = collections.defaultdict(list)
    for clip, error, moves in zip(run.clips, heading, travels):
        by_label[labels[clip]].append((error, moves))
    parts = {"all": np.ones_like(travels), "travelling": travels, "standing": ~travels}
    return {
        "window": T, "rows": int(len(heading)),
        "parts": {name: {"rows": int(sel.sum()), "heading_error_deg_median": float(np.median(heading[sel])),
                         "jitter_deg_per_frame_median": float(np.median(jitter[sel]))}
                  for name, sel in parts.items() if sel.any()},
        "by_content": {label: {"rows": len(values), "travelling_rows": int(sum(m for _, m in values)),
                               "heading_error_deg_median": float(np.median([e for e, _ in values]))}
                       for label, values in sorted(by_label.items())},
    }


def corpus_facing_vs_travel(dataset_dir, moving_step=0.01):
    """{content: median over clips of the median (facing - travel direction), deg, on frames stepping at least
    `moving_step` m}: the corpus' heading convention against its own root paths (0 when they agree)."""
    from t2mjax.geometry import motion
    from t2mjax.data import store

    dataset = store.MotionDataset(dataset_dir)
    by_label = collections.defaultdict(list)
    for position, clip in enumerate(dataset.clips):
        features = np.asarray(dataset.features(position), np.float32)
        ground = np.asarray(motion.root(features))[:, [0, 2]]
        facing = np.asarray(angles.psi_from_theta(motion.heading_angle(features)))[:-1]
        steps = np.diff(ground, axis=0)
        moving = np.linalg.norm(steps, axis=-1) >= moving_step
        if moving.sum() >= 5:
            travel = np.asarray(angles.path_angle(steps[:, 0], steps[:, 1]))
            offset = np.degrees(np.asarray(angles.wrap_angle(facing - travel)))[moving]
            by_label[clip.get("labels", {}).get("content", "?")].append(float(np.median(offset)))
    return {label: {"clips": len(values), "facing_minus_travel_deg_median": float(np.median(values))}
            for label, values in sorted(by_label.items())}


def main(argv=None):
    parser = argparse.ArgumentParser(prog="python -m bench.controller_heading_split", description=__doc__.split("\n")[0])
    parser.add_argument("--run", required=True, help="a controller run directory (train.controller --out)")
    parser.add_argument("--dataset", required=True, help="the dataset it was trained on")
    parser.add_argument("--out", default=None, help="write the figures as JSON here")
    parser.add_argument("--corpus-facing", action="store_true",
                        help="also the corpus' GT facing against its root's travel direction, per content")
    args = parser.parse_args(argv)
    figures = measure(args.run, args.dataset)
    if args.corpus_facing:
        figures["corpus_facing_vs_travel"] = corpus_facing_vs_travel(args.dataset)
        for label, part in figures["corpus_facing_vs_travel"].items():
            print(f"  corpus {label:17s} {part['clips']:4d} moving clips: facing - travel "
                  f"{part['facing_minus_travel_deg_median']:5.1f} deg (median)")
    for name, part in figures["parts"].items():
        print(f"{name:10s} {part['rows']:5d} windows: heading error {part['heading_error_deg_median']:6.1f} deg, "
              f"jitter {part['jitter_deg_per_frame_median']:.2f} deg/frame (medians)")
    for label, part in figures["by_content"].items():
        print(f"  {label:24s} {part['rows']:4d} windows ({part['travelling_rows']:4d} travel): heading error "
              f"{part['heading_error_deg_median']:6.1f} deg")
    if args.out:
        with open(args.out, "w") as handle:
            json.dump(figures, handle, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
