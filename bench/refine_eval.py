"""Benchmark table (not a test): the engine with refinement off / on, with and without the foot cleanup, on the
path-following benchmark, from the records of `t2mjax eval --refine-steps` (bench/results/refine_eval.md).

    t2mjax eval --dataset runs/data/shared --systems gt,engine --cleanup --refine-steps 100 --seeds 1 \
        --out runs/eval_refine --quiet --no-plots
    .venv/bin/python -m bench.refine_eval runs/eval_refine [--out bench/results/refine_eval.md]

On the captured corpus (bench/results/refine_captured.md: its command is in the file), add --body-evaluator to the
eval: the evaluator's content/style accuracy per variant comes from the run's summary.json.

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
# summary.json "body" row key -> (column, format, better): the trained evaluator's figures (--body-evaluator)
BODY_COLUMNS = {
    "content_accuracy": ("content acc", "{:.3f}", "high"),
    "style_accuracy": ("style acc", "{:.3f}", "high"),
}
HEAD_TO_HEAD = ("engine+cleanup", "engine+refine")
TOGETHER = "engine+refine+cleanup"
# The must-shows: each refined variant against the same variant unrefined, and ground truth's skate.
REFINED_AGAINST = {"engine+refine": "engine", "engine+refine+cleanup": "engine+cleanup"}
DEFAULT_TITLE = "Refinement on the path-following benchmark"
TOLERANCE = 0.02  # "not worse than before (within 2 %)"


def means(records, body=None):
    """{variant: {column key: mean over its cases, "cases": n}}, with the evaluator's rows (summary.json "body")
    merged in when given; a variant the evaluator did not see gets NaN there."""
    by_variant = collections.defaultdict(list)
    for record in records:
        by_variant[record["system"]].append(record)
    summary = {variant: {key: sum(r[key] for r in rows) / len(rows) for key in COLUMNS} | {"cases": len(rows)}
               for variant, rows in by_variant.items()}
    if body is not None:
        for variant, cell in summary.items():
            row = body.get(variant, {})
            cell.update({key: float("nan") if row.get(key) is None else row[key] for key in BODY_COLUMNS})
    return summary


def _columns(summary):
    first = next(iter(summary.values()))
    return {**COLUMNS, **{key: column for key, column in BODY_COLUMNS.items() if key in first}}


def _cell(value, fmt):
    return "–" if value != value else fmt.format(value)


def table(summary):
    columns = _columns(summary)
    lines = ["| system | cases | " + " | ".join(label for label, _, _ in columns.values()) + " |",
             "|---|---|" + "---|" * len(columns)]
    for variant, cell in summary.items():
        if variant == "gt+cleanup":
            continue  # the cleanup leaves ground truth as it is
        lines.append(f"| {variant} | {cell['cases']} | "
                     + " | ".join(_cell(cell[key], fmt) for key, (_, fmt, _) in columns.items()) + " |")
    return lines


def must_shows(summary):
    """Each refined variant against its unrefined one: skate by height at most ground truth's, waypoint error
    not worse, root error and the evaluator's accuracies within TOLERANCE (relative)."""
    if "gt" not in summary:
        return []
    gt_skate = summary["gt"]["foot_skate_from_height_mps"]
    columns = _columns(summary)
    lines = ["| refined | against | skate by height <= gt's | waypoint err not worse | root err within 2 % | "
             "content acc within 2 % | style acc within 2 % |", "|---|---|---|---|---|---|---|"]
    for refined, plain in REFINED_AGAINST.items():
        if refined not in summary or plain not in summary:
            continue
        after, before = summary[refined], summary[plain]

        def verdict(key, slack):
            label, fmt, better = columns[key]
            if key not in after or after[key] != after[key]:
                return "not measured"
            worse = after[key] > before[key] * (1 + slack) if better == "low" else after[key] < before[key] * (1 - slack)
            return f"{'not met' if worse else 'met'}: {fmt.format(before[key])} -> {fmt.format(after[key])}"

        skate = after["foot_skate_from_height_mps"]
        cells = [f"{'met' if skate <= gt_skate else 'not met'}: {skate:.3f} vs gt {gt_skate:.3f}",
                 verdict("waypoint_error_cm", 0.0), verdict("root_error_cm", TOLERANCE),
                 verdict("content_accuracy", TOLERANCE) if "content_accuracy" in columns else "not measured",
                 verdict("style_accuracy", TOLERANCE) if "style_accuracy" in columns else "not measured"]
        lines.append(f"| {refined} | {plain} | " + " | ".join(cells) + " |")
    return lines


