"""Benchmark (not a test): the foot-contact cleanup's cost per 200-frame clip, and its before/after figures.

Cost: jitted t2mjax.geometry.cleanup.cleanup on a skating 200-frame clip (05_root_path on its own path scaled 1.5x,
facing not following the body), batch 1 and 256, median ms per call after a warm-up (compile printed apart).
Figures: the 8 shared clips at full length (encoded: the identity case) and their recompositions onto their own
paths scaled 1.5x and 2x, facing following the body or not (tests/skate_cases.py), before and after the
cleanup: foot skate from predicted contacts (Kimodo "Skate"), skate ratio, contact consistency, pelvis ground
path change, pelvis height change, bone-length change; t2mjax.geometry.metrics over each clip's valid frames.
Writes a markdown table to --out (default bench/results/cleanup.md).

    .venv/bin/python -m bench.cleanup [--batches 1 256] [--repeats 20] [--pin mean] [--out bench/results/cleanup.md]
"""

import argparse
import os
import pathlib
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

REPO = pathlib.Path(__file__).resolve().parents[1]

from bench.timing import measure
from t2mjax.geometry import cleanup, metrics, motion, skeleton
from t2mjax import warp
from tests.skate_cases import FACINGS, FACTORS, bone_lengths, load_clips, scaled_path_controls, skating_cases

SHARED = pathlib.Path(os.environ.get("T2MJAX_SHARED", REPO.parent / "shared"))
EXAMPLES = SHARED / "data" / "kimodo-soma30-examples"
NAMES = sorted(p.name for p in EXAMPLES.glob("0*") if (p / "motion.npz").exists())
TIMED_FRAMES = 200


def timing_rows(batches, repeats, pin):
    body = load_clips(EXAMPLES, ["05_root_path"])[0]
    out, valid_len = jax.jit(warp.recompose)(body, *scaled_path_controls(body, 1.5, "fixed"))
    clip = jnp.asarray(out[:TIMED_FRAMES])
    length = jnp.asarray(min(int(valid_len), TIMED_FRAMES), jnp.int32)
    run = jax.jit(cleanup.cleanup, static_argnames=("pin",))
    rows = []
    for batch in batches:
        features = jnp.broadcast_to(clip, (batch,) + clip.shape)
        lengths = jnp.broadcast_to(length, (batch,))
        start = time.perf_counter()
        jax.block_until_ready(run(features, valid_len=lengths, pin=pin))
        compile_s = time.perf_counter() - start
        stats = measure(lambda: jax.block_until_ready(run(features, valid_len=lengths, pin=pin)), runs=repeats,
                        warmup=1, budget_s=60)
        rows.append((batch, stats["median_ms"], stats["q1_ms"], stats["q3_ms"], compile_s))
        print(f"batch {batch:4d}: {stats['median_ms']:.2f} ms/call ({stats['median_ms'] / batch:.3f} ms/clip), "
              f"compile {compile_s:.1f} s")
    return rows


def _figures(features, joints):
    """Per-clip figures of one clip's valid frames (numpy floats)."""
    contacts = motion.contacts(features)
    return {"skate": float(metrics.foot_skate(joints, contacts)), "ratio": float(metrics.skate_ratio(joints)),
            "consistency": float(metrics.contact_consistency(joints, contacts))}


def build_cases():
    """(cases [(case, clip index, valid frames)], features [N, T, 369], valid_len [N]).

    Each clip is recomposed at its own length, then every clip is padded by holding its last frame, so that
    one batched call with valid_len covers them all.
    """
    clips = [load_clips(EXAMPLES, [name])[0] for name in NAMES]
    cases, inputs = [], []
    for index, clip in enumerate(clips):
        cases.append(("shared clips (identity)", index, len(clip)))
        inputs.append(clip)
        skating, skating_len, labels = skating_cases(clip[None])
        for (_, factor, facing), features, length in zip(labels, skating, skating_len):
            cases.append((f"x{factor} facing {facing}", index, int(length)))
            inputs.append(features)
    frames = max(len(features) for features in inputs)
    features = np.stack([np.concatenate([f, np.repeat(f[-1:], frames - len(f), 0)]) for f in inputs])
    valid_len = np.array([length for _, _, length in cases], np.int32)
    return cases, features, valid_len


def figure_rows(cases, features, valid_len, pin):
    start = time.perf_counter()
    out, report = jax.jit(cleanup.cleanup, static_argnames=("pin",))(jnp.asarray(features),
                                                                      valid_len=jnp.asarray(valid_len), pin=pin)
    print(f"pin {pin}: cleanup of {features.shape[0]} clips padded to {features.shape[1]} frames: "
          f"{time.perf_counter() - start:.1f} s with compile")
    out = np.asarray(out)
    results = []
    for row, (case, index, length) in enumerate(cases):
        before, after = jnp.asarray(features[row, :length]), jnp.asarray(out[row, :length])
        joints_before, joints_after = motion.features_to_joints(before), motion.features_to_joints(after)
        pelvis = np.asarray(joints_after - joints_before)[:, skeleton.PELVIS]
        jb, ja = np.asarray(joints_before), np.asarray(joints_after)
        results.append({
            "case": case, "clip": NAMES[index], "frames": length,
            "before": _figures(before, joints_before), "after": _figures(after, joints_after),
            "path_change_cm": 100 * float(np.max(np.linalg.norm(pelvis[:, (0, 2)], axis=-1))),
            "height_change_cm": 100 * float(np.max(np.abs(pelvis[:, 1]))),
            "bone_change_mm": 1000 * float(np.max(np.abs(bone_lengths(ja) - bone_lengths(jb)))),
            "joint_change_mm": 1000 * float(np.max(np.abs(ja - jb))),
            "frames_corrected": int(report.frames_corrected[row]),
            "warnings": cleanup.report_messages(jax.tree.map(lambda x: x[row], report))[1:],
        })
    return results


