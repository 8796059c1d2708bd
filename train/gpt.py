"""Train the body GPT on a dataset tokenised by a trained VQ: T2M-GPT's objective, standard or windowed.

    t2mjax train gpt --dataset DIR --vq VQ_DIR --out OUT [--windowed] [--bundle B | --caption-features seeded] ...

The train clips are tokenised once (t2mjax.data.token_rows) with the VQ and the stats it was trained with
(train/gpt_data.py). Rows come from t2mjax.data.gpt_loader (a random caption and its segment, the 1/3 edge
drop, END, PAD); the objective (train/gpt_objective.py) adds teacher forcing with pkeep corruption and, with
--windowed, windows cut anywhere in whole rows with up to --window context tokens, as the sliding-window
sampler feeds the model. Caption features: the CLIP text tower of --bundle, or seeded vectors per caption
(t2mjax.text.captions.seeded_feature; the kinds are t2mjax.text.caption_features', the table train/controller_captions.py's),
recorded in the component's meta. OUT holds config.json, metrics.jsonl, checkpoints/ (resumed on a rerun), the
caption feature cache (controller_captions.CACHE) and at the end gpt/ (a component directory).
Evaluation: teacher-forced loss and token accuracy on held-out clips and on the training windows.
"""

import argparse
import os
import sys

import jax
import numpy as np

from t2mjax.persistence import assemble, components
from t2mjax import gpt
from t2mjax.runtime import pipeline
from t2mjax.core.argtypes import positive_int
from train import controller_captions, gpt_data, gpt_objective, holdout, loop, options, parallel, steps
from train.optim import GPT_OPTIM

# A small body GPT for a default model that ships (bench/results/train_body.md says why these sizes).
DEFAULT_SIZES = dict(embed_dim=192, num_layers=2, n_head=6, fc_rate=4, block_size=51)
DEFAULT_OPTIM = dict(lr=GPT_OPTIM.lr, b1=GPT_OPTIM.b1, b2=GPT_OPTIM.b2, weight_decay=GPT_OPTIM.weight_decay,
                     warm_up=GPT_OPTIM.warm_up_iter, decay_steps=GPT_OPTIM.milestones, gamma=GPT_OPTIM.gamma)
EVAL_REPEATS = 8  # windows drawn per evaluation row in windowed mode
EVAL_ROWS = 512  # caption rows per evaluated set: the corpus' 31,922 in one batch asked for 137 GB
INPUT_KEYS = ("ids", "length", "has_end")
CAPTION_KINDS = ("clip", "seeded", "minilm")  # of t2mjax.text.caption_features.KINDS; caption classes are the controller's


def caption_table(out_dir, kind, texts, bundle_dir=None):
    """The run's {caption: feature} table (train/controller_captions.py), cached in OUT."""
    if kind not in CAPTION_KINDS:
        raise ValueError(f"caption_features: kind must be one of {list(CAPTION_KINDS)} for the GPT, got {kind!r}")
    if kind == "clip" and bundle_dir is None:
        raise ValueError("caption_features: 'clip' needs --bundle B (a bundle with a CLIP text tower)")
    width = controller_captions.feature_width(kind, bundle_dir)
    return controller_captions.build(kind, texts, width, bundle_dir, out_dir)


def objective_for(cfg, recipe):
    window = recipe.get("window") or pipeline.sampler_window(cfg)
    return gpt_objective.GPTObjective(pkeep=recipe["pkeep"], windowed=recipe["windowed"], window=window,
                                      fresh_start_prob=recipe["fresh_start_prob"],
                                      caption_drop_prob=recipe["caption_drop"])


