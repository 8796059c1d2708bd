"""`t2mjax refine clip.npz --out refined.npz`: the parser (argparse only) and its run function (docs/REFINE.md)."""

import argparse
import os

from t2mjax.core import argtypes
from t2mjax.persistence import default_model  # json and paths only: the parser still loads no jax

BUNDLE_ENV = default_model.BUNDLE_ENV
DEFAULT_STEPS = 100  # t2mjax.runtime.refine.DEFAULT_STEPS (not imported: the parser loads no jax)


def _weight(text):
    """'name=value' -> (name, value >= 0)."""
    name, equals, value = text.partition("=")
    try:
        number = float(value)
    except ValueError:
        number = float("nan")
    if not equals or not name or not number >= 0 or number == float("inf"):
        raise argparse.ArgumentTypeError(f"expected NAME=WEIGHT with a finite weight >= 0, got {text!r}")
    return name, number


def _steps(text):
    steps = argtypes.positive_int(text)
    if steps > 10_000:  # t2mjax.runtime.refine.MAX_STEPS
        raise argparse.ArgumentTypeError(f"at most 10000 steps, got {steps}")
    return steps


def add_refine_command(subparsers):
    refine = subparsers.add_parser(
        "refine", help="clip.npz -> refined.npz: optimise the path, timing and facing through the recompose",
        description="Keep a generated clip's body tokens and optimise what the recompose places them with (a smooth "
                    "path offset, the timing, the yaw offset) against weighted objectives: waypoint error, foot skate "
                    "from the joints, root jerk, and the distance from the unrefined path, timing and yaw "
                    "(docs/REFINE.md). The report (every objective before and after) goes into the notes.")
    refine.add_argument("clip", type=argtypes.existing_file, help="clip .npz written by t2mjax generate or batch")
    refine.add_argument("--out", required=True, type=argtypes.suffix(".npz"), help="output clip .npz")
    refine.add_argument("--bundle", type=argtypes.existing_dir, default=os.environ.get(BUNDLE_ENV),
                        help=f"the bundle the clip was generated with (its body decoder; default: ${BUNDLE_ENV}, "
                             f"else the packaged default model {default_model.NAME})")
    refine.add_argument("--steps", type=_steps, default=DEFAULT_STEPS, help=f"Adam steps (default {DEFAULT_STEPS})")
    refine.add_argument("--weight", type=_weight, action="append", default=[], metavar="NAME=WEIGHT",
                        help="override an objective's weight (repeatable), e.g. foot_skate=5; names: waypoint_error, "
                             "foot_skate, root_jerk, path_change, timing_change, yaw_change, heading_jitter")
    refine.add_argument("--no-cleanup", dest="cleanup", action="store_false",
                        help="skip the foot cleanup after the refinement (docs/CLEANUP.md)")
    refine.add_argument("--force", action="store_true", help="overwrite the output file")
    refine.set_defaults(run=run_refine, command_parser=refine)


def run_refine(args):
    from t2mjax.runtime.outputs import refine_to_file

    refine_to_file(default_model.resolve(args.bundle), args.clip, args.out, args.steps, weights=dict(args.weight),
                   cleanup=args.cleanup, force=args.force)
    return 0
