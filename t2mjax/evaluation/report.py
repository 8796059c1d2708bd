"""The benchmark report: per-case JSON lines, mean figures per system and mode, and the Markdown tables.

Every figure of a (system, mode) cell is the mean over its cases of the per-case value (Kimodo's reduction: a
case's root error is the mean over its constrained frames; its accuracy the share of them within 10 cm).
"""

import json
import math

from t2mjax.evaluation import scoring

OVERALL = "overall"
# ../shared/docs/PUBLISHED_RESULTS.md, "Path following (Kimodo path split, 256 cases)": root error cm,
# accuracy within 10 cm, foot skate (m/s), contact consistency.
PUBLISHED_SPLIT = "Kimodo path split, 256 cases"
PUBLISHED = (
    ("ground truth", 3.76, 1.000, 0.103, 1.000),
    ("Kimodo", 4.88, 0.934, 0.117, 0.966),
    ("C-T2M", 3.94, 0.957, 0.583, 0.582),
)
PUBLISHED_COLUMNS = ("root_error_cm", "acc_10cm", "foot_skate_mps", "contact_consistency")


def summarise(records, variants, modes):
    """{variant: {mode or OVERALL: {"cases": n, metric: mean}}} over the METRICS of scoring."""
    summary = {}
    for variant in variants:
        mine = [record for record in records if record["system"] == variant]
        cells = {}
        for mode in list(modes) + [OVERALL]:
            chosen = mine if mode == OVERALL else [record for record in mine if record["mode"] == mode]
            if not chosen:
                continue
            cells[mode] = {"cases": len(chosen)}
            for name in scoring.METRICS:
                cells[mode][name] = math.fsum(record[name] for record in chosen) / len(chosen)
        summary[variant] = cells
    return summary


def _cells(values):
    return [scoring.METRICS[name][1].format(value) for name, value in values]


def overall_table(summary, variants, with_published=True):
    """The compact table: the published table's four columns, one row per system, the published rows after."""
    labels = [scoring.METRICS[name][0] for name in PUBLISHED_COLUMNS]
    lines = ["| system | cases | " + " | ".join(labels) + " |", "|---" * (len(labels) + 2) + "|"]
    for variant in variants:
        cell = summary[variant][OVERALL]
        lines.append(f"| {variant} | {cell['cases']} | "
                     + " | ".join(_cells((name, cell[name]) for name in PUBLISHED_COLUMNS)) + " |")
    if with_published:
        for name, *values in PUBLISHED:
            lines.append(f"| published: {name} ({PUBLISHED_SPLIT}; another split) | 256 | "
                         + " | ".join(_cells(zip(PUBLISHED_COLUMNS, values))) + " |")
    return lines


def full_table(summary, variants, modes):
    """Every metric, one row per (system, mode) and one overall row per system."""
    labels = [label for label, _ in scoring.METRICS.values()]
    lines = ["| system | mode | cases | " + " | ".join(labels) + " |", "|---" * (len(labels) + 3) + "|"]
    for variant in variants:
        for mode in list(modes) + [OVERALL]:
            cell = summary[variant].get(mode)
            if cell is None:
                continue
            name = f"**{mode}**" if mode == OVERALL else mode
            lines.append(f"| {variant} | {name} | {cell['cases']} | "
                         + " | ".join(_cells((metric, cell[metric]) for metric in scoring.METRICS)) + " |")
    return lines


def markdown(summary, variants, modes, seconds, header=()):
    """The whole report as Markdown text."""
    lines = ["# Path-following benchmark (t2mjax eval)", "", *header, "",
             "## Overall, beside the published table", "",
             "The published rows were measured on another split (Kimodo's path split), with other clips: "
             "they are printed for scale, not as a like-for-like comparison.", "",
             *overall_table(summary, variants), "",
             "## Every metric, per mode", "",
             "Definitions: docs/EVALUATION.md. skate: mean foot-joint speed (m/s) in predicted contact; traj err: "
             "share of cases with a constrained frame farther than 20 / 50 cm; loc err: share of constrained frames "
             "farther than 50 cm; valid: share of the frames before the body ran out of travel.", "",
             *full_table(summary, variants, modes), "",
             "## Time", "",
             "| system | cases | wall s (compilation included) |", "|---|---|---|"]
    lines += [f"| {variant} | {summary[variant][OVERALL]['cases']} | {seconds[variant]:.1f} |" for variant in variants]
    return "\n".join(lines) + "\n"


def write_records(path, records):
    """One JSON object per line: the case, the system, every metric, the per-waypoint errors (cm)."""
    with open(path, "w", encoding="utf-8") as stream:
        for record in records:
            stream.write(json.dumps(record, allow_nan=False) + "\n")
