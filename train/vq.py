"""Train the VQ-VAE on a built dataset: T2M-GPT's recipe (T2M_GPT_SPEC.md 6.1) with optax, resumable.

    t2mjax train vq --dataset DIR --out OUT [--minutes M] [--steps N] [--held-out ID[,ID]] [sizes] [recipe]

Random windows of the train clips (t2mjax.data.vq_loader), SmoothL1 reconstruction + position term +
commitment, EMA codebook with dead-code reset, AdamW with warm-up and step decay (train/steps.py). The
codebook is drawn from the first batch, which is also step 1's. OUT holds config.json, metrics.jsonl,
checkpoints/ (state + loader state; rerunning with the same OUT resumes), and at the end vq/ (a component
directory) and stats/ (the bones_stats it was trained with). Evaluation: MPJPE in cm, reconstruction terms and
codebook perplexity over the whole train clips and over the held-out clips (train/vq_clip_eval.py).
"""

import argparse
import os
import sys

import jax
import numpy as np

from t2mjax.persistence import assemble, components
from t2mjax import vq
from t2mjax.core.argtypes import positive_float, positive_int
from t2mjax.data import loader, records, transforms
from train import holdout, loop, options, parallel, steps, vq_clip_eval, vq_eval, vq_features, vq_objective
from train.optim import VQ_OPTIM

# A small VQ for a default model that ships (docs and figures: bench/results/train_body.md).
DEFAULT_SIZES = dict(nb_code=512, code_dim=128, width=128, depth=3, dilation_growth_rate=3)
DEFAULT_RECIPE = dict(window=64, batch_size=32, commit=0.02, loss_vel=0.5, recons_loss="l1_smooth")
DEFAULT_OPTIM = dict(lr=2e-4, b1=VQ_OPTIM.b1, b2=VQ_OPTIM.b2, weight_decay=VQ_OPTIM.weight_decay, warm_up=200,
                     decay_steps=(4000,), gamma=VQ_OPTIM.gamma)
DEFAULT_ROOT_MODE = "delta"
DEFAULT_ROOT_WEIGHT = 10.0  # why: bench/results/train_body.md ("Root mode")
INPUT_KEYS = steps.VQ_BATCH_KEYS


def training_stats(dataset, mode, root_weight=1.0):
    """(stats, mode) the VQ trains with: the dataset's bones_stats recomputed for the root mode (369-d clips), or
    the dataset's own for 263-d clips (mode None: as stored)."""
    base = dataset.stats()
    if base is None:
        raise ValueError(f"dataset: {dataset.directory} has no bones_stats (build it with `t2mjax data build`)")
    if dataset.kind != records.SOMA369:
        if mode not in (None, "absolute"):
            raise ValueError(f"root_mode: {mode!r} applies to {records.SOMA369} clips; {dataset.directory} holds "
                             f"{dataset.kind}")
        return base, None
    mode = mode or DEFAULT_ROOT_MODE
    stats = vq_features.mode_stats(dataset, dataset.positions(holdout.TRAIN), mode, base, root_weight)
    read = vq_features.stats_mode(stats)
    if read != mode:
        raise ValueError(f"root_mode: the {mode!r} stats of {dataset.directory} read as {read!r} "
                         f"(motion.detect_root_mode), so a bundle would decode them wrongly; use --root-mode {read}")
    return stats, mode


def vq_config(stats, sizes):
    width = len(stats["ActiveDims"]) if "ActiveDims" in stats else len(stats["Mean"])
    return vq.VQConfig(input_width=width, **sizes)


def make_iterator(dataset, stats, mode, window, batch_size, seed, workers):
    """Random windows of the train clips in `mode`, normalised: {'features' [B, window, A], ...}."""
    chain = [transforms.RandomWindow(window), vq_features.normaliser(stats)]
    if mode is not None:
        chain.insert(0, vq_features.InMode(mode))
    return iter(loader.make_loader(dataset, chain, batch_size=batch_size, seed=seed, split=holdout.TRAIN,
                                   min_frames=window, worker_count=workers))


