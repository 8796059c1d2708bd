"""grain loader throughput against what a released-size VQ training step consumes.

Loader: t2mjax.data.loader.vq_loader (64-frame windows of the 310 normalised active dims, batch B), in the
main process and with worker processes, timed after a warm-up. Consumer: one jitted forward + backward of
t2mjax.vq at the released size (VQConfig(input_width=310): 512 codes, width 512, depth 3, down_t 2) with
T2M-GPT's loss (SmoothL1 reconstruction + 0.02 x commitment) on a [B, 64, 310] batch. The dataset is
--dataset DIR, or --hours of perturbed copies of the shared clips (bench/data_build.py) built into --work.
(grain's index shuffle costs ~2 ms per element on a dataset of a dozen clips and ~5-30 us on hundreds or
more, so a toy dataset would understate the loader.)

    .venv/bin/python -m bench.data_loader [--batch-size 256] [--workers 0 2] [--dataset DIR | --hours 0.25]
"""

import argparse
import pathlib
import shutil
import time

import jax
import jax.numpy as jnp

REPO = pathlib.Path(__file__).resolve().parents[1]
from t2mjax import vq
from bench.data_build import make_sources
from t2mjax.data import build, loader, store

WINDOW = 64
COMMIT = 0.02


def smooth_l1(prediction, target):
    error = jnp.abs(prediction - target)
    return jnp.mean(jnp.where(error < 1.0, 0.5 * error * error, error - 0.5))


def consumer_seconds(batch_size, steps):
    """Seconds per jitted VQ forward + backward at batch_size x 64 x 310 (after one compile step)."""
    cfg = vq.VQConfig(input_width=310)
    variables = vq.init(jax.random.key(0), cfg)
    others = {name: value for name, value in variables.items() if name != "params"}

    def loss(params, x_BTC):
        out = vq.forward({"params": params, **others}, cfg, x_BTC)
        return smooth_l1(out.features_BTC, x_BTC) + COMMIT * out.commit_loss

    step = jax.jit(jax.value_and_grad(loss))
    x = jax.random.normal(jax.random.key(1), (batch_size, WINDOW, cfg.input_width), jnp.float32)
    jax.block_until_ready(step(variables["params"], x))
    started = time.perf_counter()
    for _ in range(steps):
        jax.block_until_ready(step(variables["params"], x))
    return (time.perf_counter() - started) / steps


def loader_batches_per_second(dataset, batch_size, workers, batches, warmup=5):
    iterator = iter(loader.vq_loader(dataset, window=WINDOW, batch_size=batch_size, seed=0, worker_count=workers))
    for _ in range(warmup):
        next(iterator)
    started = time.perf_counter()
    for _ in range(batches):
        batch = next(iterator)
    elapsed = time.perf_counter() - started
    assert batch["features"].shape == (batch_size, WINDOW, 310)
    if workers:
        iterator.close()
    return batches / elapsed


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch-size", type=int, default=256)
    parser.add_argument("--workers", type=int, nargs="+", default=[0, 2])
    parser.add_argument("--batches", type=int, default=40)
    parser.add_argument("--steps", type=int, default=3)
    parser.add_argument("--dataset", help="a built dataset (default: --hours of perturbed shared clips)")
    parser.add_argument("--hours", type=float, default=0.25)
    parser.add_argument("--work", default="/tmp/t2mjax-loader-bench")
    args = parser.parse_args(argv)
    directory = args.dataset
    if directory is None:
        work = pathlib.Path(args.work)
        shutil.rmtree(work, ignore_errors=True)
        make_sources(work / "sources", args.hours)
        directory = work / "dataset"
        build.build_dataset([work / "sources"], directory, mirror_clips=True)
    dataset = store.MotionDataset(directory)
    print(f"dataset: {dataset.index['summary']['clips']} clips, {dataset.index['summary']['frames']} frames")
    for workers in args.workers:
        rate = loader_batches_per_second(dataset, args.batch_size, workers, args.batches)
        print(f"loader, {workers} worker process(es): {rate:.2f} batches/s of {args.batch_size} x {WINDOW} x 310 "
              f"({rate * args.batch_size:.0f} windows/s)")
    seconds = consumer_seconds(args.batch_size, args.steps)
    print(f"consumer: VQ forward + backward, batch {args.batch_size}: {seconds:.2f} s/step = {1 / seconds:.3f} steps/s")


if __name__ == "__main__":
    main()