def train(out_dir, dataset_dir, vq_dir, *, sizes, recipe, optim, budget, caption_kind="seeded", bundle_dir=None,
          stats_dir=None, held_out=None, seed=0, eval_every=0, log_every=10, checkpoint_every=500, workers=0,
          progress=True):
    """Run (or resume) a GPT training run; returns (LoopResult, saved Component).

    sizes: GPTConfig fields but num_vq (the VQ's nb_code) and clip_dim (the caption features' width). recipe:
    batch_size, pkeep, windowed, window (None: the sampler's), fresh_start_prob, caption_drop.
    """
    dataset, split = holdout.open_dataset(dataset_dir, held_out)
    vq_component, stats, mode, stats_folder = gpt_data.load_vq(vq_dir, dataset, stats_dir)
    texts = gpt_data.dataset_captions(dataset)
    os.makedirs(out_dir, exist_ok=True)
    features = caption_table(out_dir, caption_kind, texts, bundle_dir)
    cfg = gpt.GPTConfig(num_vq=vq_component.config.nb_code, clip_dim=features.width, **sizes)
    tcfg = steps.GPTTrainConfig(objective_for(cfg, recipe), optim)
    vq_digest = assemble.component_digest(vq_dir)
    run_dir = loop.RunDir(out_dir, {"trainer": "gpt", "dataset": str(dataset.directory), "split": split,
                                    "vq_digest": vq_digest, "gpt": cfg.to_dict(), "train": tcfg.to_dict(),
                                    "batch_size": recipe["batch_size"], "seed": seed, "caption_features": caption_kind})
    if not split["held_out"]:
        print(f"train gpt: no held-out clips ({split['rule']} left 'val' empty); name some with --held-out",
              file=sys.stderr)
    fpt = vq_component.config.frames_per_token
    encode_fn = gpt_data.make_encode_fn(vq_component, stats, mode)
    tokens = {name: gpt_data.tokenise(dataset, encode_fn, split_name, seed, fpt)
              for name, split_name in (("train", holdout.TRAIN), ("held_out", holdout.HELD_OUT))}
    run_dir.log({"tokenised": {name: sum(len(ids) for ids in rows.values()) for name, rows in tokens.items()}})
    width = max(cfg.block_size, gpt_data.longest(tokens["train"]) + 1) if recipe["windowed"] else cfg.block_size
    iterator = iter(loader_for(dataset, tokens["train"], cfg, width, recipe["batch_size"], seed, workers, fpt))
    init_key, key = jax.random.split(jax.random.key(seed))
    state = steps.init_gpt_state(init_key, cfg, tcfg)
    mesh = parallel.data_mesh()
    step_fn = steps.make_gpt_train_step(cfg, tcfg, mesh)
    eval_step = steps.make_gpt_eval_step(cfg, tcfg)
    repeats = EVAL_REPEATS if recipe["windowed"] else 1
    sets = {}
    for name, rows in tokens.items():
        built = gpt_data.caption_rows(dataset, rows, cfg.end_id, cfg.pad_id, fpt)
        if built is not None:
            built = gpt_data.tile(gpt_data.spread(built, EVAL_ROWS), repeats)
            sets[name] = {**loop.stack_inputs(built, INPUT_KEYS), "cond": features.batch(built["caption"])}
    eval_key = jax.random.key(seed + 1)  # fixed: the same windows at every evaluation

    def inputs(batch):
        return {**loop.stack_inputs(batch, INPUT_KEYS), "cond": features.batch(batch["caption"])}

    def evaluate(state):
        flat = {}
        for name, batch in sets.items():
            for metric, value in loop.floats(eval_step(state, batch, eval_key)).items():
                flat[f"{name}_{metric}"] = value
        return flat

    result = loop.run(run_dir, state=state, step_fn=step_fn, iterator=iterator, key=key, budget=budget, mesh=mesh,
                      inputs=inputs, evaluate=evaluate, eval_every=eval_every, log_every=log_every,
                      checkpoint_every=checkpoint_every, progress=progress, desc="gpt",
                      show=("loss", "token_accuracy"))
    meta = {"source": "train.gpt", "dataset": str(dataset.directory), "split": split, "steps": result.step,
            "vq": os.path.abspath(vq_dir), "vq_digest": vq_digest, "stats_digest": assemble.stats_digest(stats),
            "stats": os.path.abspath(stats_folder), "caption_features": features.meta(bundle_dir),
            "train": tcfg.to_dict(),
            "batch_size": recipe["batch_size"], "seed": seed,
            "num_parameters": int(sum(np.size(leaf) for leaf in jax.tree_util.tree_leaves(result.state["params"]))),
            "eval": result.eval_metrics}
    saved = components.save(os.path.join(run_dir.path, "gpt"), "gpt", {"params": loop.host_state(result.state)["params"]},
                            cfg, meta, force=True)
    run_dir.log({"step": result.step, "exported": saved.path})
    return result, saved


