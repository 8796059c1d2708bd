"""Where the skate by toe height of the engine's clips comes from (not a test; bench/results/refine_skate_sources.md).

    .venv/bin/python -m bench.refine_skate_sources --dataset runs/corpus-bandai [--every 5] [--steps 100]

Held-out takes of the captured corpus (one clip of every `every`-th content x style cell, sparse_trajectory,
seed 0, at most 128 frames: the cases of `t2mjax eval --per-cell 1 --max-frames 128`). The skate by height
(t2mjax.geometry.metrics.foot_skate_from_height) averages the toe speed over the (step, toe) pairs with the toe below
5 cm. Those pairs split into the ones the clip's own toe contact channel marks (the steps the cleanup pins) and
the others (a toe that is low while it swings, lifts off or lands): share x speed of each part, so that the
pooled mean is share_in x speed_in + share_out x speed_out. Refinement moves the whole body (path, timing, yaw);
the cleanup pins only the marked steps; neither changes how low a swinging toe is.
"""

import argparse
import pathlib
import re
import time

import jax
import jax.numpy as jnp
import numpy as np

from t2mjax.geometry import cleanup, metrics, motion, skeleton
from t2mjax.runtime import refine_clips
from t2mjax.data import store
from t2mjax.runtime.engine import Engine
from t2mjax.evaluation import cases as cases_io
from t2mjax.evaluation import labels, runner

REPO = pathlib.Path(__file__).resolve().parents[1]
TOE_CHANNELS = (1, 3)  # LeftToeBase, RightToeBase in the 369 contact channels
MAX_FRAMES = 128
DEFAULT_OUT = "bench/results/refine_skate_sources.md"


def _padded(rows):
    frames = max(len(row) for row in rows)
    out = np.zeros((len(rows), frames, motion.NUM_FEATURES), np.float32)
    for index, row in enumerate(rows):
        out[index, :len(row)], out[index, len(row):] = row, row[-1]
    return out


def sources(features_BT_, valid_B, fps):
    """Per-clip mean skate by height, and the pooled split of the toe-below-5-cm steps by the toe channel."""
    features_BT_ = jnp.asarray(features_BT_)
    joints = motion.features_to_joints(features_BT_)
    per_clip = float(np.mean(metrics.foot_skate_from_height(joints, fps, valid_len=jnp.asarray(valid_B))))
    toes = np.asarray(joints[..., skeleton.TOE_JOINTS, :])
    speed = np.linalg.norm(np.diff(toes, axis=1), axis=-1) * fps  # [B, T-1, 2], the metric's forward step
    steps = np.arange(toes.shape[1] - 1)[None, :] < (np.asarray(valid_B)[:, None] - 1)
    low = (toes[:, :-1, :, 1] < metrics.TOE_FLOOR_HEIGHT) & steps[..., None]
    marked = np.asarray(motion.contacts(features_BT_))[:, :-1][..., TOE_CHANNELS] > 0.5
    inside, outside = low & marked, low & ~marked
    return {"per_clip": per_clip, "pooled": float(speed[low].mean()), "low": float(low.sum() / (2 * steps.sum())),
            "share_in": float(inside.sum() / low.sum()), "speed_in": float(speed[inside].mean()),
            "share_out": float(outside.sum() / low.sum()), "speed_out": float(speed[outside].mean())}


