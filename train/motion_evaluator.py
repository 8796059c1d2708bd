"""Train the body evaluator (t2mjax/nn/motion_evaluator.py) on a labelled dataset's training-split ground truth.

    nice .venv/bin/python -m train.motion_evaluator --dataset runs/corpus-bandai --out t2mjax/weights/motion-evaluator \
        [--minutes 4] [--window 64] [--batch 64] [--seed 0]

Each step draws a batch of windows: a content x style cell uniformly (so that small cells count), a training
clip of it, a start in the clip. Cross-entropy of the content head plus that of the style head, Adam. At the
end: accuracy of both heads on every window and on every clip (mean logits over its windows) of the held-out
split (test), written into the component's meta and printed. Mirrored copies are left out (their labels are
the mirrored content, but the split holds their originals' takes).
"""

import argparse
import json
import math
import pathlib
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np
import optax

from t2mjax.persistence import components
from t2mjax.nn import motion_evaluator
from t2mjax.core.argtypes import existing_dir, positive_float, positive_int, seed_int
from t2mjax.data import label_captions, store
from t2mjax.evaluation import body_fidelity, labels as labels_io

STD_FLOOR = 1e-2  # near-constant dims (rigid leaves, contacts of a seldom-lifted foot) are not blown up


def labelled_clips(dataset, split):
    """[(features [T, 369] float32, content, style)] of the non-mirrored clips of `split`."""
    positions = [p for p in dataset.positions(split, min_frames=2) if dataset.clips[p].get("mirror_of") is None]
    found = labels_io.require_labels(dataset, [dataset.clips[p]["id"] for p in positions])
    return [(np.asarray(dataset.features(p), np.float32), *found[dataset.clips[p]["id"]]) for p in positions]


def _vocabulary(known, present):
    return tuple([name for name in known if name in present] + sorted(set(present) - set(known)))


def _sample(rng, clips, cells, window, batch):
    chosen, out = [], []
    for cell in rng.integers(0, len(cells), batch):
        members = cells[cell]
        chosen.append(members[rng.integers(0, len(members))])
        features = clips[chosen[-1]][0]
        if len(features) < window:
            out.append(labels_io.windows(features, window)[0])
        else:
            start = int(rng.integers(0, len(features) - window + 1))
            out.append(features[start:start + window])
    return np.stack(out), chosen  # windows [B, W, 369], clip indices


def _stats(clips, window):
    windows = np.concatenate([labels_io.windows(f, window, stride=window) for f, _, _ in clips])
    body_features = jax.jit(motion_evaluator.body_features)
    features = np.concatenate([np.asarray(body_features(windows[i:i + 512]))
                               for i in range(0, len(windows), 512)]).reshape(-1, motion_evaluator.INPUT_DIM)
    return features.mean(0).astype(np.float32), np.maximum(features.std(0), STD_FLOOR).astype(np.float32)


def held_out_accuracy(component, clips):
    """{"windows": {"content", "style"}, "clips": {...}, "clips_count", "windows_count"} on `clips`."""
    cfg = component.config
    _, content, style = body_fidelity.embed(component, [f for f, _, _ in clips])
    per_window = [labels_io.windows(f, cfg.window) for f, _, _ in clips]
    window_logits = body_fidelity.embed(component, [w for ws in per_window for w in ws])
    repeat = [len(ws) for ws in per_window]
    window_contents = np.repeat([c for _, c, _ in clips], repeat)
    window_styles = np.repeat([s for _, _, s in clips], repeat)
    return {"clips_count": len(clips), "windows_count": int(sum(repeat)),
            "clips": {"content": body_fidelity.accuracy(content, cfg.contents, [c for _, c, _ in clips]),
                      "style": body_fidelity.accuracy(style, cfg.styles, [s for _, _, s in clips])},
            "windows": {"content": body_fidelity.accuracy(window_logits[1], cfg.contents, window_contents),
                        "style": body_fidelity.accuracy(window_logits[2], cfg.styles, window_styles)}}


