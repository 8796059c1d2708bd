"""Benchmark (not a test): the default model's must-show figures (issue 18), written to bench/results.

Axis letters: T frames, J joints, K waypoints.

Cases: the model card's S-curve (its caption, waypoints (0, 0, 0), (100, 1.5, 4), (199, 0, 8), 200 frames), the
README's main job (the same path, "a person walks forward"), and each shared clip's caption with waypoints
drawn from that clip's own smoothed root (t2mjax eval's sparse_trajectory mode, seed 0, at most 300 frames).
Each case is generated once without and once with the foot cleanup (same key) and scored with t2mjax eval's
own scoring (t2mjax.evaluation.scoring): waypoint error (pelvis to target at every waypoint but frame 0's),
foot skate and contact consistency. Bone lengths: the mean |generated - rest| length over the 29 bones and the
valid frames, against the packaged somaskel30 rest pose; the clips' own joints give the reference figure.

    .venv/bin/python -m bench.default_model --dataset runs/data/shared [--bundle DIR] \
        [--out bench/results/default_model]
"""

import argparse
import json
import pathlib
import sys
import time

import jax
import numpy as np

from t2mjax.geometry import constraints, motion, skeleton
from t2mjax.persistence import default_model
from t2mjax.data import store
from t2mjax.runtime.engine import Engine
from t2mjax.evaluation import cases as cases_io
from t2mjax.evaluation import scoring

CARD_CAPTION = "A neutral paced forward walk from start to finish"  # the published model card's example
MAIN_CAPTION = "a person walks forward"  # the README's main job
S_CURVE = "0,0,0;100,1.5,4;199,0,8"
LIMITS = {"median_waypoint_error_cm": 5.0, "mean_bone_error_cm": 2.0}  # issue 18's must-show bounds


def bone_error_cm(joints_TJ3, valid_len):
    """Mean |bone length - rest bone length| (cm) over the 29 bones and the first valid_len frames."""
    rest_B = skeleton.bone_lengths(skeleton.rest_joints())
    joints_TJ3 = np.asarray(joints_TJ3, np.float64)[:valid_len]
    return float(100.0 * np.mean(np.abs(skeleton.bone_lengths(joints_TJ3) - rest_B)))


def _score(features_T, valid_len, waypoints, T, max_waypoints, gt_features_T=None):
    """t2mjax eval's metrics of one clip; gt_features_T (canonical) gives the heading and path references."""
    rows_K3, mask_K = waypoints.to_arrays(T, max_waypoints)
    reference = features_T if gt_features_T is None else gt_features_T
    scores = scoring.score(np.asarray(features_T, np.float32)[None], np.array([valid_len]), np.array([T]),
                           rows_K3[None], mask_K[None], np.asarray(motion.heading_angle(reference))[None],
                           np.asarray(motion.root(reference))[None][..., (0, 2)])
    errors_K = np.asarray(scores["errors_m"])[0]
    scored = mask_K & (rows_K3[:, 0] > 0)  # frame 0's target is where every clip starts
    return {"errors_cm": (100.0 * errors_K[scored]).tolist(),
            "foot_skate_mps": float(np.asarray(scores["foot_skate_mps"])[0]),
            "contact_consistency": float(np.asarray(scores["contact_consistency"])[0])}


def cases_for(dataset):
    """[(name, caption, ConstraintList, T, canonical gt features or None, gt joints or None)]."""
    path = constraints.parse_waypoints(S_CURVE)
    rows = [("S-curve (model card)", CARD_CAPTION, path, 200, None, None),
            ("S-curve, main job caption", MAIN_CAPTION, path, 200, None, None)]
    for case in cases_io.build_cases(dataset, modes=["sparse_trajectory"], seeds=[0], max_frames=300):
        window = np.asarray(dataset.features(dataset.position(case.clip)))[case.start:case.start + case.frames]
        canonical = np.asarray(motion.canonicalize(window)[0])
        rows.append((case.clip.rsplit("/", 1)[-1], case.caption, case.constraints, case.frames, canonical,
                     np.asarray(motion.features_to_joints(window))))
    return rows


def measure(engine, dataset, seed=0):
    results = []
    for index, (name, caption, path, T, gt_features, gt_joints) in enumerate(cases_for(dataset)):
        key = jax.random.fold_in(jax.random.key(seed), index)
        row = {"case": name, "caption": caption, "frames": T, "waypoints": len(path)}
        for cleanup in (False, True):
            started = time.perf_counter()
            clip = engine.generate([caption], [path], T, key, cleanup=cleanup)[0]
            seconds = time.perf_counter() - started
            scores = _score(clip.features, clip.valid_len, path, T, engine.max_waypoints, gt_features)
            suffix = "_cleanup" if cleanup else ""
            row[f"median_waypoint_error_cm{suffix}"] = float(np.median(scores["errors_cm"]))
            row[f"max_waypoint_error_cm{suffix}"] = float(np.max(scores["errors_cm"]))
            row[f"foot_skate_mps{suffix}"] = scores["foot_skate_mps"]
            row[f"contact_consistency{suffix}"] = scores["contact_consistency"]
            row[f"mean_bone_error_cm{suffix}"] = bone_error_cm(clip.joints, clip.valid_len)
            row[f"seconds{suffix}"] = seconds
            row[f"errors_cm{suffix}"] = scores["errors_cm"]
            row["valid_len"], row["notes"] = int(clip.valid_len), [n for n in clip.notes if n.startswith("caption")]
        if gt_joints is not None:
            row["gt_bone_error_cm"] = bone_error_cm(gt_joints, len(gt_joints))
            gt = _score(gt_features, T, path, T, engine.max_waypoints, gt_features)
            row["gt_foot_skate_mps"], row["gt_contact_consistency"] = gt["foot_skate_mps"], gt["contact_consistency"]
        results.append(row)
    return results


