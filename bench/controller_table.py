"""Benchmark table (not a test): the controller ablation from runs' `t2mjax eval` summaries.

Each RUN must hold metrics.jsonl and controller/ (train.controller) and eval/summary.json (`t2mjax eval
--systems controller --controller RUN/controller --out RUN/eval`); RUN/warp.txt (bench/controller_warp.py's
output), when present, gives the warp-rate column. Prints one Markdown row per run: the medians over the
cases of the controller system (overall; the path error in the single-keyframe mode), the mean recomposed
foot skate, the steps and the loop's seconds.

    .venv/bin/python -m bench.controller_table RUN [RUN ...]
"""

import argparse
import json
import pathlib

COLUMNS = ("run", "steps", "loop s", "heading err deg", "jitter deg/frame", "waypoint err cm", "acc <= 10 cm",
           "single-keyframe path err cm", "skate m/s (mean)", "warp rate dev")


def _warp_rate(run):
    path = run / "warp.txt"
    if not path.is_file():
        return "-"
    rows = [line for line in path.read_text().splitlines() if line.startswith("| rate |")]
    return rows[0].strip("|").split("|")[-1].strip() if rows else "-"


def row(run):
    run = pathlib.Path(run)
    summary = json.loads((run / "eval" / "summary.json").read_text())
    median = summary["median"]["controller"]
    overall, single = median["overall"], median["single_keyframe"]
    lines = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    last = [line for line in lines if "loss" in line][-1]
    cells = [run.name, last["step"], f"{last['elapsed_s']:.0f}", f"{overall['heading_error_deg']:.2f}",
             f"{overall['jitter_deg_per_frame']:.3f}", f"{overall['waypoint_error_cm']:.2f}",
             f"{overall['acc_10cm']:.3f}", f"{single['path_error_cm']:.1f}",
             f"{summary['summary']['controller']['overall']['foot_skate_mps']:.3f}", _warp_rate(run)]
    return "| " + " | ".join(str(cell) for cell in cells) + " |"


def main(argv=None):
    parser = argparse.ArgumentParser(prog="python -m bench.controller_table", description=__doc__.split("\n\n")[0])
    parser.add_argument("runs", nargs="+")
    args = parser.parse_args(argv)
    print("| " + " | ".join(COLUMNS) + " |\n" + "|---" * len(COLUMNS) + "|")
    for run in args.runs:
        print(row(run))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
