"""Train the trajectory controller with optax: closed loop, back-propagating through the whole scan.

    python -m train.controller --out runs/ctrl --minutes 15 [--clips DIR] [--steps N] [--batch-size B] ...

Each step draws a fresh batch of procedural paths (train/paths.py; plus windows of real clips from --clips, see
train/data.py), samples waypoints in the five modes (train/waypoints.py), rolls the controller out from the
waypoints alone and descends the weighted losses of train/losses.py. The learning rate follows a cosine from
lr to lr_final over the run (over --steps, or over --minutes of wall time when no step count is given).

OUT holds: checkpoints/ (orbax CheckpointManager of {params, opt_state, step, elapsed_s}; a second run with
the same OUT resumes from the latest one), config.json, metrics.jsonl (a JSON line per log: training losses;
held-out metrics under "eval"), and at the end controller/ (a component directory, t2mjax.components).
Held-out metrics: num_eval_paths procedural paths of another seed with sparse-trajectory waypoints; per clip
the waypoint error (m, frames after 0), heading error (deg, facing vs GT facing, all frames) and jitter
(deg/frame of the facing); logged as median and mean over clips.
"""

import argparse
import dataclasses
import functools
import json
import math
import os
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np
import optax
import orbax.checkpoint as ocp
from tqdm import tqdm

from t2mjax import components
from t2mjax import controller as ctrl
from t2mjax.argtypes import positive_float, positive_int
from t2mjax.testing.configs import tiny_controller
from train import data, losses, paths, waypoints

LOSS_TERMS = ("path", "waypoint", "smooth", "arrive", "travel", "still")


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    batch_size: int = 32
    clip_frames: int = 150
    lr: float = 1e-3
    lr_final: float = 5e-5
    grad_clip: float = 1.0
    mode_probabilities: tuple = (0.1, 0.15, 0.45, 0.2, 0.1)  # waypoints.MODES order
    clip_fraction: float = 0.05  # share of a batch drawn from --clips windows (when given)
    num_eval_paths: int = 256
    moving_speed: float = 0.3  # m/s
    arrive_radius: float = 0.15  # m
    weight_path: float = 1.0
    weight_waypoint: float = 2.0
    weight_smooth: float = 0.01
    weight_arrive: float = 0.2
    weight_travel: float = 0.5
    weight_still: float = 0.2
    seed: int = 0
    log_every: int = 10
    eval_every_s: float = 120.0
    checkpoint_every: int = 100

    def __post_init__(self):
        for name in ("batch_size", "clip_frames", "num_eval_paths", "log_every", "checkpoint_every"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"TrainConfig.{name}: must be an integer >= 1, got {value!r}")
        if self.clip_frames < 2:
            raise ValueError(f"TrainConfig.clip_frames: must be >= 2, got {self.clip_frames}")
        for field in dataclasses.fields(self):
            value = getattr(self, field.name)
            if field.type is float and (not isinstance(value, (int, float)) or not math.isfinite(value) or value < 0):
                raise ValueError(f"TrainConfig.{field.name}: must be a finite number >= 0, got {value!r}")
        if len(self.mode_probabilities) != len(waypoints.MODES) or sum(self.mode_probabilities) <= 0:
            raise ValueError(f"TrainConfig.mode_probabilities: need {len(waypoints.MODES)} weights summing > 0 "
                             f"({waypoints.MODES}), got {self.mode_probabilities}")
        if not 0 <= self.clip_fraction <= 1:
            raise ValueError(f"TrainConfig.clip_fraction: must be in [0, 1], got {self.clip_fraction}")

    def to_dict(self):
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, values):
        values = dict(values)
        values["mode_probabilities"] = tuple(values.get("mode_probabilities", cls.mode_probabilities))
        return cls(**values)


def make_optimizer(tcfg):
    return optax.inject_hyperparams(lambda learning_rate: optax.chain(
        optax.clip_by_global_norm(tcfg.grad_clip), optax.adam(learning_rate)))(learning_rate=tcfg.lr)