def train_config(stats, recipe, optim):
    objective = vq_objective.VQObjective(vq_objective.position_dims(len(stats["Mean"]), stats.get("ActiveDims")),
                                         commit=recipe["commit"], loss_vel=recipe["loss_vel"],
                                         recons_loss=recipe["recons_loss"])
    return steps.VQTrainConfig(objective, optim)


def export(out_dir, state, cfg, stats, meta):
    """OUT/vq (component) and OUT/stats (the four bones_stats arrays); returns the saved Component."""
    stats_dir = os.path.join(out_dir, "stats")
    os.makedirs(stats_dir, exist_ok=True)
    for name, array in stats.items():
        np.save(os.path.join(stats_dir, f"{name}.npy"), np.asarray(array), allow_pickle=False)
    variables = vq_clip_eval.inference_variables(state)
    meta = {**meta, "stats_digest": assemble.stats_digest(stats)}
    return components.save(os.path.join(out_dir, "vq"), "vq", variables, cfg, meta, force=True)


def train(out_dir, dataset_dir, *, sizes, recipe, optim, budget, held_out=None, seed=0, eval_every=0,
          log_every=10, checkpoint_every=500, workers=0, progress=True):
    """Run (or resume) a VQ training run; returns (LoopResult, saved Component).

    sizes: VQConfig fields other than input_width (read off the stats). recipe: window, batch_size, commit,
    loss_vel, recons_loss, root_mode. optim: a train.optim.OptimConfig.
    """
    dataset, split = holdout.open_dataset(dataset_dir, held_out)
    stats, mode = training_stats(dataset, recipe.get("root_mode"), recipe.get("root_weight", 1.0))
    cfg = vq_config(stats, sizes)
    tcfg = train_config(stats, recipe, optim)
    window, batch_size = recipe["window"], recipe["batch_size"]
    if window % cfg.frames_per_token:
        raise ValueError(f"window: {window} frames must be a multiple of {cfg.frames_per_token} (frames per token)")
    run_dir = loop.RunDir(out_dir, {"trainer": "vq", "dataset": str(dataset.directory), "split": split,
                                    "vq": cfg.to_dict(), "train": tcfg.to_dict(), "window": window,
                                    "batch_size": batch_size, "seed": seed, "root_mode": mode,
                                    "root_weight": recipe.get("root_weight", 1.0)})
    if not split["held_out"]:
        print(f"train vq: no held-out clips ({split['rule']} left 'val' empty); name some with --held-out",
              file=sys.stderr)
    iterator = make_iterator(dataset, stats, mode, window, batch_size, seed, workers)
    first = next(iterator)
    init_key, key = jax.random.split(jax.random.key(seed))
    state = steps.init_vq_state(init_key, cfg, tcfg, first["features"])
    mesh = parallel.data_mesh()
    step_fn = steps.make_vq_train_step(cfg, tcfg, mesh)
    # t2mjax decodes only the 369 layout to joints: a 263-d VQ is evaluated in feature space alone.
    layout = vq_eval.BodyLayout.from_stats(stats) if dataset.kind == records.SOMA369 else None
    eval_step = steps.make_vq_eval_step(cfg, tcfg, layout)
    encode = vq_clip_eval.make_encoder(cfg)
    sets = {name: vq_clip_eval.clip_inputs(dataset, dataset.positions(split_name), stats, mode, cfg.frames_per_token)
            for name, split_name in (("train", holdout.TRAIN), ("held_out", holdout.HELD_OUT))}

    def evaluate(state):
        flat = {}
        for name, clips in sets.items():
            for metric, value in vq_clip_eval.evaluate(eval_step, encode, state, cfg, clips).items():
                flat[f"{name}_{metric}"] = value
        return flat

    result = loop.run(run_dir, state=state, step_fn=step_fn, iterator=iterator, key=key, budget=budget, mesh=mesh,
                      inputs=lambda batch: loop.stack_inputs(batch, INPUT_KEYS), evaluate=evaluate,
                      first_batch=first, eval_every=eval_every, log_every=log_every,
                      checkpoint_every=checkpoint_every, progress=progress, desc="vq",
                      show=("loss", "recon", "perplexity"))
    meta = {"source": "train.vq", "dataset": str(dataset.directory), "split": split, "steps": result.step,
            "train": tcfg.to_dict(), "window": window, "batch_size": batch_size, "seed": seed, "root_mode": mode,
            "root_weight": recipe.get("root_weight", 1.0),
            "num_parameters": int(sum(np.size(leaf) for leaf in jax.tree_util.tree_leaves(result.state["params"]))),
            "eval": result.eval_metrics}
    saved = export(run_dir.path, loop.host_state(result.state), cfg, stats, meta)
    run_dir.log({"step": result.step, "exported": saved.path})
    return result, saved


