"""Loop plumbing shared by the trainers: run directory, budget, checkpoints with the loader state, logging, progress.

A trainer brings its jitted step (state, batch, key) -> (state, metrics), a grain iterator and a function
that turns a loader batch into the step's numeric inputs; `run` does the rest. The batch is sharded over a
1-D mesh of every device (train/parallel.py), the state replicated, so the same code runs on 1 or N devices.
Step n draws from fold_in(key, n). A checkpoint (orbax CheckpointManager) holds the state, the iterator's
get_state() captured when it is taken, and the progress (step, elapsed seconds), so a resumed run sees the
batches and keys an uninterrupted one would. OUT/metrics.jsonl gets a JSON line per log and per evaluation.
"""

import dataclasses
import json
import math
import os
import time
from typing import Optional

import jax
import numpy as np
import orbax.checkpoint as ocp
from tqdm import tqdm

from train import parallel

STATE, LOADER, PROGRESS = "state", "loader", "progress"
CONFIG_FILE, METRICS_FILE, CHECKPOINT_DIR = "config.json", "metrics.jsonl", "checkpoints"


@dataclasses.dataclass(frozen=True)
class Budget:
    """When to stop: after `steps` updates in all, and/or after `minutes` of loop time over every resume."""

    minutes: Optional[float] = None
    steps: Optional[int] = None

    def __post_init__(self):
        if self.minutes is None and self.steps is None:
            raise ValueError("budget: give minutes and/or steps")
        if self.minutes is not None and not (isinstance(self.minutes, (int, float)) and math.isfinite(self.minutes)
                                             and self.minutes > 0):
            raise ValueError(f"budget.minutes: must be a finite number > 0, got {self.minutes!r}")
        if self.steps is not None and (isinstance(self.steps, bool) or not isinstance(self.steps, int)
                                       or self.steps < 1):
            raise ValueError(f"budget.steps: must be an integer >= 1, got {self.steps!r}")

    def reached(self, step, elapsed_s):
        return (self.steps is not None and step >= self.steps) or (
            self.minutes is not None and elapsed_s >= 60.0 * self.minutes)


class Interrupted(KeyboardInterrupt):
    """Ctrl-C during training, raised after the checkpoint of the current step was written."""


def _jsonable(value):
    return json.loads(json.dumps(value))


class RunDir:
    """OUT: config.json (what defines the run; a resume with another one is refused) and metrics.jsonl."""

    def __init__(self, path, config):
        self.path = os.path.abspath(path)
        os.makedirs(self.path, exist_ok=True)
        config_path = os.path.join(self.path, CONFIG_FILE)
        config = _jsonable(config)
        if os.path.exists(config_path):
            with open(config_path) as handle:
                stored = json.load(handle)
            changed = sorted(key for key in set(stored) | set(config) if stored.get(key) != config.get(key))
            if changed:
                raise ValueError(f"{config_path}: the run in {self.path} was started with other settings "
                                 f"({', '.join(changed)}); resume with the same ones or use a new --out")
        else:
            with open(config_path, "w") as handle:
                json.dump(config, handle, indent=2)
        self.config = config

    def file(self, name):
        return os.path.join(self.path, name)

    def log(self, record):
        with open(self.file(METRICS_FILE), "a") as handle:
            handle.write(json.dumps(record) + "\n")


class Checkpoints:
    """orbax CheckpointManager of {state, loader iterator state, progress} under OUT/checkpoints."""

    def __init__(self, run_dir, keep=2):
        options = ocp.CheckpointManagerOptions(max_to_keep=keep, create=True)
        self.manager = ocp.CheckpointManager(run_dir.file(CHECKPOINT_DIR), item_names=(STATE, LOADER, PROGRESS),
                                             options=options)

    def latest_step(self):
        return self.manager.latest_step()

    def save(self, step, state, iterator, progress):
        # The iterator state is read now, not in orbax's background thread, which would see later batches.
        args = ocp.args.Composite(**{STATE: ocp.args.StandardSave(state),
                                     LOADER: ocp.args.JsonSave(_jsonable(iterator.get_state())),
                                     PROGRESS: ocp.args.JsonSave(_jsonable(progress))})
        self.manager.save(step, args=args, force=True)

    def restore(self, template, iterator):
        """(state, progress) of the latest checkpoint, the iterator moved to where it was; None without one."""
        step = self.manager.latest_step()
        if step is None:
            return None
        restored = self.manager.restore(step, args=ocp.args.Composite(**{
            STATE: ocp.args.StandardRestore(template), LOADER: ocp.args.JsonRestore(),
            PROGRESS: ocp.args.JsonRestore()}))
        iterator.set_state(restored[LOADER])
        return restored[STATE], dict(restored[PROGRESS])

    def wait(self):
        self.manager.wait_until_finished()


def floats(tree):
    """Host floats of a dict of (replicated) scalars."""
    return {name: float(value) for name, value in parallel.fetch(tree).items()}