def learning_rate(tcfg, progress):
    """Cosine from lr to lr_final as progress goes 0 -> 1."""
    progress = min(max(progress, 0.0), 1.0)
    return tcfg.lr_final + 0.5 * (tcfg.lr - tcfg.lr_final) * (1.0 + math.cos(math.pi * progress))


def initial_state(ccfg, tcfg):
    params = ctrl.init(jax.random.PRNGKey(tcfg.seed), ccfg)
    return {"params": params, "opt_state": make_optimizer(tcfg).init(params), "step": jnp.int32(0),
            "elapsed_s": jnp.float32(0.0)}


@functools.lru_cache(maxsize=4)  # configs are hashable: a resumed run in the same process reuses the compile
def make_train_step(ccfg, tcfg):
    optimizer = make_optimizer(tcfg)
    T = tcfg.clip_frames

    def loss_fn(params, batch):
        out = ctrl.rollout(params, ccfg, batch["caption"], batch["waypoints"], batch["mask"], T, num_steps=T)
        terms = losses.loss_terms(out, batch, ccfg, tcfg, T)
        return losses.total_loss(terms, tcfg), terms

    @jax.jit
    def train_step(state, batch, lr):
        (loss, terms), grads = jax.value_and_grad(loss_fn, has_aux=True)(state["params"], batch)
        opt_state = state["opt_state"]
        opt_state.hyperparams["learning_rate"] = lr
        updates, opt_state = optimizer.update(grads, opt_state, state["params"])
        params = optax.apply_updates(state["params"], updates)
        new_state = {"params": params, "opt_state": opt_state, "step": state["step"] + 1,
                     "elapsed_s": state["elapsed_s"]}
        return new_state, loss, terms, optax.tree.norm(grads)

    return train_step


@functools.lru_cache(maxsize=4)
def make_eval_fn(ccfg, tcfg):
    T = tcfg.clip_frames

    @jax.jit
    def evaluate(params, batch):
        out = ctrl.rollout(params, ccfg, batch["caption"], batch["waypoints"], batch["mask"], T, num_steps=T)
        return losses.clip_metrics(out, batch, T)

    return evaluate


class BatchSource:
    """Training batches: procedural paths drawn fresh per step, optionally mixed with real clip windows."""

    def __init__(self, tcfg, clip_windows=None):
        self.tcfg = tcfg
        self.class_feats = data.class_features()
        self.clip_windows = clip_windows if clip_windows is not None and len(clip_windows["path"]) else None

    def procedural(self, num, seed):
        generated = paths.generate_paths(num, self.tcfg.clip_frames, seed)
        return generated["path"], generated["facing"], self.class_feats[generated["caption_class"]]

    def batch(self, step):
        tcfg = self.tcfg
        rng = np.random.default_rng([tcfg.seed, step])
        path, facing, caption = self.procedural(tcfg.batch_size, [tcfg.seed, step, 1])
        if self.clip_windows is not None:
            real = rng.random(tcfg.batch_size) < tcfg.clip_fraction
            picks = rng.integers(0, len(self.clip_windows["path"]), tcfg.batch_size)
            angle = rng.uniform(-np.pi, np.pi, tcfg.batch_size)
            real_path, real_facing = data.rotate(self.clip_windows["path"][picks],
                                                 self.clip_windows["facing"][picks], angle)
            path = np.where(real[:, None, None], real_path, path).astype(np.float32)
            facing = np.where(real[:, None], real_facing, facing).astype(np.float32)
            caption = np.where(real[:, None], self.clip_windows["caption_feat"][picks], caption)
        return assemble(rng, path, facing, caption, tcfg.mode_probabilities, tcfg.clip_frames)


