"""Benchmark (not a test): jitted recompose of 200 controller frames, batch 1 and 256, against the numpy reference.

Body: a shared clip (default 05_root_path, 300 frames) encoded to 369; paths: smooth meanders of 4-8 m with
smooth head/delta, one per batch item. Prints median wall time per call over --repeats calls after a warm-up
(compile time printed separately), the parity of the jitted result against tests/reference/recompose_np.py
on the first batch items, and the machine's load average (timings on a shared machine are noisy).
The published figure to compare with: recompose 7.8 ms (A100, batch 1, 200 frames).

    .venv/bin/python -m bench.recompose [--clip 05_root_path] [--frames 200] [--batches 1 256] [--repeats 20]
"""

import argparse
import os
import pathlib
import time

import jax
import jax.numpy as jnp
import numpy as np

REPO = pathlib.Path(__file__).resolve().parents[1]

from bench.timing import measure
from t2mjax.geometry import motion
from t2mjax import warp
from tests.reference.recompose_np import recompose_reference

SHARED = pathlib.Path(os.environ.get("T2MJAX_SHARED", REPO.parent / "shared"))


def controls(batch, frames, seed=0):
    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, 1.0, frames)[None, :]
    length = rng.uniform(4.0, 8.0, (batch, 1))
    phase = rng.uniform(0.0, 2 * np.pi, (batch, 1))
    path = np.stack([0.25 * length * np.sin(3 * t + phase), length * t], -1)
    head = rng.normal(size=(batch, 1)) + rng.normal(size=(batch, 1)) * np.sin(2 * t)
    delta = 0.3 * rng.normal(size=(batch, 1)) * np.cos(3 * t)
    return [np.asarray(x, np.float32) for x in (path, head, delta)]


def median_ms(fn, repeats):
    """Median ms over `repeats` calls; the caller has already compiled and warmed `fn` up."""
    return measure(lambda: jax.block_until_ready(fn()), runs=repeats, warmup=0)["median_ms"]


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--clip", default="05_root_path")
    parser.add_argument("--frames", type=int, default=200)
    parser.add_argument("--batches", type=int, nargs="+", default=[1, 256])
    parser.add_argument("--repeats", type=int, default=20)
    args = parser.parse_args()

    data = np.load(SHARED / "data" / "kimodo-soma30-examples" / args.clip / "motion.npz")
    body = np.asarray(motion.encode_features(data["posed_joints"], data["global_rot_mats"]))
    print(f"jax {jax.__version__} on {jax.devices()[0].platform} ({len(jax.devices())} device(s)); "
          f"load average {os.getloadavg()[0]:.1f}; body {args.clip} {body.shape}, {args.frames} frames")
    recompose = jax.jit(warp.recompose)

    for batch in args.batches:
        path, head, delta = controls(batch, args.frames)
        bodies = jnp.broadcast_to(jnp.asarray(body), (batch,) + body.shape)
        inputs = (bodies, jnp.asarray(path), jnp.asarray(head), jnp.asarray(delta))
        start = time.perf_counter()
        out, valid_len = jax.block_until_ready(recompose(*inputs))
        compile_s = time.perf_counter() - start
        jax_ms = median_ms(lambda: recompose(*inputs), args.repeats)

        checked = min(batch, 4)
        worst = 0.0
        numpy_times = []
        for index in range(checked):
            start = time.perf_counter()
            expected, expected_len = recompose_reference(body, path[index], head[index], delta[index])
            numpy_times.append(time.perf_counter() - start)
            assert int(valid_len[index]) == expected_len, (index, int(valid_len[index]), expected_len)
            positions = slice(0, motion.VELOCITIES.start)
            worst = max(worst, float(np.max(np.abs(np.asarray(out[index])[:, positions] - expected[:, positions]))))
        numpy_ms = 1000.0 * float(np.median(numpy_times))
        print(f"batch {batch:4d}: jax jit {jax_ms:8.2f} ms/call ({jax_ms / batch:.3f} ms/clip; compile {compile_s:.1f} s)"
              f" | numpy reference {numpy_ms:.1f} ms/clip | max |jax - numpy| (non-velocity dims, {checked} clips)"
              f" {worst:.1e} | valid_len {int(jnp.min(valid_len))}-{int(jnp.max(valid_len))}")


if __name__ == "__main__":
    main()
