"""Train the trajectory controller: closed loop, back-propagating through the whole scan (docs/CONTROLLER.md).

    python -m train.controller --out RUN --steps N [--minutes M] [--dataset DIR --held-out ID,ID]
        [--real-share 0.5] [--caption-features class|seeded|minilm | --bundle B] [--weight-warp-rate W ...]

Each step draws a batch of procedural and real paths (train/controller_batches.py), samples waypoints in
the five modes, rolls the controller out from the waypoints alone and descends the weighted losses of
train/losses.py, plus the body-aware ones of train/body_losses.py when their weights are > 0. The loop,
checkpoints (with the grain iterator state) and logs are train/loop.py's. OUT holds config.json,
metrics.jsonl, checkpoints/, controller_caption_features.npz and at the end controller/ (a component
directory whose meta records the caption features it was trained on).
"""

import argparse
import dataclasses
import functools
import os
import sys

import jax
import optax

from t2mjax.persistence import components
from t2mjax import controller as ctrl
from t2mjax.core.argtypes import positive_float, positive_int, seed_int
from train import body_losses, controller_batches, controller_captions, controller_eval, holdout, loop, losses, options
from train.controller_config import SIZES, TrainConfig, controller_config


def make_optimizer(tcfg, total_steps):
    decay = tcfg.decay_steps or total_steps
    schedule = tcfg.lr if not decay else optax.cosine_decay_schedule(tcfg.lr, decay, alpha=tcfg.lr_final / tcfg.lr)
    return optax.chain(optax.clip_by_global_norm(tcfg.grad_clip), optax.adam(schedule))


def initial_state(ccfg, tcfg, seed, total_steps=None):
    params = ctrl.init(jax.random.PRNGKey(seed), ccfg)
    return {"params": params, "opt_state": make_optimizer(tcfg, total_steps).init(params)}


def loss_fn(params, batch, ccfg, tcfg):
    """(total loss, {term: value}) of one batch."""
    T = tcfg.window
    out = ctrl.rollout(params, ccfg, batch["caption"], batch["waypoints"], batch["mask"], T, num_steps=T,
                       start_heading_B=batch.get("start_heading"))
    terms = losses.loss_terms(out, batch, ccfg, tcfg, T)
    if tcfg.body_aware:
        terms.update(body_losses.body_terms(out.P, out.head, out.delta, batch["body"], ccfg.fps, tcfg.moving_speed))
    return losses.total_loss(terms, tcfg), terms


@functools.lru_cache(maxsize=4)  # configs are hashable: a resumed run in the same process reuses the compile
def make_train_step(ccfg, tcfg, total_steps=None):
    optimizer = make_optimizer(tcfg, total_steps)

    @jax.jit
    def train_step(state, batch, key):
        del key  # the batch carries all the randomness
        (loss, terms), grads = jax.value_and_grad(functools.partial(loss_fn, ccfg=ccfg, tcfg=tcfg), has_aux=True)(
            state["params"], batch)
        updates, opt_state = optimizer.update(grads, state["opt_state"], state["params"])
        state = {"params": optax.apply_updates(state["params"], updates), "opt_state": opt_state}
        return state, {"loss": loss, "grad_norm": optax.tree.norm(grads), **terms}

    return train_step


def export(out_dir, ccfg, params, table, bundle_dir, description):
    """OUT/controller: the trained controller as a component directory (what bundles are assembled from)."""
    meta = {"source": "train.controller", "num_parameters": ctrl.num_parameters(params),
            "caption_features": table.meta(bundle_dir), **description}
    return components.save(f"{out_dir}/controller", "controller", params, ccfg, meta, force=True)


def train(out_dir, ccfg, tcfg, budget, dataset_dir=None, held_out=None, caption_kind="class", bundle_dir=None,
          seed=0, eval_every=0, log_every=10, checkpoint_every=200, workers=0, progress=True):
    """Run (or resume) training; returns (loop.LoopResult, the exported component)."""
    if tcfg.window > ccfg.max_frames:
        raise ValueError(f"window: {tcfg.window} is above the controller's max_frames = {ccfg.max_frames}")
    dataset_dir = None if dataset_dir is None else os.fspath(dataset_dir)
    bundle_dir = None if bundle_dir is None else os.fspath(bundle_dir)
    dataset, split = None, {"rule": "procedural paths only"}
    if dataset_dir is not None:
        dataset, split = holdout.open_dataset(dataset_dir, held_out)
        controller_batches.data.long_enough(dataset, holdout.TRAIN, tcfg.window)
        split["too_short_for_the_window"] = controller_batches.data.short_clips(dataset, holdout.TRAIN, tcfg.window)
    elif tcfg.body_aware:
        raise ValueError("body-aware terms: need --dataset (the bodies they recompose come from its clips)")
    texts = controller_batches.training_captions(dataset, holdout.TRAIN)
    if dataset is not None:
        texts += controller_batches.training_captions(dataset, holdout.HELD_OUT)
    run_dir = loop.RunDir(out_dir, {"controller": ccfg.to_dict(), "train": tcfg.to_dict(), "seed": seed,
                                    "dataset": dataset_dir, "split": split, "caption_features": caption_kind,
                                    "bundle": bundle_dir,
                                    # the cosine runs over the step budget unless decay_steps fixes its length
                                    "schedule_steps": tcfg.decay_steps or budget.steps})
    table = controller_captions.build(caption_kind, texts, ccfg.caption_dim, bundle_dir, run_dir.path)
    batches = controller_batches.MixedBatches(tcfg, table, seed, dataset, holdout.TRAIN, workers)
    sets = controller_eval.eval_sets(tcfg, table, seed, dataset, holdout.HELD_OUT)
    schedule_steps = tcfg.decay_steps or budget.steps  # also the compile cache's key: a resume reuses the step
    result = loop.run(run_dir, state=initial_state(ccfg, tcfg, seed, schedule_steps),
                      step_fn=make_train_step(ccfg, tcfg, schedule_steps), iterator=batches,
                      inputs=lambda batch: batch, key=jax.random.PRNGKey(seed), budget=budget,
                      evaluate=controller_eval.make_evaluate(ccfg, tcfg, sets), eval_every=eval_every,
                      log_every=log_every, checkpoint_every=checkpoint_every, progress=progress, desc="controller",
                      show=("loss", "waypoint"))
    params = loop.host_state(result.state)["params"]
    description = {"split": split, "steps": result.step, "train_seconds": round(result.elapsed_s, 1),
                   "held_out_figures": result.eval_metrics}
    return result, export(run_dir.path, ccfg, params, table, bundle_dir, description)


