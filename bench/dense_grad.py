"""Benchmark (not a test): the three matmuls of a dense layer's training step, XLA:CPU against PyTorch, in one run.

    .venv/bin/python -m bench.dense_grad [--rows 816] [--width 512] [--hidden 2048] [--runs 30]

A dense layer y = x W costs three matmuls per training step: the forward x W, the input gradient dy W^T
and the weight gradient x^T dy (contracting over the rows). The body GPT's MLP at the bench's training batch
(16 rows x 51 positions = 816 rows, 512 -> 2048) is the default shape. Each is jitted on its own (JAX) or
called eagerly (PyTorch, os.cpu_count() threads), all in alternating rounds (bench.timing.measure_interleaved).
Equal FLOPs, so a slower weight gradient is the layout XLA:CPU gives a transposed contraction; the fourth
XLA variant writes x^T out first (an optimization_barrier) and multiplies it in the plain layout.
"""

import argparse
import os
import sys

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # as bench/run.py: torch's spinning threads stall when shared

import jax  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402

from bench.timing import machine, measure_interleaved  # noqa: E402


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rows", type=int, default=816)
    parser.add_argument("--width", type=int, default=512)
    parser.add_argument("--hidden", type=int, default=2048)
    parser.add_argument("--runs", type=int, default=30)
    args = parser.parse_args(argv)
    rows, width, hidden = args.rows, args.width, args.hidden
    keys = jax.random.split(jax.random.key(0), 3)
    x_MK = jax.random.normal(keys[0], (rows, width))
    w_KN = jax.random.normal(keys[1], (width, hidden))
    dy_MN = jax.random.normal(keys[2], (rows, hidden))
    forward, input_grad, weight_grad = (jax.jit(lambda a, b: a @ b), jax.jit(lambda dy, w: dy @ w.T),
                                        jax.jit(lambda x, dy: x.T @ dy))
    # The barrier makes XLA write x^T out first, so the product is a plain row-major matmul.
    weight_grad_copied = jax.jit(lambda x, dy: jax.lax.optimization_barrier(x.T) @ dy)
    np.testing.assert_allclose(weight_grad_copied(x_MK, dy_MN), weight_grad(x_MK, dy_MN), rtol=1e-4, atol=1e-3)
    torch.set_num_threads(os.cpu_count())
    tx, tw, tdy = (torch.from_numpy(np.array(a)) for a in (x_MK, w_KN, dy_MN))
    calls = {"t2mjax (XLA) forward x W": lambda: forward(x_MK, w_KN).block_until_ready(),
             "t2mjax (XLA) input gradient dy W^T": lambda: input_grad(dy_MN, w_KN).block_until_ready(),
             "t2mjax (XLA) weight gradient x^T dy": lambda: weight_grad(x_MK, dy_MN).block_until_ready(),
             "t2mjax (XLA) weight gradient, x^T copied first":
                 lambda: weight_grad_copied(x_MK, dy_MN).block_until_ready(),
             "pytorch forward x W": lambda: tx @ tw, "pytorch input gradient dy W^T": lambda: tdy @ tw.T,
             "pytorch weight gradient x^T dy": lambda: tx.T @ tdy}
    load = machine()["load_average"][0]
    stats = measure_interleaved(calls, runs=args.runs, warmup=2)
    print(f"rows {rows}, {width} -> {hidden}; load average {load:.1f} before, "
          f"{machine()['load_average'][0]:.1f} after; jax {jax.__version__}, torch {torch.__version__}")
    print("| matmul | ms | GFLOP/s |\n|---|---|---|")
    for name, values in stats.items():
        ms, gflops = values["median_ms"], 2 * rows * width * hidden / values["median_ms"] / 1e6
        print(f"| {name} | {ms:.1f} ({values['q1_ms']:.1f}-{values['q3_ms']:.1f}) | {gflops:.0f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