def objective_means(refined_clips):
    """{objective: (unit, mean before, mean after)} over the clips, read from the report in their notes."""
    values = {}
    for clip in refined_clips:
        for line in clip.notes:
            found = re.fullmatch(r"refine (\w+): (\S+) -> (\S+) ?(.*)", line)
            if found:
                values.setdefault(found[1], (found[4], [], []))
                values[found[1]][1].append(float(found[2]))
                values[found[1]][2].append(float(found[3]))
    return {name: (unit, float(np.mean(before)), float(np.mean(after))) for name, (unit, before, after) in values.items()}


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--dataset", default="runs/corpus-bandai")
    parser.add_argument("--bundle", default=str(REPO / "t2mjax" / "weights" / "t2mjax-small"))
    parser.add_argument("--every", type=int, default=5, help="one clip of every N-th content x style cell")
    parser.add_argument("--steps", type=int, default=100)
    parser.add_argument("--skate-weight", type=float, default=None,
                        help="the foot_skate objective's weight (default: objectives.DEFAULT's)")
    parser.add_argument("--out", default=DEFAULT_OUT)
    args = parser.parse_args(argv)
    dataset = store.MotionDataset(args.dataset)
    fps = float(dataset.fps)
    chosen = labels.clips_per_cell(dataset, "test", 1)[::args.every]
    cases = cases_io.build_cases(dataset, ["sparse_trajectory"], 1, MAX_FRAMES, "test", chosen)
    engine = Engine.load(args.bundle)
    started = time.perf_counter()
    clips = engine.generate([c.caption for c in cases], [c.constraints for c in cases], [c.frames for c in cases],
                            [runner.case_key(c) for c in cases], cleanup=False)
    weights = {} if args.skate_weight is None else {"foot_skate": args.skate_weight}
    refined = engine.refine(clips, steps=args.steps, cleanup=False, weights=weights)
    valid = np.array([clip.valid_len for clip in clips], np.int32)
    placement = refine_clips.placements(engine, clips)
    body_valid = np.asarray(placement.body_end).astype(np.int32)[:len(clips)] + 1
    raw, after = _padded([c.features for c in clips]), _padded([c.features for c in refined])
    rows = {
        "gt": sources(_padded([np.asarray(dataset.features(dataset.position(c.clip)))[c.start:c.start + c.frames]
                               for c in cases]), np.array([c.frames for c in cases], np.int32), fps),
        "engine body on its own path (before placement)": sources(np.asarray(placement.body)[:len(clips)],
                                                                   body_valid, fps),
        "engine": sources(raw, valid, fps),
        "engine+cleanup": sources(cleanup.cleanup(jnp.asarray(raw), None, jnp.asarray(valid), fps=fps)[0], valid, fps),
        "engine+refine": sources(after, valid, fps),
        "engine+refine+cleanup": sources(cleanup.cleanup(jnp.asarray(after), None, jnp.asarray(valid), fps=fps)[0],
                                         valid, fps)}
    seconds = time.perf_counter() - started
    lines = ["# Where the engine's skate by toe height comes from (bench/refine_skate_sources.py)", "",
             f"Command: `.venv/bin/python -m bench.refine_skate_sources --dataset {args.dataset} --every {args.every} "
             f"--steps {args.steps}"
             + ("" if args.skate_weight is None else f" --skate-weight {args.skate_weight:g}")
             + ("" if args.out == DEFAULT_OUT else f" --out {args.out}") + "`", "",
             f"- {len(cases)} held-out takes of the captured corpus (one clip of every {args.every}th content x style "
             f"cell, sparse_trajectory, seed 0, {min(c.frames for c in cases)}-{max(c.frames for c in cases)} frames); "
             f"the default model {pathlib.Path(args.bundle).name}, refinement with the default objectives"
             f"{'' if args.skate_weight is None else f' (foot_skate weight {args.skate_weight:g})'}, "
             f"{args.steps} steps; jax {jax.__version__} on {jax.default_backend()}, {seconds:.0f} s",
             "- low: share of the valid (step, toe) pairs with the toe below 5 cm; marked: of those, the ones whose "
             "toe contact channel is on (what the cleanup pins); speeds are means over those pairs (m/s)", "",
             "| clips | skate by height m/s (per clip) | pooled m/s | low | marked share | marked speed | "
             "unmarked share | unmarked speed | unmarked share x speed |", "|---|---|---|---|---|---|---|---|---|"]
    for name, row in rows.items():
        lines.append(f"| {name} | {row['per_clip']:.3f} | {row['pooled']:.3f} | {row['low']:.3f} | "
                     f"{row['share_in']:.2f} | {row['speed_in']:.3f} | {row['share_out']:.2f} | {row['speed_out']:.3f} | "
                     f"{row['share_out'] * row['speed_out']:.3f} |")
    lines += ["", "Every objective of the refinement (means over the clips of each clip's report, measured on the "
              "refined recompose before the cleanup): path_change and timing_change are how far it moved the "
              "motion.", "", "| objective | unit | before | after |", "|---|---|---|---|"]
    lines += [f"| {name} | {unit} | {before:.4g} | {after:.4g} |"
              for name, (unit, before, after) in objective_means(refined).items()]
    kept = [int(re.search(r"kept step (\d+)", line)[1]) for clip in refined for line in clip.notes
            if line.startswith("refine: ")]
    lines += ["", f"Kept step (the step with each clip's lowest loss) of {args.steps}: median {np.median(kept):.0f}, "
              f"min {min(kept)}, max {max(kept)}; {sum(k >= args.steps - 5 for k in kept)} of {len(kept)} clips kept "
              f"one of the last 5 steps (their loss was still falling)."]
    pathlib.Path(args.out).write_text("\n".join(lines) + "\n", encoding="utf-8")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
