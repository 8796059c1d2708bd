"""Rewrite the "## Files" table of a bundle's CARD.md from the files on disk (path and bytes, then the total).

    .venv/bin/python scripts/card_files.py t2mjax/weights/t2mjax-small

The table sits between the markers FILES_BEGIN and FILES_END; tests/test_default_model.py checks that it lists
exactly the bundle's files with their sizes.
"""

import pathlib
import sys

CARD = "CARD.md"
FILES_BEGIN, FILES_END = "<!-- files: written by scripts/card_files.py -->", "<!-- /files -->"


def files_table(bundle_dir):
    bundle_dir = pathlib.Path(bundle_dir)
    files = sorted(p for p in bundle_dir.rglob("*") if p.is_file() and p.name != CARD)
    lines = ["| file | bytes |", "|---|---|"]
    lines += [f"| `{p.relative_to(bundle_dir).as_posix()}` | {p.stat().st_size:,} |" for p in files]
    total = sum(p.stat().st_size for p in files)
    lines.append(f"| total ({len(files)} files) | {total:,} ({total / 2 ** 20:.2f} MiB) |")
    return "\n".join(lines)


def rewrite(bundle_dir):
    card = pathlib.Path(bundle_dir) / CARD
    text = card.read_text(encoding="utf-8")
    if FILES_BEGIN not in text or FILES_END not in text:
        raise ValueError(f"{card}: needs the markers {FILES_BEGIN!r} and {FILES_END!r} around its files table")
    head, rest = text.split(FILES_BEGIN, 1)
    tail = rest.split(FILES_END, 1)[1]
    card.write_text(f"{head}{FILES_BEGIN}\n{files_table(bundle_dir)}\n{FILES_END}{tail}", encoding="utf-8")


if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.exit("usage: scripts/card_files.py BUNDLE_DIR")
    rewrite(sys.argv[1])