def _parse(argv):
    parser = argparse.ArgumentParser(prog="python -m train.controller", description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", required=True, help="run directory (resumed when it holds checkpoints)")
    parser.add_argument("--minutes", type=positive_float, default=None, help="wall-time budget of the loop")
    parser.add_argument("--steps", type=positive_int, default=None,
                        help="step budget (the cosine learning-rate decay runs over it unless --decay-steps)")
    parser.add_argument("--dataset", default=None, help="a dataset built by `t2mjax data build` (real paths, "
                                                        "bodies, held-out windows); without it, procedural only")
    parser.add_argument("--held-out", type=options.clip_names, default=None,
                        help="clip ids (or their last part) held out with their mirrored copies (default: the "
                             "dataset's hash split)")
    parser.add_argument("--caption-features", choices=[k for k in controller_captions.KINDS if k != "clip"],
                        default=None, help="class (keyword classes), seeded (t2mjax.text.captions.seeded_feature) or "
                                           "minilm (all-MiniLM-L6-v2: --bundle's, else the installed package's); "
                                           "default class, or clip with --bundle")
    parser.add_argument("--bundle", default=None, help="a bundle whose CLIP text tower encodes the captions (with "
                                                       "--caption-features minilm: a bundle or minilm component)")
    parser.add_argument("--caption-dim", type=positive_int, default=None,
                        help="the controller's caption width (default: the width of the chosen features)")
    parser.add_argument("--size", choices=list(SIZES), default="small", help="model size preset (default small)")
    parser.add_argument("--no-prior", action="store_true", help="train without the pure-pursuit prior")
    parser.add_argument("--seed", type=seed_int, default=0)
    parser.add_argument("--eval-every", type=options.non_negative_int, default=0,
                        help="steps between held-out evaluations (0: only at the end)")
    parser.add_argument("--log-every", type=positive_int, default=10)
    parser.add_argument("--checkpoint-every", type=positive_int, default=200)
    parser.add_argument("--workers", type=options.non_negative_int, default=0, help="grain worker processes")
    parser.add_argument("--no-progress", action="store_true")
    for field in dataclasses.fields(TrainConfig):
        if field.type in (int, float):
            parser.add_argument("--" + field.name.replace("_", "-"), type=field.type, default=field.default)
    args = parser.parse_args(argv)
    if args.minutes is None and args.steps is None:
        parser.error("give --minutes and/or --steps")
    if args.bundle is not None and args.caption_features not in (None, "minilm"):
        parser.error("--bundle means CLIP caption features; leave out --caption-features")
    kind = args.caption_features or ("clip" if args.bundle is not None else "class")
    values = {f.name: getattr(args, f.name) for f in dataclasses.fields(TrainConfig) if f.type in (int, float)}
    tcfg = TrainConfig(**values)
    caption_dim = args.caption_dim or controller_captions.feature_width(kind, args.bundle)
    # Free rows need a prior that does not stand when no waypoint is left to pursue (ControllerConfig.free_pace).
    ccfg = controller_config(args.size, caption_dim, pursuit_prior=not args.no_prior, max_frames=300,
                             free_pace=tcfg.free_share > 0)
    return args, kind, ccfg, tcfg


def main(argv=None):
    args, kind, ccfg, tcfg = _parse(argv)
    result, component = train(args.out, ccfg, tcfg, loop.Budget(minutes=args.minutes, steps=args.steps),
                              args.dataset, args.held_out, kind, args.bundle, args.seed, args.eval_every,
                              args.log_every, args.checkpoint_every, args.workers, not args.no_progress)
    print(loop.summary_json(result, component))
    return 0


if __name__ == "__main__":
    sys.exit(main())
