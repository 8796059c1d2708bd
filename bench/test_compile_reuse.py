"""What a test module pays for its first generation on the tiny bundle when jax's caches were cleared before it
(tests/conftest.py's rule until the test tiers) and when they were kept (its rule now, below 3 GB).

    .venv/bin/python -m bench.test_compile_reuse [--runs 3] [--frames 64]

Each run is one "module": a new Engine on the tiny synthetic bundle (t2mjax.testing.synthetic) and one 64-frame
generate, as a bundle-using test module starts. Cleared and kept runs alternate. Prints wall and process CPU
seconds (all of this process' threads; on a loaded machine the CPU figure is the one that compares).
"""

import argparse
import statistics
import tempfile
import time

import jax

from t2mjax.geometry import constraints
from t2mjax.runtime.engine import Engine
from t2mjax.testing.synthetic import build_synthetic_bundle


def first_generation(bundle_dir, frames):
    """(wall s, CPU s) of a new engine's first generate."""
    wall, cpu = time.perf_counter(), time.process_time()
    engine = Engine.load(bundle_dir)
    rows = constraints.parse_waypoints(f"0,0,0;{frames - 1},1,1")
    engine.generate(["a person walks"], [rows], frames, jax.random.key(0), cleanup=False)
    return time.perf_counter() - wall, time.process_time() - cpu


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--frames", type=int, default=64)
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory() as workdir:
        bundle_dir = f"{workdir}/tiny"
        build_synthetic_bundle(bundle_dir, "tiny", seed=0)
        first_generation(bundle_dir, args.frames)  # the process' own first compile, in neither column
        figures = {"cleared": [], "kept": []}
        for _ in range(args.runs):
            jax.clear_caches()
            figures["cleared"].append(first_generation(bundle_dir, args.frames))
            figures["kept"].append(first_generation(bundle_dir, args.frames))
    for name, runs in figures.items():
        walls, cpus = zip(*runs)
        print(f"{name:8s} wall median {statistics.median(walls):6.2f} s  CPU median {statistics.median(cpus):6.2f} s  "
              f"(runs: {', '.join(f'{w:.2f}/{c:.2f}' for w, c in runs)})")


if __name__ == "__main__":
    main()