def overall(results):
    summary = {}
    for suffix in ("", "_cleanup"):
        errors = [e for row in results for e in row[f"errors_cm{suffix}"]]
        summary[f"median_waypoint_error_cm{suffix}"] = float(np.median(errors))
        summary[f"mean_bone_error_cm{suffix}"] = float(np.mean([row[f"mean_bone_error_cm{suffix}"] for row in results]))
        summary[f"foot_skate_mps{suffix}"] = float(np.mean([row[f"foot_skate_mps{suffix}"] for row in results]))
        summary[f"contact_consistency{suffix}"] = float(np.mean([row[f"contact_consistency{suffix}"]
                                                                 for row in results]))
    summary["checks"] = {name: {"value": summary[name], "limit": limit, "ok": summary[name] <= limit}
                         for name, limit in LIMITS.items()}
    return summary


def markdown(results, summary, command, bundle_dir):
    lines = ["# Default model: must-show figures", "", f"Command: `{command}`", "",
             f"- bundle: {bundle_dir}", f"- jax {jax.__version__} on {jax.devices()[0].platform}", "",
             "Waypoint error: pelvis (x, z) to target at each waypoint but frame 0's, median and max over the "
             "case's waypoints. Skate: m/s over predicted-contact frames (t2mjax eval's). Contact: consistency "
             "of predicted contacts with the joints. Bone: mean |length - rest length| over 29 bones and the "
             "valid frames. 'raw / cleanup' = without / with the foot cleanup (same key). gt: the clip itself.", "",
             "| case | frames | K | waypoint err cm median (max) raw / cleanup | skate m/s raw / cleanup (gt) | "
             "contact raw / cleanup (gt) | bone err cm raw / cleanup (gt) | s (cleanup call) |",
             "|---|---|---|---|---|---|---|---|"]
    for row in results:
        def gt(key, fmt, row=row):  # the clip's own figure, for the clip cases
            return f" ({fmt.format(row[key])})" if key in row else ""

        lines.append(
            f"| {row['case']} | {row['frames']} | {row['waypoints']} | "
            f"{row['median_waypoint_error_cm']:.2f} ({row['max_waypoint_error_cm']:.2f}) / "
            f"{row['median_waypoint_error_cm_cleanup']:.2f} ({row['max_waypoint_error_cm_cleanup']:.2f}) | "
            f"{row['foot_skate_mps']:.3f} / {row['foot_skate_mps_cleanup']:.3f}{gt('gt_foot_skate_mps', '{:.3f}')} | "
            f"{row['contact_consistency']:.3f} / {row['contact_consistency_cleanup']:.3f}"
            f"{gt('gt_contact_consistency', '{:.3f}')} | "
            f"{row['mean_bone_error_cm']:.2f} / {row['mean_bone_error_cm_cleanup']:.2f}"
            f"{gt('gt_bone_error_cm', '{:.2f}')}"
            f" | {row['seconds_cleanup']:.2f} |")
    lines += ["", "| overall | raw | cleanup |", "|---|---|---|"]
    for name in ("median_waypoint_error_cm", "foot_skate_mps", "contact_consistency", "mean_bone_error_cm"):
        lines.append(f"| {name} | {summary[name]:.3f} | {summary[name + '_cleanup']:.3f} |")
    lines += ["", "Checks (raw): " + ", ".join(f"{name} {check['value']:.2f} <= {check['limit']}: "
                                              f"{'ok' if check['ok'] else 'FAILS'}"
                                              for name, check in summary["checks"].items()), "",
              "Caption matches (the text table):"]
    lines += [f"- {row['case']}: {row['notes'][0] if row['notes'] else '(exact)'}" for row in results]
    return "\n".join(lines) + "\n"


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--dataset", required=True, help="a dataset of the shared clips (`t2mjax data build`)")
    parser.add_argument("--bundle", default=None, help="default: $T2MJAX_BUNDLE, else the packaged t2mjax-small")
    parser.add_argument("--out", default="bench/results/default_model", help="writes OUT.md and OUT.json")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    bundle_dir = default_model.resolve(args.bundle)
    engine = Engine.load(bundle_dir)
    results = measure(engine, store.MotionDataset(args.dataset), args.seed)
    summary = overall(results)
    command = "python -m bench.default_model " + " ".join(sys.argv[1:] if argv is None else argv)
    out = pathlib.Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.with_suffix(".md").write_text(markdown(results, summary, command, bundle_dir), encoding="utf-8")
    out.with_suffix(".json").write_text(json.dumps({"summary": summary, "cases": results}, indent=1) + "\n")
    print(out.with_suffix(".md").read_text(encoding="utf-8"))
    return 0 if all(check["ok"] for check in summary["checks"].values()) else 1


if __name__ == "__main__":
    sys.exit(main())
