"""`t2mjax data build SRC... --out DIR [--strict] [--mirror]` and `t2mjax data info DIR`.

Argument parsing only at import (t2mjax --help stays free of jax); the run functions import the library.
"""

import argparse
import sys

from t2mjax.core import argtypes


def run_build(args):
    from t2mjax.data import build

    report = build.build_dataset(args.sources, args.out, strict=args.strict, mirror_clips=args.mirror,
                                 val_fraction=args.val_fraction, test_fraction=args.test_fraction,
                                 batch_size=args.batch_size, progress=not args.quiet, split_rule=args.split,
                                 held_out_actor=args.held_out_actor)
    print("\n".join(report.summary_lines()))
    return 0


def info_lines(directory):
    """What `t2mjax data info` prints: the summary, splits, stats files and every skipped source."""
    from t2mjax.data import store

    dataset = store.MotionDataset(directory)
    index, summary = dataset.index, dataset.index["summary"]
    lines = [f"dataset {dataset.directory}: {summary['clips']} clips ({index['kind']}, {index['fps']:g} fps), "
             f"{summary['frames']} frames = {summary['hours']:.3f} h, {summary['captions']} captions",
             "splits: " + ", ".join(f"{k} {v}" for k, v in summary["splits"].items()),
             f"mirrored copies: {sum(c['mirror_of'] is not None for c in dataset.clips)}; "
             f"encoding: {index['encoding']}"]
    found = dataset.stats()
    lines.append("stats: " + (", ".join(f"{name} {value.shape}" for name, value in found.items()) if found else "none"))
    lines.append(f"skipped: {len(index['skipped'])}")
    lines += [f"  {entry['source']}: {entry['reason']}: {entry['detail']}" for entry in index["skipped"]]
    lines += [f"note: {note}" for note in index["notes"]]
    return lines


def run_info(args):
    print("\n".join(info_lines(args.directory)))
    return 0


def add_data_commands(subparsers):
    """Add `data build` and `data info` to the t2mjax parser's subcommands."""
    data = subparsers.add_parser("data", help="build and inspect motion datasets",
                                 description="Turn motion files into a built dataset of 369-d (or 263-d) features "
                                             "and inspect one (docs/DATA.md).")
    actions = data.add_subparsers(dest="data_command", required=True, metavar="ACTION")
    build = actions.add_parser("build", help="encode SRC folders/files into a dataset at --out",
                               description="Read Kimodo clip folders, 369-d .npy/.npz, SOMA-30 .bvh, HumanML3D "
                                           "trees, the Bandai-Namco-2 corpus and tar archives of them; encode, "
                                           "index and store them. Sources whose hash is unchanged "
                                           "since the last build are reused.")
    build.add_argument("sources", nargs="+", type=argtypes.existing_path, metavar="SRC",
                       help="folders or files to read")
    build.add_argument("--out", required=True, help="dataset folder (created, or updated in place)")
    build.add_argument("--strict", action="store_true", help="fail instead of skipping a bad source")
    build.add_argument("--mirror", action="store_true", help="add a left/right mirrored copy of every SOMA clip")
    build.add_argument("--val-fraction", type=argtypes.fraction, default=0.05,
                       help="share of clips put in val when the source gives no split (default 0.05)")
    build.add_argument("--test-fraction", type=argtypes.fraction, default=0.05,
                       help="share of clips put in test when the source gives no split (default 0.05)")
    build.add_argument("--split", choices=("takes", "actors"), default="takes",
                       help="labelled corpus clips (Bandai-Namco-2): hold out a share of the takes of every "
                            "content x style cell (default), or every clip of one actor (docs/DATA.md)")
    build.add_argument("--held-out-actor", type=int, choices=(0, 1, 2), default=2,
                       help="with --split actors: the actor whose clips are the test split: 0 active/elderly/"
                            "exhausted, 1 masculine/normal, 2 feminine/youthful (default)")
    build.add_argument("--batch-size", type=argtypes.positive_int, default=16,
                       help="clips per encoding batch (default 16)")
    build.add_argument("--quiet", action="store_true", help="no progress bars")
    build.set_defaults(run=run_build, command_parser=build)
    info = actions.add_parser("info", help="summary of a built dataset",
                              description="Print a built dataset's clips, frames, hours, captions, splits, stats "
                                          "and skipped sources.")
    info.add_argument("directory", help="dataset folder made by `t2mjax data build`")
    info.set_defaults(run=run_info, command_parser=info)
    return data


def main(argv=None):
    """`python -m t2mjax.data.cli ...` without the rest of the t2mjax command line."""
    parser = argparse.ArgumentParser(prog="t2mjax")
    add_data_commands(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(argv)
    try:
        return args.run(args)
    except (ValueError, FileNotFoundError) as error:
        print(f"t2mjax data {args.data_command}: error: {error}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
