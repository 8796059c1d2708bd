"""`t2mjax eval`: build the path-following cases from real clips, run the systems, write the report.

Argument parsing only at import (t2mjax --help stays free of jax and numpy); run_eval imports the library.
Outputs under --out: cases/ (Kimodo test-case folders and cases.json), report.md, records.jsonl (one line per
case and system), summary.json, plots/*.png, and dataset/ when --clips was given.
"""

import argparse
import json
import os
import pathlib
import shlex
import sys

from t2mjax.core import argtypes  # default_model: json and paths only
from t2mjax.persistence import default_model

# The names of t2mjax.evaluation.systems.SYSTEMS and .modes.MODES, here so that the parser imports neither.
SYSTEM_NAMES = ("gt", "recompose-gt", "controller", "naive", "engine")
MODE_NAMES = ("single_keyframe", "multi_keyframe", "sparse_trajectory", "dense_trajectory", "full_trajectory")
DEFAULT_SYSTEMS = "gt,recompose-gt,controller,naive"
SPLITS = ("all", "train", "val", "test")


def _name_list(allowed, what):
    def parse(text):
        names = [part.strip() for part in text.split(",") if part.strip()]
        if text.strip() == "all" and what == "mode":
            return list(allowed)
        unknown = [name for name in names if name not in allowed]
        if unknown or not names:
            raise argparse.ArgumentTypeError(f"unknown {what}(s) {unknown}; choose from {','.join(allowed)}"
                                             if unknown else f"give at least one {what}")
        return list(dict.fromkeys(names))
    return parse


def _clip_list(text):
    names = [part.strip() for part in text.split(",") if part.strip()]
    if not names:
        raise argparse.ArgumentTypeError("give at least one clip id")
    return names


def _open_dataset(args, out, progress):
    from t2mjax.data import build, store

    if args.dataset is not None:
        return store.MotionDataset(args.dataset)
    build.build_dataset([args.clips], out / "dataset", progress=progress)
    return store.MotionDataset(out / "dataset")


def _text_encoder(bundle_dir):
    """The CLIP text tower or MiniLM encoder of a bundle, for a controller trained on its caption features."""
    from t2mjax.persistence import bundle as bundle_io
    from t2mjax.text.captions import bundle_encoder

    return bundle_encoder(bundle_io.load_bundle(bundle_dir))


def _header(args, dataset, cases, controller, engine):
    import jax

    # The command as typed when it came from the shell; a Python caller gets the bare name.
    command = "t2mjax " + shlex.join(sys.argv[1:]) if sys.argv[1:2] == ["eval"] else "t2mjax eval"
    clips = sorted({case.clip for case in cases})
    lines = [f"Command: `{command}`", "",
             f"- dataset: {dataset.directory} ({len(clips)} clips, {len(cases)} cases; modes "
             f"{', '.join(dict.fromkeys(case.mode for case in cases))})",
             f"- jax {jax.__version__} on {jax.devices()[0].platform}, {os.cpu_count()} CPU cores"]
    if controller is not None:
        lines.append(f"- controller: {controller.path} (meta: {json.dumps(controller.meta, sort_keys=True)})")
    if engine is not None:
        lines.append(f"- bundle: {engine.bundle.path}")
    return lines


def run_eval(args):
    from t2mjax.evaluation import cases as cases_io
    from t2mjax.evaluation import plots, report, runner

    if args.per_cell is not None and args.only_clips is not None:
        args.command_parser.error("--per-cell and --only-clips both choose the clips: give one")
    if args.gifs and args.body_evaluator is None:
        args.command_parser.error("--gifs needs --body-evaluator (the gifs show the cases it keeps)")
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    progress = not args.quiet
    dataset = _open_dataset(args, out, progress)
    if args.cases is not None:
        cases = cases_io.read_cases(args.cases)
    else:
        split = None if args.split == "all" else args.split
        only_clips = args.only_clips
        if args.per_cell is not None:
            from t2mjax.evaluation import labels

            only_clips = labels.clips_per_cell(dataset, split, args.per_cell)
        built = cases_io.build_cases(dataset, args.modes, args.seeds, args.max_frames, split, only_clips)
        cases = cases_io.read_cases(cases_io.write_cases(out / "cases", built).parent)  # what runs is what is on disk
    cases_io.check_against(cases, dataset)
    print(f"t2mjax eval: {len(cases)} cases" + ("" if args.cases else f" written to {out / 'cases'}"), file=sys.stderr)
    if args.cases_only:
        return 0
    controller = runner.load_controller(args.controller) if args.controller else None
    engine = None
    if "engine" in args.systems:
        from t2mjax.runtime.engine import Engine

        engine = Engine.load(default_model.resolve(args.bundle, model=args.model))  # else $T2MJAX_BUNDLE, the default
    text_encoder = None
    if controller is not None and engine is None and args.bundle is not None:
        text_encoder = _text_encoder(args.bundle)
    body, body_error = None, None
    if args.body_evaluator is not None:  # a dataset without labels: the path metrics still run, then the error
        from t2mjax.evaluation import body_eval

        body, case_labels, body_error = body_eval.prepare(args.body_evaluator, dataset, cases, args.gifs or 0)
    result = runner.evaluate(cases, dataset, args.systems, controller=controller, engine=engine,
                             text_encoder=text_encoder, cleanup=args.cleanup, batch_size=args.batch_size,
                             bucket_limit=max(args.max_frames, max(case.frames for case in cases)), progress=progress,
                             refine_steps=args.refine_steps, collect=body)
    modes = list(dict.fromkeys(case.mode for case in cases))
    summary = report.summarise(result.records, result.variants, modes)
    medians = report.medians(result.records, result.variants, modes)
    report.write_records(out / "records.jsonl", result.records)
    text = report.markdown(summary, result.variants, modes, result.seconds, _header(args, dataset, cases, controller,
                                                                                   engine), medians)
    body_rows = None
    if body is not None:
        body_lines, body_rows = body_eval.finish(body, case_labels, cases, dataset, out)
        text += "\n" + "\n".join(body_lines)
    elif body_error is not None:
        text += f"\n## Body fidelity (trained evaluator)\n\nNot run: {body_error}\n"
    body_json = {"body": body_eval.rows_json(body_rows)} if body_rows else {}
    (out / "summary.json").write_text(json.dumps({"summary": summary, "median": medians, "seconds": result.seconds,
                                                  **body_json}, indent=1) + "\n")
    (out / "report.md").write_text(text, encoding="utf-8")
    if not args.no_plots:
        plots.write_plots(result.records, result.variants, out / "plots")
    print("\n".join(report.overall_table(summary, result.variants)))
    print(f"t2mjax eval: report in {out / 'report.md'}", file=sys.stderr)
    if body_error is not None:
        print(f"t2mjax eval: error: --body-evaluator: {body_error} (the path metrics above ran)", file=sys.stderr)
        return 1
    return 0