def head_to_head(summary):
    """The cleanup alone against refinement alone (which wins on each metric), and both together beside them."""
    first, second = HEAD_TO_HEAD
    if first not in summary or second not in summary:
        return []
    together = TOGETHER if TOGETHER in summary else None
    extra = f" {together} | best of the three |" if together else ""
    lines = [f"| metric | {first} | {second} | better of the two |{extra}",
             "|---|---|---|---|" + "---|---|" * bool(together)]
    for key, (label, fmt, better) in _columns(summary).items():
        a, b = summary[first][key], summary[second][key]
        winner = "tie" if abs(a - b) <= 1e-9 else (first if (a < b) == (better == "low") else second)
        cells = [_cell(a, fmt), _cell(b, fmt), winner]
        if together:
            values = {name: summary[name][key] for name in (first, second, together)
                      if summary[name][key] == summary[name][key]}  # NaN: not measured
            pick = min if better == "low" else max
            top = pick(values.values()) if values else None
            best = " = ".join(name for name, value in values.items() if abs(value - top) <= 1e-9) if values else "–"
            cells += [_cell(summary[together][key], fmt), best]
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return lines


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("eval_dir", help="the --out folder of a `t2mjax eval --refine-steps` run")
    parser.add_argument("--out", default=str(REPO / "bench" / "results" / "refine_eval.md"))
    parser.add_argument("--title", default=DEFAULT_TITLE)
    args = parser.parse_args(argv)
    eval_dir = pathlib.Path(args.eval_dir)
    records = [json.loads(line) for line in (eval_dir / "records.jsonl").read_text().splitlines() if line.strip()]
    summary_file = eval_dir / "summary.json"
    body = json.loads(summary_file.read_text()).get("body") if summary_file.exists() else None
    summary = means(records, body)
    report = (eval_dir / "report.md").read_text().splitlines()
    command = next((line for line in report if line.startswith("Command:")), "")
    context = [line.split(" (meta: ")[0] for line in report if line.startswith("- ")][:3]  # a component's meta is long
    timing = [line for line in report if line.startswith("| ") and line.count("|") == 4 and line.split("|")[1].strip()
              in summary]
    evaluator = ("content acc / style acc: the trained body evaluator's accuracy (t2mjax/weights/motion-evaluator, "
                 "--body-evaluator) against the labels of the clip each case was drawn from; chance is 1/10 and 1/7."
                 if body else "The evaluator's content/style accuracy was not measured (run with --body-evaluator).")
    title_flag = "" if args.title == DEFAULT_TITLE else f' --title "{args.title}"'
    lines = [f"# {args.title} (bench/refine_eval.py)", "", command, "",
             f"Table: `.venv/bin/python -m bench.refine_eval {args.eval_dir} --out {args.out}{title_flag}`", "", *context, "",
             "Means over the cases. skate by height: mean toe speed while the toe is below 5 cm, from the joints "
             "(t2mjax.geometry.metrics.foot_skate_from_height); skate (contacts): mean foot-joint speed where the model "
             "predicts contact (Kimodo's Skate). " + evaluator, "",
             *table(summary), "", "## The must-shows (issue 33)", "", *must_shows(summary), "",
             "## Refinement against the foot cleanup alone", "", *head_to_head(summary), "",
             "## Wall time (2 shared CPU cores, compilation included)", "",
             "| variant | cases | s |", "|---|---|---|", *timing, ""]
    pathlib.Path(args.out).write_text("\n".join(lines), encoding="utf-8")
    print("\n".join(table(summary)))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
