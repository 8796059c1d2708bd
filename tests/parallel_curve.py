"""Loss curves of the VQ and GPT train steps on synthetic batches, on whatever devices this process sees.

    python -m tests.parallel_curve --steps 20                                    # this process's devices
    python -m tests.parallel_curve --steps 20 --coordinator 127.0.0.1:PORT --num-processes 2 --process-id I

Prints one JSON line: {"devices", "processes", "vq": [losses], "gpt": [losses], "replicated": bool}. Every process
builds the same initial state and the same global batches, sharded over a 1-D mesh of all devices
(train/parallel.py): the GPT's from the whole batch on every process, the VQ's from each process's own rows.
Used by tests/test_train_parallel_*.py; not collected by pytest itself.
"""

import argparse
import json
import os
import pathlib
import socket
import subprocess
import sys

import numpy as np

REPO = pathlib.Path(__file__).resolve().parents[1]

VQ_SIZES = dict(input_width=12, nb_code=16, code_dim=8, width=16, depth=1)
GLOBAL_BATCH = 8


def _vq_batch(step):
    rng = np.random.default_rng([0, step])
    return {"features": rng.standard_normal((GLOBAL_BATCH, 16, VQ_SIZES["input_width"])).astype(np.float32)}


def _gpt_batch(step, cfg):
    rng = np.random.default_rng([1, step])
    return {"ids": rng.integers(0, cfg.num_vq, (GLOBAL_BATCH, 30)).astype(np.int32),
            "length": rng.integers(0, 31, GLOBAL_BATCH).astype(np.int32),
            "has_end": rng.random(GLOBAL_BATCH) < 0.7,
            "cond": rng.standard_normal((GLOBAL_BATCH, cfg.clip_dim)).astype(np.float32)}


def curves(num_steps):
    import jax

    from t2mjax import gpt, vq
    from t2mjax.testing.configs import tiny_gpt
    from tests.numpy_init import random_variables
    from train import gpt_objective, optim, parallel, steps, vq_objective

    mesh = parallel.data_mesh()
    fast = optim.OptimConfig(lr=1e-3, b1=0.9, b2=0.99, weight_decay=1e-4, warm_up_iter=3, milestones=(10,))
    vq_cfg = vq.VQConfig(**VQ_SIZES)
    vq_train = steps.VQTrainConfig(vq_objective.VQObjective(position_dims=(1, 2, 3, 4)), fast)
    gpt_cfg = tiny_gpt(num_layers=1)
    gpt_train = steps.GPTTrainConfig(
        gpt_objective.GPTObjective(windowed=True, window=4, caption_drop_prob=0.2), fast)
    # Initial weights drawn with numpy (random_variables): every process builds the same ones without
    # compiling jax.random inits; the codebook still comes from the first batch (ema_init).
    vq_variables = random_variables(vq.abstract(vq_cfg), seed=0, std=0.2)
    runs = {
        "vq": (steps.init_vq_state(jax.random.key(0), vq_cfg, vq_train, _vq_batch(0)["features"], vq_variables),
               steps.make_vq_train_step(vq_cfg, vq_train, mesh), _vq_batch),
        "gpt": (steps.init_gpt_state(jax.random.key(0), gpt_cfg, gpt_train,
                                     random_variables(gpt.abstract(gpt_cfg), seed=1, std=0.02)["params"]),
                steps.make_gpt_train_step(gpt_cfg, gpt_train, mesh), lambda step: _gpt_batch(step, gpt_cfg)),
    }
    out = {"devices": len(jax.devices()), "processes": jax.process_count(), "replicated": True}
    rows = GLOBAL_BATCH // jax.process_count()
    mine = slice(jax.process_index() * rows, (jax.process_index() + 1) * rows)
    for name, (state, train_step, make_batch) in runs.items():
        state = parallel.replicate(state, mesh)
        losses = []
        for step in range(num_steps):
            if name == "vq":  # each process feeds only its own rows, as a per-process loader would
                batch = parallel.shard_local_batch({k: v[mine] for k, v in make_batch(step).items()}, mesh)
            else:  # every process holds the global batch; each device takes its rows
                batch = parallel.shard_batch(make_batch(step), mesh)
            key = parallel.replicate(jax.random.fold_in(jax.random.key(1), step), mesh)
            state, metrics = train_step(state, batch, key)
            losses.append(float(parallel.fetch(metrics["loss"])))
        out["replicated"] &= all(leaf.is_fully_replicated for leaf in jax.tree_util.tree_leaves(state))
        out[name] = losses
    return out


def _environment(**extra):
    path = os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")])
    env = dict(os.environ, JAX_PLATFORMS="cpu", PYTHONPATH=path)
    env.pop("XLA_FLAGS", None)
    env.update(extra)
    return env


def _command(num_steps, *extra):
    return [sys.executable, "-m", "tests.parallel_curve", "--steps", str(num_steps), *extra]


def _result(process, timeout):
    out, err = process.communicate(timeout=timeout)
    if process.returncode != 0:
        raise RuntimeError(f"parallel_curve failed ({process.returncode}):\n{err[-3000:]}")
    return json.loads(out.strip().splitlines()[-1])


def start_forced_devices(num_devices, num_steps):
    """A subprocess with `num_devices` forced host devices; collect it with `collect`."""
    env = _environment(XLA_FLAGS=f"--xla_force_host_platform_device_count={num_devices}")
    return [subprocess.Popen(_command(num_steps), cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                             text=True)]


def start_processes(num_processes, num_steps):
    """`num_processes` subprocesses joined with jax.distributed on 127.0.0.1 (a free port), one CPU device each."""
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    return [subprocess.Popen(_command(num_steps, "--coordinator", f"127.0.0.1:{port}", "--num-processes",
                                      str(num_processes), "--process-id", str(index)),
                             cwd=REPO, env=_environment(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
            for index in range(num_processes)]


def collect(processes, timeout=300):
    """The JSON results of started subprocesses, in order (killing them all if one fails or hangs)."""
    try:
        return [_result(process, timeout) for process in processes]
    finally:
        for process in processes:
            if process.poll() is None:
                process.kill()


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--steps", type=int, default=20)
    parser.add_argument("--coordinator", default=None)
    parser.add_argument("--num-processes", type=int, default=1)
    parser.add_argument("--process-id", type=int, default=0)
    args = parser.parse_args()
    if args.coordinator is not None:
        from train import parallel

        parallel.initialize(args.coordinator, args.num_processes, args.process_id)
    print(json.dumps(curves(args.steps)), flush=True)


if __name__ == "__main__":
    main()
