"""`t2mjax export BUNDLE --format onnx|stablehlo --out DIR`: the parser (argparse only) and its run function."""

import argparse
import pathlib

from t2mjax.core import argtypes

FORMATS = ("onnx", "stablehlo")


def _waypoints(text):
    from t2mjax.geometry import constraints

    try:
        return constraints.parse_waypoints(text)
    except ValueError as error:
        raise argparse.ArgumentTypeError(str(error).removeprefix("waypoints: ")) from None


def add_export_command(subparsers):
    export = subparsers.add_parser("export", help="the engine's passes as StableHLO or ONNX files",
                                   description="Export a bundle's passes for runtimes without t2mjax: StableHLO "
                                               "(jax.export; jax alone runs it) or ONNX graphs (onnxruntime). "
                                               "docs/EXPORT.md lists the files.")
    export.add_argument("bundle", type=argtypes.existing_dir, metavar="BUNDLE", help="bundle directory")
    export.add_argument("--format", required=True, choices=FORMATS, help="stablehlo or onnx")
    export.add_argument("--out", required=True, help="directory to write (created whole; see --force)")
    export.add_argument("--force", action="store_true", help="replace an existing --out directory (all of it)")
    export.add_argument("--frame-buckets", type=argtypes.positive_int, nargs="+", default=None,
                        help="frame buckets to export (default: all of the bundle's)")
    export.add_argument("--waypoint-buckets", type=argtypes.positive_int, nargs="+", default=None,
                        help="waypoint buckets to export (default: all of the bundle's)")
    export.add_argument("--caption", type=argtypes.caption_text, default=None,
                        help="also write request.npz for this caption (the text encoder is not exported)")
    export.add_argument("--path", type=_waypoints, default=None,
                        help="the request's waypoints 'frame,x,z;...' (with --caption)")
    export.add_argument("--T", type=argtypes.positive_int, default=200, help="the request's frames (default 200)")
    export.add_argument("--seed", type=argtypes.seed_int, default=0, help="the request's PRNG seed (default 0)")
    export.set_defaults(run=run_export, command_parser=export)


def run_export(args):
    import jax

    from t2mjax.runtime.engine import Engine
    from t2mjax.export import request

    from t2mjax.core import staged_files

    if args.path is not None and args.caption is None:
        args.command_parser.error("--path: give --caption too (the request file needs both)")
    # Into a fresh folder that replaces --out at the end: an old export's files never mix with the new ones.
    staged_files.check_new_directory(args.out, args.force)
    engine = Engine.load(args.bundle)
    with staged_files.staged_directory(args.out, replace=args.force) as out:
        if args.format == "stablehlo":
            from t2mjax.export.stablehlo import export_stablehlo

            export_stablehlo(engine, out, args.frame_buckets, args.waypoint_buckets)
        else:
            from t2mjax.export.onnx_graphs import export_onnx

            export_onnx(engine, out, args.frame_buckets, args.waypoint_buckets)
        if args.caption is not None:
            buckets = args.waypoint_buckets
            path = [] if args.path is None else args.path
            arrays, frames = request.request_arrays(engine, args.caption, path, args.T, jax.random.PRNGKey(args.seed),
                                                    buckets[0] if buckets else None)
            request.save_request(pathlib.Path(out) / "request.npz", arrays, frames)
            print(f"t2mjax export: request.npz ({args.T} frames, {frames}-frame bucket)")
    print(f"t2mjax export: {args.format} files in {args.out}")
    return 0
