"""Benchmark (not a test): a 200-frame controller rollout, jitted JAX scan vs the PyTorch reference's Python loop.

    .venv/bin/python -m bench.controller_rollout [--runs 7] [--batches 1 256] [--out FILE.json]

Same weights in both (the reference's random init, converted); fp32 on CPU; sparse waypoints (every 30 frames).
JAX is timed on `controller.rollout` (one jitted scan of 200 steps; the compile is a warm-up
call) and, for reference, with the default scan length cfg.max_frames (300). Reported: the median of --runs
timed calls after one warm-up, in ms, and rollouts per second. The machine may be shared: the JSON records the
load average. Published: 179.7 ms per rollout (A100, batch 1, one frame at a time from Python).
"""

import argparse
import json
import os
import platform
import sys

import jax
import numpy as np
import torch


from bench.timing import measure
from convert.controller import params_from_state_dict
from t2mjax import controller as ctrl
from tests.reference.controller import ReferenceController

rollout = jax.jit(ctrl.rollout, static_argnames=("cfg", "num_steps"))

T = 200


def sparse_inputs(cfg, batch, seed=0):
    rng = np.random.default_rng(seed)
    frames = np.array(list(range(0, T, 30)) + [T - 1], np.float32)
    waypoints = np.zeros((batch, len(frames), 3), np.float32)
    waypoints[..., 0] = frames
    waypoints[..., 1:] = np.cumsum(rng.normal(scale=1.0, size=(batch, len(frames), 2)), axis=1)
    waypoints[:, 0, 1:] = 0.0
    caption = rng.normal(size=(batch, cfg.caption_dim)).astype(np.float32)
    return caption, waypoints, np.ones(waypoints.shape[:2], bool)


def median_ms(fn, runs):
    """(median, all runs) in ms after one warm-up call (it compiles on the JAX side)."""
    summary = measure(fn, runs=runs, warmup=1)
    return summary["median_ms"], summary["all_ms"]


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--runs", type=int, default=7)
    parser.add_argument("--reference-runs", type=int, default=3)
    parser.add_argument("--batches", type=int, nargs="+", default=[1, 256])
    parser.add_argument("--out", default=None)
    args = parser.parse_args(argv)

    cfg = ctrl.ControllerConfig()
    torch.manual_seed(0)
    reference = ReferenceController(**cfg.to_dict()).eval()
    params = params_from_state_dict({k: v.numpy() for k, v in reference.state_dict().items()})
    results = {"T": T, "device": str(jax.devices()[0]), "cpu_count": os.cpu_count(),
               "torch_threads": torch.get_num_threads(), "load_average": os.getloadavg(),
               "platform": platform.platform(), "runs": args.runs, "cases": []}
    for batch in args.batches:
        caption, waypoints, mask = sparse_inputs(cfg, batch)

        def jax_rollout(num_steps):
            return lambda: jax.block_until_ready(rollout(params, cfg, caption, waypoints, mask, T, num_steps=num_steps))

        tensors = (torch.tensor(caption), torch.tensor(waypoints), torch.tensor(mask))
        jax_ms, jax_all = median_ms(jax_rollout(T), args.runs)
        jax_max_ms, _ = median_ms(jax_rollout(None), args.runs)
        ref_ms, ref_all = median_ms(lambda: reference(*tensors, T), args.reference_runs)
        case = {"batch": batch,
                "jax_scan200_ms": jax_ms, "jax_scan200_rollouts_per_s": batch / jax_ms * 1e3,
                "jax_scan300_ms": jax_max_ms,
                "torch_python_loop_ms": ref_ms, "torch_rollouts_per_s": batch / ref_ms * 1e3,
                "speedup": ref_ms / jax_ms, "jax_all_ms": jax_all, "torch_all_ms": ref_all}
        results["cases"].append(case)
        print(json.dumps({k: v for k, v in case.items() if not k.endswith("all_ms")}), flush=True)
    results["load_average_after"] = os.getloadavg()
    text = json.dumps(results, indent=2)
    if args.out:
        with open(args.out, "w") as handle:
            handle.write(text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
