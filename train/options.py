"""Command-line options the body trainers share: dataset and run directory, budget, split, cadence, optimiser."""

import argparse

from t2mjax.core.argtypes import (non_negative_float, non_negative_int, positive_float, positive_int,  # noqa: F401
                                 probability, seed_int)
from train import loop


def steps_list(text):
    """'4000,8000' -> (4000, 8000); '' -> () (no decay)."""
    try:
        values = tuple(int(part) for part in text.split(",") if part.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be comma-separated integers >= 1, got {text!r}") from None
    if any(value < 1 for value in values):
        raise argparse.ArgumentTypeError(f"must be comma-separated integers >= 1, got {text!r}")
    return values


def clip_names(text):
    names = tuple(part.strip() for part in text.split(",") if part.strip())
    if not names:
        raise argparse.ArgumentTypeError("must name at least one clip id")
    return names


def add_run_options(parser):
    parser.add_argument("--dataset", required=True, help="a dataset built by `t2mjax data build`")
    parser.add_argument("--out", required=True, help="run directory (resumed when it holds checkpoints)")
    parser.add_argument("--minutes", type=positive_float, default=None,
                        help="wall-time budget of the training loop (compiles and evaluations included), over resumes")
    parser.add_argument("--steps", type=positive_int, default=None, help="total update budget")
    parser.add_argument("--held-out", type=clip_names, default=None,
                        help="clip ids (or their last part) to hold out with their mirrored copies; the rest trains. "
                             "Default: the dataset's hash split (train / val)")
    parser.add_argument("--seed", type=seed_int, default=0, help="initial weights, loader order and step keys")
    parser.add_argument("--eval-every", type=non_negative_int, default=0,
                        help="steps between evaluations (0: only at the end)")
    parser.add_argument("--log-every", type=positive_int, default=10, help="steps between metrics lines")
    parser.add_argument("--checkpoint-every", type=positive_int, default=500, help="steps between checkpoints")
    parser.add_argument("--workers", type=non_negative_int, default=0, help="grain worker processes (0: in-process)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def add_optim_options(parser, *, lr, b1, b2, weight_decay, warm_up, decay_steps, gamma):
    parser.add_argument("--lr", type=positive_float, default=lr, help=f"AdamW learning rate (default {lr})")
    parser.add_argument("--b1", type=probability, default=b1, help=f"AdamW beta1 (default {b1})")
    parser.add_argument("--b2", type=probability, default=b2, help=f"AdamW beta2 (default {b2})")
    parser.add_argument("--weight-decay", type=non_negative_float, default=weight_decay,
                        help=f"decoupled weight decay (default {weight_decay})")
    parser.add_argument("--warm-up", type=non_negative_int, default=warm_up,
                        help=f"T2M-GPT's warm_up_iter: warm_up - 1 linear warm-up updates (default {warm_up}; 0: none)")
    parser.add_argument("--decay-steps", type=steps_list, default=decay_steps,
                        help="main-loop updates at which the rate is multiplied by --gamma, comma-separated (default "
                             f"{','.join(map(str, decay_steps)) or 'none'})")
    parser.add_argument("--gamma", type=positive_float, default=gamma, help=f"decay factor (default {gamma})")
    parser.add_argument("--grad-clip", type=positive_float, default=None, help="global-norm gradient clip (default off)")


OPTIM_NAMES = ("lr", "b1", "b2", "weight_decay", "warm_up", "decay_steps", "gamma", "grad_clip")


def optim_config(args):
    from train.optim import OptimConfig

    return OptimConfig(lr=args.lr, b1=args.b1, b2=args.b2, weight_decay=args.weight_decay, warm_up_iter=args.warm_up,
                       milestones=tuple(args.decay_steps), gamma=args.gamma, grad_clip=args.grad_clip)


def run_options(args):
    """The keyword arguments of a trainer's `train` that come from add_run_options."""
    return dict(held_out=args.held_out, seed=args.seed, eval_every=args.eval_every, log_every=args.log_every,
                checkpoint_every=args.checkpoint_every, workers=args.workers, progress=not args.no_progress)


def budget(parser, args):
    if args.minutes is None and args.steps is None:
        parser.error("give --minutes and/or --steps")
    return loop.Budget(minutes=args.minutes, steps=args.steps)
