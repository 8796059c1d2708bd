"""Benchmark (not a test): wall time of `t2mjax eval`'s systems on the benchmark cases of a dataset.

The cases are 8 clips x 5 modes x 4 seeds = 160 on the shared clips. Each system is timed twice in one
process: cold (its first evaluation, compilation included: what a `t2mjax eval` run pays) and warm (the same
cases again: every bucket already compiled). The dataset build, the case drawing and the controller loading
are timed apart. Prints a Markdown table.

    .venv/bin/python -m bench.eval_timing --dataset DIR --controller RUN/controller [--systems controller]
        [--seeds 4] [--cleanup]
"""

import argparse
import os
import time

import jax

from t2mjax.data import store
from t2mjax.evaluation import cases as cases_io
from t2mjax.evaluation import runner


def main(argv=None):
    parser = argparse.ArgumentParser(prog="python -m bench.eval_timing", description=__doc__.split("\n\n")[0])
    parser.add_argument("--dataset", required=True, help="a dataset built by `t2mjax data build`")
    parser.add_argument("--controller", required=True, help="a controller component directory")
    parser.add_argument("--systems", default="controller", help="comma-separated systems (default controller)")
    parser.add_argument("--seeds", type=int, default=4)
    parser.add_argument("--cleanup", action="store_true")
    args = parser.parse_args(argv)

    dataset = store.MotionDataset(args.dataset)
    started = time.perf_counter()
    cases = cases_io.build_cases(dataset, seeds=args.seeds)
    build_s = time.perf_counter() - started
    started = time.perf_counter()
    controller = runner.load_controller(args.controller)
    load_s = time.perf_counter() - started
    print(f"jax {jax.__version__} on {jax.devices()[0].platform}, {os.cpu_count()} CPU cores, load average "
          f"{os.getloadavg()[0]:.1f}; {len(cases)} cases; drawing them {build_s:.2f} s, loading the controller "
          f"{load_s:.2f} s")
    print("\n| system | cases | cold s (compilation included) | warm s | warm ms per case |\n|---|---|---|---|---|")
    for name in args.systems.split(","):
        timings = []
        for _ in range(2):
            started = time.perf_counter()
            result = runner.evaluate(cases, dataset, [name], controller=controller, cleanup=args.cleanup,
                                     progress=False)
            timings.append((time.perf_counter() - started, result.seconds))
        (cold, cold_parts), (warm, warm_parts) = timings
        for variant in result.variants:
            print(f"| {variant} | {len(cases)} | {cold_parts[variant]:.1f} | {warm_parts[variant]:.1f} | "
                  f"{1e3 * warm_parts[variant] / len(cases):.1f} |")
        print(f"| (whole evaluate call) | {len(cases)} | {cold:.1f} | {warm:.1f} | {1e3 * warm / len(cases):.1f} |")
    print(f"\nload average at the end: {os.getloadavg()[0]:.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
