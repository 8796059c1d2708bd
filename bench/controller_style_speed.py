"""Measurement (not a test): a trained controller's walking speed per style label on held-out windows, against
the ground truth's, when the waypoints set the speed and when they leave it free.

    .venv/bin/python -m bench.controller_style_speed --run runs/captured/controller --dataset runs/data/captured \
        [--bundle runs/captured/bundle] [--out figures.json]

Rows: every window (the run's window and real_stride) of the held-out clips whose GT root travels at least
t2mjax.geometry.angles.MIN_TRAVEL, with the run's cached caption features. Two waypoint sets per window:
- timed: the trainer's held-out waypoints (sparse trajectory, train/controller_eval.eval_sets), whose frames fix
  how fast the path must go;
- free: only the start (frame 0 at the origin) and the GT's start heading, so the caption alone says how fast.
With --bundle, a third: the engine given no waypoint at all (each distinct caption of the style's windows, seed
0, one window long), where the body's own root is the path (docs/PIPELINE.md), so its speed is the body GPT's.
Speed is the mean ground speed (m/s) of the smoothed root (train.data.path_and_facing); per style, the mean over
its windows (captions) and the ratio to GT's.
"""

import argparse
import collections
import json
import sys

import numpy as np

from bench import controller_run
from t2mjax import controller as ctrl
from t2mjax.geometry import angles
from train import data, waypoints


def mean_speed(path_NT2, fps):
    """[N] mean ground speed (m/s) of each path."""
    steps = np.linalg.norm(np.diff(path_NT2, axis=1), axis=-1)
    return steps.sum(axis=1) / ((path_NT2.shape[1] - 1) / fps)


def _rollout_speed(component, caption, waypoints_NK3, mask, T, heading=None):
    out = ctrl.rollout(component.variables, component.config, caption, waypoints_NK3, mask, T, num_steps=T,
                       start_heading_B=heading)
    return mean_speed(np.asarray(out.P)[:, :T], component.config.fps)


def engine_speeds(bundle_dir, captions, T):
    """{caption: mean ground speed (m/s) of the engine's clip with no waypoint}, valid frames only."""
    import jax

    from t2mjax.geometry.constraints import ConstraintList
    from t2mjax.runtime.engine import Engine

    engine = Engine.load(bundle_dir)
    captions = sorted(set(captions))
    clips = engine.generate(captions, [ConstraintList.empty()] * len(captions), T,
                            [jax.random.PRNGKey(0)] * len(captions), min_batch=len(captions))
    speeds = {}
    for caption, clip in zip(captions, clips):
        path, _ = data.path_and_facing(clip.features[:max(int(clip.valid_len), 2)])
        speeds[caption] = float(mean_speed(path[None], engine.fps)[0])
    return speeds


def measure(run_dir, dataset_dir, bundle_dir=None):
    run = controller_run.load(run_dir, dataset_dir)
    rows, component, dataset, T = run.rows, run.component, run.dataset, run.window
    moving = np.asarray(angles.travels(rows["path"]))
    path, facing = np.asarray(rows["path"])[moving], np.asarray(rows["facing"])[moving]
    caption = np.asarray(rows["caption"])[moving]
    timed_waypoints, timed_mask = rows["waypoints"][moving], rows["mask"][moving]
    timed = _rollout_speed(component, caption, timed_waypoints, timed_mask, T)
    # Free: the trainer's free rows (train/controller_batches.py), the start waypoint and the GT start heading.
    start, start_mask = waypoints.start_only(timed_waypoints, timed_mask, path, np.ones(len(path), bool))
    free = _rollout_speed(component, caption, start, start_mask, T, waypoints.start_heading(path, facing))
    gt = mean_speed(path, component.config.fps)
    styles = {clip["id"]: clip.get("labels", {}).get("style", "?") for clip in dataset.clips}
    by_style = collections.defaultdict(list)
    for clip, text, row in zip(np.asarray(run.clips)[moving], caption, zip(gt, timed, free)):
        by_style[styles[clip]].append((text, *row))
    engine = engine_speeds(bundle_dir, caption, T) if bundle_dir else {}
    figures = {}
    for style, values in sorted(by_style.items()):
        gt_s, timed_s, free_s = (float(np.mean([value[i] for value in values])) for i in (1, 2, 3))
        figures[style] = {"windows": len(values), "gt_m_per_s": gt_s, "timed_m_per_s": timed_s,
                          "free_m_per_s": free_s, "timed_ratio": timed_s / gt_s, "free_ratio": free_s / gt_s}
        if engine:
            texts = sorted({value[0] for value in values})
            engine_s = float(np.mean([engine[text] for text in texts]))
            figures[style].update(engine_captions=len(texts), engine_m_per_s=engine_s, engine_ratio=engine_s / gt_s)
    return {"window": T, "travelling_windows": int(moving.sum()), "standing_windows": int((~moving).sum()),
            "by_style": figures}


def table(figures):
    engine = any("engine_m_per_s" in row for row in figures["by_style"].values())
    lines = ["| style | windows | GT m/s | timed m/s | timed / GT | free m/s | free / GT |"
             + (" engine, no waypoint: captions | m/s | / GT |" if engine else ""),
             "|---|---|---|---|---|---|---|" + ("---|---|---|" if engine else "")]
    for style, row in figures["by_style"].items():
        line = (f"| {style} | {row['windows']} | {row['gt_m_per_s']:.2f} | {row['timed_m_per_s']:.2f} | "
                f"{row['timed_ratio']:.2f} | {row['free_m_per_s']:.2f} | {row['free_ratio']:.2f} |")
        if engine:
            line += f" {row['engine_captions']} | {row['engine_m_per_s']:.2f} | {row['engine_ratio']:.2f} |"
        lines.append(line)
    return "\n".join(lines)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--run", required=True, help="a train.controller run directory")
    parser.add_argument("--dataset", required=True, help="the dataset the run was trained on")
    parser.add_argument("--bundle", help="also run this bundle's engine with no waypoint (the body's own speed)")
    parser.add_argument("--out", help="also write the figures as JSON here")
    args = parser.parse_args(argv)
    figures = measure(args.run, args.dataset, args.bundle)
    print(table(figures))
    if args.out:
        with open(args.out, "w", encoding="utf-8") as handle:
            json.dump(figures, handle, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