def loader_for(dataset, tokens_by_clip, cfg, width, batch_size, seed, workers, frames_per_token):
    from t2mjax.data import loader

    return loader.gpt_loader(dataset, tokens_by_clip, nb_code=cfg.num_vq, block_size=width, batch_size=batch_size,
                             seed=seed, split=holdout.TRAIN, frames_per_token=frames_per_token, worker_count=workers)


def _parse(argv):
    parser = argparse.ArgumentParser(prog="t2mjax train gpt", description=__doc__.split("\n\n")[0])
    options.add_run_options(parser)
    parser.add_argument("--vq", required=True, help="a trained VQ component directory (e.g. RUN/vq of train vq)")
    parser.add_argument("--stats", default=None,
                        help="the stats the VQ was trained with (default: the VQ run's stats/, else the dataset's)")
    parser.add_argument("--bundle", default=None, help="a bundle whose CLIP text tower encodes the captions (with "
                                                       "--caption-features minilm: a bundle or minilm component)")
    parser.add_argument("--caption-features", choices=CAPTION_KINDS, default=None,
                        help="clip (needs --bundle), seeded (a fixed random vector per caption) or minilm "
                             "(all-MiniLM-L6-v2, from --bundle or the installed package); default: clip with "
                             "--bundle, else seeded")
    sizes = parser.add_argument_group("sizes (GPTConfig; num_vq is the VQ's, clip_dim the caption features')")
    for name, value in DEFAULT_SIZES.items():
        sizes.add_argument("--" + name.replace("_", "-"), type=positive_int, default=value, help=f"default {value}")
    recipe = parser.add_argument_group("recipe (T2M_GPT_SPEC.md 3.2-3.3, 6.2)")
    recipe.add_argument("--batch-size", type=positive_int, default=32, help="rows per step (default 32)")
    recipe.add_argument("--pkeep", type=float, default=0.5,
                        help="probability of keeping each input token (default 0.5; -1: drawn per batch)")
    recipe.add_argument("--windowed", action="store_true",
                        help="windows cut anywhere in whole rows, with up to --window context tokens")
    recipe.add_argument("--window", type=positive_int, default=None,
                        help="most context tokens of a windowed row (default: the sampler's, half the block)")
    recipe.add_argument("--fresh-start-prob", type=options.probability, default=0.25,
                        help="windowed: share of rows started at their beginning with no context (default 0.25)")
    recipe.add_argument("--caption-drop", type=options.probability, default=0.0,
                        help="probability of replacing a row's caption feature by zeros (default 0)")
    options.add_optim_options(recipe, **DEFAULT_OPTIM)
    args = parser.parse_args(argv)
    budget = options.budget(parser, args)
    kind = args.caption_features or ("clip" if args.bundle else "seeded")
    if kind == "clip" and args.bundle is None:
        parser.error("--caption-features clip needs --bundle B (there are no CLIP weights otherwise)")
    if kind == "seeded" and args.bundle is not None:
        parser.error("--bundle is only read for --caption-features clip or minilm")
    try:
        optim = options.optim_config(args)
    except ValueError as error:
        parser.error(str(error))
    sizes = {name: getattr(args, name) for name in DEFAULT_SIZES}
    recipe = {name: getattr(args, name) for name in ("batch_size", "pkeep", "windowed", "window", "fresh_start_prob",
                                                      "caption_drop")}
    return args, kind, sizes, recipe, optim, budget


def main(argv=None):
    args, kind, sizes, recipe, optim, budget = _parse(argv)
    try:
        result, saved = train(args.out, args.dataset, args.vq, sizes=sizes, recipe=recipe, optim=optim, budget=budget,
                              caption_kind=kind, bundle_dir=args.bundle, stats_dir=args.stats,
                              **options.run_options(args))
    except (ValueError, FileNotFoundError, KeyError, FloatingPointError) as error:
        print(f"t2mjax train gpt: error: {error}", file=sys.stderr)
        return 1
    print(loop.summary_json(result, saved))
    return 0


if __name__ == "__main__":
    sys.exit(main())