def add_eval_commands(subparsers):
    """Add `eval` to the t2mjax parser's subcommands."""
    parser = subparsers.add_parser(
        "eval", help="the path-following benchmark on real clips",
        description="Draw root-target cases from real clips in the five published modes (written as Kimodo test "
                    "cases), run the systems on them, and report 2D root error, accuracy, foot skate, contact "
                    "consistency and the OmniControl/GMD figures per system and mode (docs/EVALUATION.md).")
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--dataset", type=argtypes.existing_dir, help="a dataset built by `t2mjax data build`")
    source.add_argument("--clips", type=argtypes.existing_dir,
                        help="a folder of clips (e.g. Kimodo clip folders), built into OUT/dataset first")
    parser.add_argument("--out", required=True, help="output folder (created; its report files are replaced)")
    parser.add_argument("--systems", type=_name_list(SYSTEM_NAMES, "system"), default=DEFAULT_SYSTEMS.split(","),
                        help=f"comma-separated, from {','.join(SYSTEM_NAMES)} (default {DEFAULT_SYSTEMS})")
    parser.add_argument("--controller", type=argtypes.existing_dir,
                        help="a controller component directory (e.g. RUN/controller from `t2mjax train controller`); "
                             "needed by controller and naive")
    model = parser.add_mutually_exclusive_group()
    model.add_argument("--model", choices=default_model.names(), default=None,
                       help="a packaged model for the engine system instead of the default (README: models and "
                            "licences)")
    model.add_argument("--bundle", type=argtypes.existing_dir,
                        help=f"a bundle: the engine system's model set (default: $T2MJAX_BUNDLE, else "
                             f"{default_model.NAME}), and the text encoder (CLIP or MiniLM) for a controller trained "
                             f"on its caption features")
    parser.add_argument("--modes", type=_name_list(MODE_NAMES, "mode"), default=list(MODE_NAMES),
                        help=f"comma-separated, from {','.join(MODE_NAMES)}, or all (default all)")
    parser.add_argument("--seeds", type=argtypes.positive_int, default=4,
                        help="cases per clip and mode, seeds 0..N-1 (default 4)")
    parser.add_argument("--max-frames", type=argtypes.positive_int, default=300,
                        help="case length cap; longer clips give a seeded window (default 300)")
    parser.add_argument("--split", choices=SPLITS, default="all", help="dataset split to draw from (default all)")
    parser.add_argument("--only-clips", type=_clip_list, default=None, metavar="ID[,ID]",
                        help="draw cases from these clips only (ids or their last part, e.g. a controller run's "
                             "--held-out clips)")
    parser.add_argument("--per-cell", type=argtypes.positive_int, default=None, metavar="N",
                        help="draw cases from at most N clips of each content x style cell (labelled datasets)")
    parser.add_argument("--cases", type=argtypes.existing_dir,
                        help="evaluate the cases in this folder (cases.json + Kimodo case folders) instead of "
                             "drawing new ones")
    parser.add_argument("--cases-only", action="store_true", help="write the cases and stop")
    parser.add_argument("--cleanup", action="store_true",
                        help="also score every system after the foot-contact cleanup (t2mjax.geometry.cleanup)")
    parser.add_argument("--refine-steps", type=argtypes.positive_int, default=0,
                        help="also score the engine's clips after Engine.refine with this many steps (docs/REFINE.md)")
    parser.add_argument("--batch-size", type=argtypes.positive_int, default=128,
                        help="cases per jitted call (default 128)")
    parser.add_argument("--no-plots", action="store_true", help="skip the matplotlib plots")
    parser.add_argument("--body-evaluator", nargs="?", const="default", default=None, metavar="DIR",
                        help="also judge the body with the trained evaluator (content/style accuracy, FID, diversity, "
                             "multimodality); DIR: a motion_evaluator component (default: the shipped one); needs "
                             "labelled clips")
    parser.add_argument("--gifs", type=argtypes.positive_int, default=None, metavar="N",
                        help="with --body-evaluator: side-view gifs of N cases (ground truth beside each system)")
    parser.add_argument("--quiet", action="store_true", help="no progress bars")
    parser.set_defaults(run=run_eval, command_parser=parser)
    return parser
