"""The benchmark on captured motion: the report of one `t2mjax eval` run on the corpus's held-out takes, with the
wall time of the whole command, written into bench/results/.

    nice /usr/bin/time -v .venv/bin/python -m t2mjax eval --dataset runs/corpus-bandai --split test --per-cell 1 \
        --seeds 1 --systems gt,recompose-gt,controller,naive,engine --controller t2mjax/weights/t2mjax-small/controller \
        --bundle t2mjax/weights/t2mjax-small --cleanup --body-evaluator --gifs 4 --out runs/eval_captured --quiet \
        2> runs/eval_captured.time
    .venv/bin/python -m bench.eval_captured --run runs/eval_captured --time runs/eval_captured.time

Copies the run's gifs to bench/results/eval_captured/ and writes bench/results/eval_captured.md: the command's
wall and CPU time (from `/usr/bin/time -v`), then the run's own report.md (its gif links pointed at the copies).
"""

import argparse
import os
import pathlib
import re
import shutil

REPO = pathlib.Path(__file__).resolve().parents[1]
RESULTS = REPO / "bench" / "results"


def time_lines(text):
    """Wall, user and system seconds, CPU share and peak memory from a `/usr/bin/time -v` log."""
    def field(name):
        match = re.search(rf"{re.escape(name)}: (.+)", text)
        return match.group(1).strip() if match else "?"
    wall = field("Elapsed (wall clock) time (h:mm:ss or m:ss)")
    parts = [float(p) for p in wall.split(":")] if wall != "?" else []
    seconds = sum(value * 60 ** i for i, value in enumerate(reversed(parts))) if parts else float("nan")
    return [f"- **whole command: {seconds:.0f} s wall** ({wall}; jax import, case drawing, every system and its "
            "cleanup, the body evaluator, the reference embeddings, the gifs; compilation included)",
            f"- CPU: user {field('User time (seconds)')} s, system {field('System time (seconds)')} s, "
            f"{field('Percent of CPU this job got')} of a CPU (2 cores shared with other developers' jobs); peak "
            f"memory {int(field('Maximum resident set size (kbytes)')) / 1e6:.1f} GB"]


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--run", required=True, help="the --out folder of the t2mjax eval run")
    parser.add_argument("--time", help="its `/usr/bin/time -v` log")
    parser.add_argument("--name", default="eval_captured", help="report name under bench/results/")
    parser.add_argument("--title", default="The benchmark on captured motion (Bandai-Namco-2 held-out takes)")
    args = parser.parse_args(argv)
    run = pathlib.Path(args.run)
    gifs = RESULTS / args.name
    gifs.mkdir(parents=True, exist_ok=True)
    for gif in sorted((run / "gifs").glob("*.gif")):
        shutil.copyfile(gif, gifs / gif.name)
    report = (run / "report.md").read_text(encoding="utf-8").replace("](gifs/", f"]({args.name}/")
    report = report.replace("# Path-following benchmark (t2mjax eval)", "## The run's report", 1)
    lines = [f"# {args.title}", "", f"Machine: {os.cpu_count()} CPU cores shared with other developers, no GPU.", ""]
    if args.time:
        lines += ["## Time", "", *time_lines(pathlib.Path(args.time).read_text(encoding="utf-8")), ""]
    (RESULTS / f"{args.name}.md").write_text("\n".join(lines) + "\n" + report, encoding="utf-8")
    print(RESULTS / f"{args.name}.md")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