def assemble(rng, path, facing, caption, mode_probabilities, max_waypoints):
    wps, mask, _ = waypoints.sample_batch(rng, path, mode_probabilities, max_waypoints)
    return {"caption": jnp.asarray(caption, jnp.float32), "waypoints": jnp.asarray(wps), "mask": jnp.asarray(mask),
            "path": jnp.asarray(path), "facing": jnp.asarray(facing)}


def eval_batch(tcfg):
    """The held-out set: procedural paths of another seed, sparse-trajectory waypoints."""
    generated = paths.generate_paths(tcfg.num_eval_paths, tcfg.clip_frames, seed=[tcfg.seed, 10**6])
    rng = np.random.default_rng([tcfg.seed, 10**6, 1])
    sparse = [1.0 if mode == "sparse_trajectory" else 0.0 for mode in waypoints.MODES]
    return assemble(rng, generated["path"], generated["facing"], data.class_features()[generated["caption_class"]],
                    sparse, tcfg.clip_frames)


def summarise(per_clip):
    summary = {}
    for name, values in per_clip.items():
        values = np.asarray(values)
        summary[f"{name}_median"] = float(np.median(values))
        summary[f"{name}_mean"] = float(np.mean(values))
    return summary


def checkpoint_manager(out_dir, tcfg):
    options = ocp.CheckpointManagerOptions(max_to_keep=2, create=True)
    return ocp.CheckpointManager(os.path.join(os.path.abspath(out_dir), "checkpoints"), options=options)


def _write_config(out_dir, ccfg, tcfg):
    path = os.path.join(out_dir, "config.json")
    config = {"controller": ccfg.to_dict(), "train": tcfg.to_dict()}
    if os.path.exists(path):
        with open(path) as handle:
            stored = json.load(handle)
        if stored["controller"] != json.loads(json.dumps(config["controller"])):
            raise ValueError(f"{path}: the run in {out_dir} has another ControllerConfig; use a new --out")
    with open(path, "w") as handle:
        json.dump(config, handle, indent=2)


def export(out_dir, ccfg, params):
    """OUT/controller: the trained controller as a component directory (what bundles are assembled from)."""
    meta = {"source": "train.controller", "num_parameters": ctrl.num_parameters(params),
            "caption_features": {"kind": "class"}}
    return components.save(os.path.join(out_dir, "controller"), "controller", params, ccfg, meta, force=True)