def _parse(argv):
    parser = argparse.ArgumentParser(prog="t2mjax train vq", description=__doc__.split("\n\n")[0])
    options.add_run_options(parser)
    sizes = parser.add_argument_group("sizes (VQConfig; the input width is read off the dataset's stats)")
    for name, value in DEFAULT_SIZES.items():
        sizes.add_argument("--" + name.replace("_", "-"), type=positive_int, default=value, help=f"default {value}")
    sizes.add_argument("--mu", type=float, default=0.99, help="EMA decay of the codebook (default 0.99)")
    sizes.add_argument("--quantizer", choices=("ema_reset", "orig"), default="ema_reset")
    recipe = parser.add_argument_group("recipe (T2M_GPT_SPEC.md 6.1)")
    recipe.add_argument("--window", type=positive_int, default=DEFAULT_RECIPE["window"],
                        help=f"frames per training window, a multiple of 4 (default {DEFAULT_RECIPE['window']})")
    recipe.add_argument("--batch-size", type=positive_int, default=DEFAULT_RECIPE["batch_size"],
                        help=f"windows per step, divisible by the device count (default {DEFAULT_RECIPE['batch_size']})")
    recipe.add_argument("--commit", type=options.non_negative_float, default=DEFAULT_RECIPE["commit"],
                        help="commitment weight (default 0.02)")
    recipe.add_argument("--loss-vel", type=options.non_negative_float, default=DEFAULT_RECIPE["loss_vel"],
                        help="weight of the joint-position term (default 0.5)")
    recipe.add_argument("--recons-loss", choices=vq_objective.RECONSTRUCTION_LOSSES, default="l1_smooth")
    recipe.add_argument("--root-mode", choices=("delta", "absolute"), default=None,
                        help=f"root dims 0:5 of 369-d clips as per-frame steps or absolute values (default "
                             f"{DEFAULT_ROOT_MODE}; 263-d clips are used as stored)")
    recipe.add_argument("--root-weight", type=positive_float, default=DEFAULT_ROOT_WEIGHT,
                        help="divide the Std of root x and z by this, so that their errors weigh more (default "
                             f"{DEFAULT_ROOT_WEIGHT}; 369-d clips)")
    options.add_optim_options(recipe, **DEFAULT_OPTIM)
    args = parser.parse_args(argv)
    budget = options.budget(parser, args)
    sizes = {name: getattr(args, name) for name in DEFAULT_SIZES}
    sizes.update(mu=args.mu, quantizer=args.quantizer)
    recipe = {name: getattr(args, name) for name in DEFAULT_RECIPE}
    recipe.update(root_mode=args.root_mode, root_weight=args.root_weight)
    try:
        optim = options.optim_config(args)
    except ValueError as error:
        parser.error(str(error))
    return args, sizes, recipe, optim, budget


def main(argv=None):
    args, sizes, recipe, optim, budget = _parse(argv)
    try:
        result, saved = train(args.out, args.dataset, sizes=sizes, recipe=recipe, optim=optim, budget=budget,
                              **options.run_options(args))
    except (ValueError, FileNotFoundError, FloatingPointError) as error:
        print(f"t2mjax train vq: error: {error}", file=sys.stderr)
        return 1
    print(loop.summary_json(result, saved))
    return 0


if __name__ == "__main__":
    sys.exit(main())
