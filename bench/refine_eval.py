"""Benchmark table (not a test): the engine with refinement off / on, with and without the foot cleanup, on the
path-following benchmark, from the records of `t2mjax eval --refine-steps` (bench/results/refine_eval.md).

    t2mjax eval --dataset runs/data/shared --systems gt,engine --cleanup --refine-steps 100 --seeds 1 \
        --out runs/eval_refine --quiet --no-plots
    .venv/bin/python -m bench.refine_eval runs/eval_refine [--out bench/results/refine_eval.md]

Every column is a mean over the cases; definitions in docs/EVALUATION.md ("skate by height": the mean toe
speed while the toe is below 5 cm, t2mjax.geometry.metrics.foot_skate_from_height, measured from the joints).
"""

import argparse
import collections
import json
import pathlib

REPO = pathlib.Path(__file__).resolve().parents[1]
# record key -> (column, format, better: "low" or "high")
COLUMNS = {
    "foot_skate_from_height_mps": ("skate by height m/s", "{:.3f}", "low"),
    "waypoint_error_cm": ("waypoint err cm", "{:.2f}", "low"),
    "root_error_cm": ("root err cm", "{:.2f}", "low"),
    "acc_10cm": ("acc <= 10 cm", "{:.3f}", "high"),
    "foot_skate_mps": ("skate (contacts) m/s", "{:.3f}", "low"),
    "contact_consistency": ("contact", "{:.3f}", "high"),
    "skate_ratio": ("skate ratio", "{:.3f}", "low"),
    "jitter_deg_per_frame": ("jitter deg/frame", "{:.3f}", "low"),
    "path_error_cm": ("path err cm", "{:.1f}", "low"),
}
HEAD_TO_HEAD = ("engine+cleanup", "engine+refine")


def means(records):
    by_variant = collections.defaultdict(list)
    for record in records:
        by_variant[record["system"]].append(record)
    return {variant: {key: sum(r[key] for r in rows) / len(rows) for key in COLUMNS} | {"cases": len(rows)}
            for variant, rows in by_variant.items()}


def table(summary):
    lines = ["| system | cases | " + " | ".join(label for label, _, _ in COLUMNS.values()) + " |",
             "|---|---|" + "---|" * len(COLUMNS)]
    for variant, cell in summary.items():
        if variant == "gt+cleanup":
            continue  # the cleanup leaves ground truth as it is
        lines.append(f"| {variant} | {cell['cases']} | "
                     + " | ".join(fmt.format(cell[key]) for key, (_, fmt, _) in COLUMNS.items()) + " |")
    return lines


def head_to_head(summary):
    first, second = HEAD_TO_HEAD
    if first not in summary or second not in summary:
        return []
    lines = [f"| metric | {first} | {second} | better |", "|---|---|---|---|"]
    for key, (label, fmt, better) in COLUMNS.items():
        a, b = summary[first][key], summary[second][key]
        winner = "tie" if abs(a - b) <= 1e-9 else (first if (a < b) == (better == "low") else second)
        lines.append(f"| {label} | {fmt.format(a)} | {fmt.format(b)} | {winner} |")
    return lines


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("eval_dir", help="the --out folder of a `t2mjax eval --refine-steps` run")
    parser.add_argument("--out", default=str(REPO / "bench" / "results" / "refine_eval.md"))
    args = parser.parse_args(argv)
    eval_dir = pathlib.Path(args.eval_dir)
    records = [json.loads(line) for line in (eval_dir / "records.jsonl").read_text().splitlines() if line.strip()]
    summary = means(records)
    report = (eval_dir / "report.md").read_text().splitlines()
    command = next((line for line in report if line.startswith("Command:")), "")
    context = [line for line in report if line.startswith("- ")][:3]
    timing = [line for line in report if line.startswith("| engine") and line.count("|") == 4]
    lines = ["# Refinement on the path-following benchmark (bench/refine_eval.py)", "", command, "",
             f"Table: `.venv/bin/python -m bench.refine_eval {args.eval_dir}`", "", *context, "",
             "Means over the cases. skate by height: mean toe speed while the toe is below 5 cm, from the joints "
             "(t2mjax.geometry.metrics.foot_skate_from_height); skate (contacts): mean foot-joint speed where the model "
             "predicts contact (Kimodo's Skate). The evaluator's content/style accuracy is not part of "
             "`t2mjax eval` (no evaluator in this project yet), so it is not in the table.", "",
             *table(summary), "", "## Refinement against the foot cleanup alone", "", *head_to_head(summary), "",
             "## Wall time (2 shared CPU cores, compilation included)", "",
             "| variant | cases | s |", "|---|---|---|", *timing, ""]
    pathlib.Path(args.out).write_text("\n".join(lines), encoding="utf-8")
    print("\n".join(table(summary)))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