@dataclasses.dataclass
class LoopResult:
    state: dict
    step: int
    elapsed_s: float
    resumed_from: Optional[int]
    train_metrics: dict
    eval_metrics: dict


def run(run_dir, *, state, step_fn, iterator, inputs, key, budget, mesh=None, evaluate=None, first_batch=None,
        eval_every=0, log_every=10, checkpoint_every=500, progress=True, desc="train", show=("loss",)):
    """Train (or resume) until the budget; returns a LoopResult after a final checkpoint and evaluation.

    state: the fresh training state (also the restore template). inputs(batch) -> dict of numeric host
    arrays for the step. first_batch: a batch already taken from `iterator` (the VQ's codebook came from
    it), used by step 1 of a fresh run. evaluate(state) -> dict of floats, run every `eval_every` steps
    (0: only at the end). A KeyboardInterrupt saves a checkpoint at the current step, then propagates.
    """
    mesh = parallel.data_mesh() if mesh is None else mesh
    state = parallel.replicate(state, mesh)
    checkpoints = Checkpoints(run_dir)
    restored = checkpoints.restore(state, iterator)
    step, elapsed_before, resumed_from = 0, 0.0, None
    if restored is not None:
        state, done = restored
        step, elapsed_before, resumed_from = int(done["step"]), float(done["elapsed_s"]), int(done["step"])
        first_batch = None  # the restored iterator is already past it
        run_dir.log({"resumed_from_step": step, "elapsed_s": elapsed_before})
    clock = time.monotonic()

    def elapsed():
        return elapsed_before + time.monotonic() - clock

    def checkpoint():
        checkpoints.save(step, state, iterator, {"step": step, "elapsed_s": elapsed()})

    def log_train(metrics):
        values = floats(metrics)
        if not math.isfinite(values["loss"]):
            raise FloatingPointError(f"loss: {values['loss']} at step {step}; the run diverged (lower the learning "
                                     "rate, or set a gradient clip)")
        run_dir.log({"step": step, "elapsed_s": round(elapsed(), 2), **values})
        bar.set_postfix({name: f"{values[name]:.4g}" for name in show if name in values})
        return values

    def run_eval():
        metrics = evaluate(state)
        run_dir.log({"step": step, "elapsed_s": round(elapsed(), 2), "eval": metrics})
        bar.write(f"{desc} step {step}: " + ", ".join(f"{name} {value:.4g}" for name, value in metrics.items()))
        return metrics

    by_steps = budget.steps is not None
    bar = tqdm(total=budget.steps if by_steps else int(60 * budget.minutes), initial=step if by_steps else
               int(elapsed_before), unit="step" if by_steps else "s", disable=not progress, desc=desc)
    train_metrics, eval_metrics, saved, logged, metrics = {}, {}, step, step, None
    try:
        while not budget.reached(step, elapsed()):
            batch = first_batch if first_batch is not None else next(iterator)
            first_batch = None
            step_key = parallel.replicate(jax.random.fold_in(key, step), mesh)
            state, metrics = step_fn(state, parallel.shard_batch(inputs(batch), mesh), step_key)
            step += 1
            if step % log_every == 0 or step == 1:
                train_metrics = log_train(metrics)
                logged = step
            bar.update(1 if by_steps else max(0, int(elapsed()) - bar.n))
            if step % checkpoint_every == 0:
                checkpoint()
                saved = step
            if evaluate is not None and eval_every and step % eval_every == 0:
                eval_metrics = run_eval()
    except KeyboardInterrupt:
        checkpoint()
        checkpoints.wait()
        bar.close()
        raise Interrupted(f"interrupted at step {step}; its checkpoint is in {run_dir.file(CHECKPOINT_DIR)}; run "
                          f"the same command again to resume from it") from None
    if metrics is not None and logged != step:
        train_metrics = log_train(metrics)
    bar.close()
    if step != saved or checkpoints.latest_step() is None:
        checkpoint()
    checkpoints.wait()
    if evaluate is not None and (not eval_every or step % eval_every or not eval_metrics):
        eval_metrics = run_eval()
    jax.block_until_ready(state)
    return LoopResult(state, step, elapsed(), resumed_from, train_metrics, eval_metrics)


def host_state(state):
    """The state as host numpy arrays (what export functions take)."""
    return parallel.fetch(state)


def stack_inputs(batch, names):
    """The numeric entries `names` of a loader batch, as numpy arrays (strings stay behind)."""
    return {name: np.asarray(batch[name]) for name in names if name in batch}


def summary_json(result, component):
    """The JSON a trainer prints at the end: steps, time, last training and evaluation metrics, the component."""
    return json.dumps({"steps": result.step, "elapsed_s": round(result.elapsed_s, 1),
                       "resumed_from": result.resumed_from, "train": result.train_metrics,
                       "eval": result.eval_metrics, "component": component.path}, indent=2)