def train(dataset, minutes, window=64, batch=64, lr=1e-3, seed=0, max_steps=None, progress=True):
    """(component variables, config, {"steps", "seconds", "train_clips"}) trained for `minutes` (or max_steps)."""
    clips = labelled_clips(dataset, "train")
    if not clips:
        raise ValueError(f"dataset {dataset.directory}: no clip in the train split")
    cfg = motion_evaluator.EvaluatorConfig(
        contents=_vocabulary(label_captions.DEFAULT_CONTENTS, {c for _, c, _ in clips}),
        styles=_vocabulary(label_captions.DEFAULT_STYLES, {s for _, _, s in clips}), window=window)
    content_index = {name: i for i, name in enumerate(cfg.contents)}
    style_index = {name: i for i, name in enumerate(cfg.styles)}
    cells = {}
    for i, (_, content, style) in enumerate(clips):
        cells.setdefault((content, style), []).append(i)
    cell_list = [cells[key] for key in sorted(cells)]
    variables = motion_evaluator.init(jax.random.PRNGKey(seed), cfg)
    mean, std = _stats(clips, window)
    variables["stats"] = {"mean": jnp.asarray(mean), "std": jnp.asarray(std)}
    optimiser = optax.adam(lr)
    state = optimiser.init(variables["params"])

    @jax.jit
    def step(params, state, windows, content, style):
        def loss_fn(params):
            _, content_logits, style_logits = motion_evaluator.apply({**variables, "params": params}, cfg, windows)
            return (optax.softmax_cross_entropy_with_integer_labels(content_logits, content).mean()
                    + optax.softmax_cross_entropy_with_integer_labels(style_logits, style).mean())
        loss, grads = jax.value_and_grad(loss_fn)(params)
        updates, state = optimiser.update(grads, state, params)
        return optax.apply_updates(params, updates), state, loss

    rng = np.random.default_rng(seed)
    params, started, steps, losses = variables["params"], time.perf_counter(), 0, []
    while time.perf_counter() - started < 60.0 * minutes and (max_steps is None or steps < max_steps):
        windows, members = _sample(rng, clips, cell_list, window, batch)
        content = np.array([content_index[clips[m][1]] for m in members], np.int32)
        style = np.array([style_index[clips[m][2]] for m in members], np.int32)
        params, state, loss = step(params, state, windows, content, style)
        steps += 1
        losses.append(float(loss))
        if progress and steps % 200 == 0:
            print(f"step {steps}: loss {np.mean(losses[-200:]):.3f} ({time.perf_counter() - started:.0f} s)",
                  file=sys.stderr)
    return ({**variables, "params": params}, cfg,
            {"steps": steps, "batch": batch, "seconds": round(time.perf_counter() - started, 1),
             "train_clips": len(clips),
             "final_loss": float(np.mean(losses[-100:])) if losses else math.nan})


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dataset", type=existing_dir, required=True, help="a labelled dataset (t2mjax data build)")
    parser.add_argument("--out", required=True, help="the component directory to write (replaced with --force)")
    parser.add_argument("--minutes", type=positive_float, default=4.0, help="training wall time (default 4)")
    parser.add_argument("--max-steps", type=positive_int, default=None)
    parser.add_argument("--window", type=positive_int, default=64, help="frames per window (default 64)")
    parser.add_argument("--batch", type=positive_int, default=64)
    parser.add_argument("--seed", type=seed_int, default=0)
    parser.add_argument("--force", action="store_true", help="replace an existing --out")
    args = parser.parse_args(argv)
    dataset = store.MotionDataset(args.dataset)
    variables, cfg, run = train(dataset, args.minutes, args.window, args.batch, seed=args.seed,
                                max_steps=args.max_steps)
    held_out = labelled_clips(dataset, "test")
    meta = {"trained": {**run, "dataset": str(pathlib.Path(args.dataset).resolve().name),
                        "command": "python -m train.motion_evaluator " + " ".join(argv or sys.argv[1:])}}
    if held_out:
        meta["held_out"] = held_out_accuracy(components.Component("motion_evaluator", cfg, variables, meta), held_out)
    component = components.save(args.out, "motion_evaluator", variables, cfg, meta, force=args.force)
    (pathlib.Path(args.out) / "CARD.md").write_text("\n".join(card_lines(component, meta)) + "\n", encoding="utf-8")
    print(json.dumps(meta, indent=1))
    return 0


def card_lines(component, meta):
    """The component's CARD.md: data and licence, command, time, size, held-out accuracy."""
    cfg, run, held = component.config, meta["trained"], meta.get("held_out")
    size = sum(f.stat().st_size for f in pathlib.Path(component.path).rglob("*") if f.is_file())
    params = sum(int(np.size(x)) for x in jax.tree_util.tree_leaves(component.variables["params"]))
    lines = ["# motion-evaluator: the body evaluator of `t2mjax eval --body-evaluator`", "",
             "A 1-D conv motion encoder (t2mjax/nn/motion_evaluator.py) over "
             f"{cfg.window}-frame windows of the 369-d features with the root removed (canonicalised, dims 0:5 "
             "dropped, joint velocities relative to the pelvis's ground velocity), with a content head "
             f"({len(cfg.contents)}: {', '.join(cfg.contents)}) and a style head ({len(cfg.styles)}: "
             f"{', '.join(cfg.styles)}). Its {cfg.embed_dim}-d embedding is the feature space of FID, diversity "
             "and multimodality (docs/EVALUATION.md).", "",
             "## Data and licence", "",
             "- **Clips**: the training split (takes held out per content x style cell) of the Bandai-Namco-Research-"
             f"Motiondataset-2 built by `t2mjax data build` (`{run['dataset']}`): {run['train_clips']:,} clips, "
             "mirrored copies left out; retargeted onto SOMA-30 (docs/RETARGET.md).",
             "- **Licence**: the dataset is CC BY-NC 4.0, (c) Bandai Namco Research Inc. (Kobayashi et al. 2023, "
             "\"Motion Capture Dataset for Practical Use of AI-based Motion Editing and Stylization\"). These "
             "weights are derived from it: non-commercial use, with attribution.", "",
             "## Training", "",
             f"    {run['command']}", "",
             f"- {run['steps']:,} steps of {run.get('batch', '?')} windows (a cell drawn uniformly, then a clip, then "
             f"a start), Adam, in {run['seconds']:.0f} s on this CPU (2 shared cores); final loss "
             f"{run['final_loss']:.3f} (content + style cross-entropy)",
             f"- {params:,} parameters, {size / 1e6:.2f} MB on disk", "",
             "## Held-out accuracy (test split: takes never seen in training)", ""]
    if held:
        lines += ["| unit | count | content | style |", "|---|---|---|---|",
                  f"| clip (mean logits over its windows) | {held['clips_count']} | {held['clips']['content']:.3f} "
                  f"| {held['clips']['style']:.3f} |",
                  f"| window | {held['windows_count']} | {held['windows']['content']:.3f} | "
                  f"{held['windows']['style']:.3f} |"]
    else:
        lines.append("(none: the dataset has no test split)")
    return lines


if __name__ == "__main__":
    sys.exit(main())
