"""The whole Bandai-Namco-2 corpus built with one command, timed, and its report written from the index.

Runs what `t2mjax data build ARCHIVE --out OUT` runs (build.build_dataset on the archive, read where it lies),
times it, then writes a markdown report: the build time, the summary (clips, frames, hours, captions,
splits), clips and frames per content x style, and every skipped source with its reason.

    nice .venv/bin/python -m bench.corpus_build [--src ARCHIVE_OR_FOLDER] [--out runs/corpus-bandai]
        [--report bench/results/corpus_build.md]

--src defaults to ../shared/data/bandai-namco-2/Bandai-Namco-Research-Motiondataset-2.tar.xz.

OUT must not hold another dataset (a rebuild would reuse its clips and time nothing); the built data stays
out of git (runs/ is ignored).
"""

import argparse
import os
import pathlib
import platform
import time

from t2mjax.data import build, label_captions, store

REPO = pathlib.Path(__file__).resolve().parents[1]
ARCHIVE = REPO.parent / "shared" / "data" / "bandai-namco-2" / "Bandai-Namco-Research-Motiondataset-2.tar.xz"


def _cell_table(clips, value):
    styles = label_captions.DEFAULT_STYLES
    lines = ["| content | " + " | ".join(styles) + " | all |", "|---" * (len(styles) + 2) + "|"]
    totals = dict.fromkeys(styles, 0)
    for content in label_captions.DEFAULT_CONTENTS:
        row = {style: sum(value(c) for c in clips if (c["labels"]["content"], c["labels"]["style"]) == (content, style))
               for style in styles}
        for style in styles:
            totals[style] += row[style]
        lines.append(f"| {content} | " + " | ".join(f"{row[s]:,}" for s in styles) + f" | {sum(row.values()):,} |")
    lines.append("| all | " + " | ".join(f"{totals[s]:,}" for s in styles) + f" | {sum(totals.values()):,} |")
    return lines


def report_lines(index, seconds, command):
    summary, clips = index["summary"], [c for c in index["clips"] if c.get("labels")]
    skipped = index["skipped"]
    reasons = {}
    for entry in skipped:
        reasons[entry["reason"]] = reasons.get(entry["reason"], 0) + 1
    lines = ["# The Bandai-Namco-2 corpus built as a dataset", "",
             "Command (`bench/corpus_build.py`, which runs `t2mjax data build` on the archive where it lies):", "",
             f"    {command}", "",
             f"Machine: {platform.machine()}, {os.cpu_count()} CPU cores shared with other developers' jobs, no GPU.",
             "",
             "## Result", "",
             f"- build time: {seconds:.0f} s = {seconds / 60:.1f} min (unpacking, reading and retargeting every BVH, "
             f"encoding, writing, stats), {summary['frames'] / seconds:,.0f} frames/s",
             f"- clips: {summary['clips']:,} built, {len(skipped)} skipped"
             + (" (" + ", ".join(f"{n} {r}" for r, n in sorted(reasons.items())) + ")" if skipped else ""),
             f"- frames: {summary['frames']:,} = {summary['hours']:.3f} h at {index['fps']:g} fps",
             f"- captions: {summary['captions']:,} ({summary['captions'] / max(summary['clips'], 1):.0f} per clip, "
             f"from the labels)",
             "- splits (takes held out in every content x style cell): "
             + ", ".join(f"{k} {v:,}" for k, v in summary["splits"].items()), "",
             "## Clips per content x style", ""]
    lines += _cell_table(clips, lambda clip: 1)
    lines += ["", "## Frames per content x style", ""]
    lines += _cell_table(clips, lambda clip: clip["frames"])
    lines += ["", "## Skipped sources", ""]
    lines += [f"- `{e['source']}`: {e['reason']}: {e['detail']}" for e in skipped] or ["none"]
    lines += ["", "## Notes from the build", ""] + [f"- {note}" for note in index["notes"]]
    return lines


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--src", default=str(ARCHIVE))
    parser.add_argument("--out", default=str(REPO / "runs" / "corpus-bandai"))
    parser.add_argument("--report", default=str(REPO / "bench" / "results" / "corpus_build.md"))
    args = parser.parse_args(argv)
    if (pathlib.Path(args.out) / store.INDEX_FILE).exists():
        parser.error(f"--out {args.out} holds a dataset already; a rebuild would time nothing")
    started = time.perf_counter()
    build.build_dataset([args.src], args.out, progress=True)
    seconds = time.perf_counter() - started
    command = f"t2mjax data build {os.path.relpath(args.src, REPO)} --out {os.path.relpath(args.out, REPO)}"
    text = "\n".join(report_lines(store.read_index(args.out), seconds, command)) + "\n"
    pathlib.Path(args.report).write_text(text)
    print(text)


if __name__ == "__main__":
    main()