CASES = ["shared clips (identity)"] + [f"x{f} facing {facing}" for f in FACTORS for facing in FACINGS]


def summary_table(results, truth_skate):
    lines = ["| case | skate before | skate after | after / ground truth | skate ratio before / after | "
             "contact consistency before / after (min after) | pelvis path change max cm | pelvis height change "
             "max cm | bone length change max mm | largest joint change mm |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for case in CASES:
        rows = [r for r in results if r["case"] == case]
        mean = lambda when, key: np.mean([r[when][key] for r in rows])  # noqa: E731
        lines.append(
            f"| {case} | {mean('before', 'skate'):.3f} | {mean('after', 'skate'):.3f} | "
            f"{mean('after', 'skate') / truth_skate:.2f} | {mean('before', 'ratio'):.3f} / {mean('after', 'ratio'):.3f} | "
            f"{mean('before', 'consistency'):.3f} / {mean('after', 'consistency'):.3f} "
            f"({min(r['after']['consistency'] for r in rows):.3f}) | {max(r['path_change_cm'] for r in rows):.3f} | "
            f"{max(r['height_change_cm'] for r in rows):.2f} | {max(r['bone_change_mm'] for r in rows):.4f} | "
            f"{max(r['joint_change_mm'] for r in rows):.1f} |")
    return lines


def write_markdown(path, command, timing, results_by_pin, pin):
    results = results_by_pin[pin]
    cases = CASES
    truth = [r for r in results if r["case"].startswith("shared")]
    truth_skate = np.mean([r["before"]["skate"] for r in truth])
    lines = [
        "# Foot-contact cleanup (t2mjax.geometry.cleanup): cost and before/after figures", "",
        f"Command: `{command}`", "",
        f"jax {jax.__version__} on {jax.devices()[0].platform}, {os.cpu_count()} CPU cores (shared with other jobs; "
        f"load average {os.getloadavg()[0]:.1f} at the end of the run). Pin: span {pin} unless said otherwise.", "",
        "## Cost per 200-frame clip (jit, median of repeated calls after a warm-up)", "",
        "| batch | ms per call (q1-q3) | ms per clip | compile s |", "|---|---|---|---|",
    ]
    for batch, median, q1, q3, compile_s in timing:
        lines.append(f"| {batch} | {median:.2f} ({q1:.2f}-{q3:.2f}) | {median / batch:.3f} | {compile_s:.1f} |")
    lines += ["", "## Before / after on the shared clips (means over the 8 clips; foot skate in m/s)", "",
              f"Ground-truth row: the 8 encoded clips' own foot skate (full length), mean {truth_skate:.3f} m/s; "
              f"1.2x = {1.2 * truth_skate:.3f}. Each skating case is scored over its valid frames.", ""]
    lines += summary_table(results, truth_skate)
    for other, other_results in results_by_pin.items():
        if other != pin:
            lines += ["", f"### The same with the pin at the span's {other}", ""]
            lines += summary_table(other_results, truth_skate)
    lines += ["", "## Per clip (foot skate m/s before -> after; ground truth = the clip's own)", "",
              "| clip | ground truth | " + " | ".join(cases[1:]) + " |", "|---" * (len(cases) + 1) + "|"]
    for name in NAMES:
        cells = [f"{next(r['before']['skate'] for r in truth if r['clip'] == name):.3f}"]
        for case in cases[1:]:
            r = next(r for r in results if r["case"] == case and r["clip"] == name)
            cells.append(f"{r['before']['skate']:.3f} -> {r['after']['skate']:.3f}")
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    warned = [(r["case"], r["clip"], w) for r in results for w in r["warnings"]]
    lines += ["", "## Warnings raised", ""] + ([f"- {case}, {clip}: {w}" for case, clip, w in warned] or ["- none"])
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines) + "\n")
    print(f"wrote {path}")


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batches", type=int, nargs="+", default=[1, 256])
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument("--pin", choices=cleanup.PIN_CHOICES, default="mean")
    parser.add_argument("--out", type=pathlib.Path, default=REPO / "bench" / "results" / "cleanup.md")
    args = parser.parse_args()
    command = ".venv/bin/python -m bench.cleanup " + " ".join(sys.argv[1:])
    print(f"jax {jax.__version__}; load average {os.getloadavg()[0]:.1f}")
    timing = timing_rows(args.batches, args.repeats, args.pin)
    cases = build_cases()
    results = {pin: figure_rows(*cases, pin) for pin in [args.pin] + [p for p in cleanup.PIN_CHOICES if p != args.pin]}
    write_markdown(args.out, command.strip(), timing, results, args.pin)


if __name__ == "__main__":
    main()