def train(out_dir, ccfg, tcfg, minutes=None, steps=None, clips_dir=None, progress=True):
    """Run (or resume) training; returns the final held-out summary. Stops at `steps` or after `minutes`."""
    if minutes is None and steps is None:
        raise ValueError("train: give minutes and/or steps")
    if tcfg.clip_frames > ccfg.max_frames:
        raise ValueError(f"clip_frames: {tcfg.clip_frames} is above the controller's max_frames = {ccfg.max_frames}")
    os.makedirs(out_dir, exist_ok=True)
    _write_config(out_dir, ccfg, tcfg)
    log = open(os.path.join(out_dir, "metrics.jsonl"), "a")

    def write(record):
        log.write(json.dumps(record) + "\n")
        log.flush()

    clip_windows = None
    if clips_dir is not None:
        clips, skipped = data.load_clip_dir(clips_dir)
        clip_windows = data.windows(clips, tcfg.clip_frames, stride=10)
        skipped = skipped + clip_windows["skipped"]
        write({"clips": len(clips), "windows": len(clip_windows["path"]), "skipped": skipped})
        if skipped:
            print(f"clips: skipped {skipped}", file=sys.stderr)

    manager = checkpoint_manager(out_dir, tcfg)
    state = initial_state(ccfg, tcfg)
    if manager.latest_step() is not None:
        state = manager.restore(manager.latest_step(), args=ocp.args.StandardRestore(state))
        write({"resumed_from_step": int(state["step"])})
    source = BatchSource(tcfg, clip_windows)
    train_step, evaluate = make_train_step(ccfg, tcfg), make_eval_fn(ccfg, tcfg)
    held_out = eval_batch(tcfg)

    def run_eval(state):
        summary = summarise(evaluate(state["params"], held_out))
        write({"step": int(state["step"]), "elapsed_s": float(state["elapsed_s"]), "eval": summary})
        return summary

    budget_s = None if minutes is None else 60.0 * minutes
    start_step, start_elapsed = int(state["step"]), float(state["elapsed_s"])
    clock = time.monotonic()
    last_eval = start_elapsed
    bar = tqdm(total=steps if steps is not None else int(budget_s), initial=start_step if steps else int(start_elapsed),
               unit="step" if steps else "s", disable=not progress, desc="controller")
    while True:
        elapsed = start_elapsed + time.monotonic() - clock
        step = int(state["step"])
        if (steps is not None and step >= steps) or (budget_s is not None and elapsed >= budget_s):
            break
        fraction = step / steps if steps is not None else elapsed / budget_s
        state, loss, terms, grad_norm = train_step(state, source.batch(step), jnp.float32(learning_rate(tcfg, fraction)))
        state["elapsed_s"] = jnp.float32(start_elapsed + time.monotonic() - clock)
        step += 1
        if step % tcfg.log_every == 0 or step == 1:
            record = {"step": step, "elapsed_s": float(state["elapsed_s"]), "loss": float(loss),
                      "grad_norm": float(grad_norm), "lr": learning_rate(tcfg, fraction)}
            record.update({k: float(v) for k, v in terms.items()})
            write(record)
            bar.set_postfix(loss=f"{float(loss):.4f}", wp=f"{float(terms['waypoint']):.3f}")
        if steps is not None:
            bar.update(1)
        else:
            bar.update(max(0, int(float(state["elapsed_s"])) - bar.n))
        if step % tcfg.checkpoint_every == 0:
            manager.save(step, args=ocp.args.StandardSave(state))
        if float(state["elapsed_s"]) - last_eval >= tcfg.eval_every_s:
            last_eval = float(state["elapsed_s"])
            summary = run_eval(state)
            bar.write(f"step {step}: " + ", ".join(f"{k} {v:.4g}" for k, v in summary.items() if k.endswith("median")))
    bar.close()
    if int(state["step"]) != start_step and manager.latest_step() != int(state["step"]):
        manager.save(int(state["step"]), args=ocp.args.StandardSave(state))
    manager.wait_until_finished()
    summary = run_eval(state)
    export(out_dir, ccfg, state["params"])
    log.close()
    return summary, state


def _parse(argv):
    parser = argparse.ArgumentParser(prog="python -m train.controller", description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", required=True, help="run directory (resumed when it holds checkpoints)")
    parser.add_argument("--minutes", type=positive_float, default=None, help="wall-time budget of the training loop")
    parser.add_argument("--steps", type=positive_int, default=None, help="step budget (the lr schedule follows it)")
    parser.add_argument("--clips", default=None, help="a clip directory (train/data.py) mixed into the batches")
    parser.add_argument("--tiny", action="store_true", help="the tiny test controller (smoke runs)")
    parser.add_argument("--no-progress", action="store_true")
    for field in dataclasses.fields(TrainConfig):
        if field.type in (int, float):
            parser.add_argument("--" + field.name.replace("_", "-"), type=field.type, default=field.default)
    args = parser.parse_args(argv)
    if args.minutes is None and args.steps is None:
        parser.error("give --minutes and/or --steps")
    values = {f.name: getattr(args, f.name) for f in dataclasses.fields(TrainConfig) if f.type in (int, float)}
    ccfg = tiny_controller(caption_dim=data.CAPTION_DIM) if args.tiny else ctrl.ControllerConfig()
    return args, ccfg, TrainConfig(**values)


def main(argv=None):
    args, ccfg, tcfg = _parse(argv)
    summary, _ = train(args.out, ccfg, tcfg, minutes=args.minutes, steps=args.steps, clips_dir=args.clips,
                       progress=not args.no_progress)
    print(json.dumps({"held_out": summary}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
