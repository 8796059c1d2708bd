"""The benchmark report: per-case JSON lines, mean figures per system and mode, and the Markdown tables.

Every figure of a (system, mode) cell is the mean over its cases of the per-case value (Kimodo's reduction: a
case's root error is the mean over its constrained frames; its accuracy the share of them within 10 cm). The
controller's own figures are also given as medians over the cases (MEDIAN_METRICS), the reduction its goals use.
"""

import json
import math
import statistics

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
# Beside them in the compact table: Kimodo's FootSkateFromHeight, which the published table does not give.
OWN_COLUMNS = ("foot_skate_from_height_mps",)
MEDIAN_METRICS = ("heading_error_deg", "jitter_deg_per_frame", "waypoint_error_cm", "acc_10cm", "path_error_cm",
                  "foot_skate_mps")


def summarise(records, variants, modes, names=tuple(scoring.METRICS), reduce=None):
    """{variant: {mode or OVERALL: {"cases": n, metric: mean}}} over the METRICS of scoring (reduce: another
    reduction of the per-case values, e.g. statistics.median)."""
    reduce = reduce or (lambda values: math.fsum(values) / len(values))
    summary = {}
    for variant in variants:
        mine = [record for record in records if record["system"] == variant]
        cells = {}
        for mode in list(modes) + [OVERALL]:
            chosen = mine if mode == OVERALL else [record for record in mine if record["mode"] == mode]
            if not chosen:
                continue
            cells[mode] = {"cases": len(chosen)}
            for name in names:
                cells[mode][name] = reduce([record[name] for record in chosen])
        summary[variant] = cells
    return summary


def medians(records, variants, modes):
    """{variant: {mode or OVERALL: {"cases": n, metric: median over cases}}} of MEDIAN_METRICS."""
    return summarise(records, variants, modes, MEDIAN_METRICS, statistics.median)


def _cells(values):
    return [scoring.METRICS[name][1].format(value) for name, value in values]


def overall_table(summary, variants, with_published=True):
    """The compact table: the published table's four columns, one row per system, the published rows after."""
    columns = PUBLISHED_COLUMNS + OWN_COLUMNS
    labels = [scoring.METRICS[name][0] for name in columns]
    lines = ["| system | cases | " + " | ".join(labels) + " |", "|---" * (len(labels) + 2) + "|"]
    for variant in variants:
        cell = summary[variant][OVERALL]
        lines.append(f"| {variant} | {cell['cases']} | "
                     + " | ".join(_cells((name, cell[name]) for name in columns)) + " |")
    if with_published:
        for name, *values in PUBLISHED:
            lines.append(f"| published: {name} ({PUBLISHED_SPLIT}; another split) | 256 | "
                         + " | ".join(_cells(zip(PUBLISHED_COLUMNS, values)) + ["–"] * len(OWN_COLUMNS)) + " |")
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


def median_table(medians_, variants, modes):
    """MEDIAN_METRICS as medians over the cases, one row per (system, mode) and one overall row per system."""
    labels = [scoring.METRICS[name][0] for name in MEDIAN_METRICS]
    lines = ["| system | mode | cases | " + " | ".join(labels) + " |", "|---" * (len(labels) + 3) + "|"]
    for variant in variants:
        for mode in list(modes) + [OVERALL]:
            cell = medians_[variant].get(mode)
            if cell is not None:
                name = f"**{mode}**" if mode == OVERALL else mode
                lines.append(f"| {variant} | {name} | {cell['cases']} | "
                             + " | ".join(_cells((metric, cell[metric]) for metric in MEDIAN_METRICS)) + " |")
    return lines


def markdown(summary, variants, modes, seconds, header=(), medians_=None):
    """The whole report as Markdown text (with medians_, also the table of medians over cases)."""
    median_lines = [] if medians_ is None else [
        "## Medians over cases (the controller's figures)", "",
        "heading err: mean |heading - the window's own heading| over a case's frames; waypoint err: the delivered "
        "root at the constrained frames after 0; path err: the delivered root against the window's own smoothed "
        "root over the frames up to the last constrained one.", "", *median_table(medians_, variants, modes), ""]
    lines = ["# Path-following benchmark (t2mjax eval)", "", *header, "",
             "## Overall, beside the published table", "",
             "The published rows were measured on another split (Kimodo's path split), with other clips: "
             "they are printed for scale, not as a like-for-like comparison.", "",
             *overall_table(summary, variants), "",
             "## Every metric, per mode", "",
             "Definitions: docs/EVALUATION.md. skate (contact channel): mean foot-joint speed (m/s) where the "
             "system's own contact channel says contact; skate (toe height): mean toe speed while the toe is below "
             "5 cm (Kimodo FootSkateFromHeight, from the joints alone); contact: agreement of the contact channel "
             "with the contacts detected from the joints (speed < 0.15 m/s, height < 0.10 m); traj err: "
             "share of cases with a constrained frame farther than 20 / 50 cm; loc err: share of constrained frames "
             "farther than 50 cm; valid: share of the frames before the body ran out of travel.", "",
             *full_table(summary, variants, modes), "", *median_lines,
             "## Time", "",
             "| system | cases | wall s (compilation included) |", "|---|---|---|"]
    lines += [f"| {variant} | {summary[variant][OVERALL]['cases']} | {seconds[variant]:.1f} |" for variant in variants]
    return "\n".join(lines) + "\n"


def write_records(path, records):
    """One JSON object per line: the case, the system, every metric, the per-waypoint errors (cm)."""
    with open(path, "w", encoding="utf-8") as stream:
        for record in records:
            stream.write(json.dumps(record, allow_nan=False) + "\n")
