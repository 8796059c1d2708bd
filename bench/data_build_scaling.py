"""`t2mjax data build` cost against clip length: one SOMA-30 BVH of 1k, 10k and 50k frames per build.

Each clip is a shared Kimodo clip tiled end to end (each repeat moved on by the previous repeat's pelvis
travel), written with t2mjax.files.bvh.write_bvh in cm with a caption sidecar. Per length: a fresh build (reading
the BVH, encoding, writing; the encoder compiles its padded shape) and a second fresh build into another
folder in the same process (compiled already), with the BVH read timed on its own. Linear cost means
frames/s roughly the same at every length.

    .venv/bin/python -m bench.data_build_scaling [--frames 1000 10000 50000] [--work /tmp/t2mjax-scaling]
"""

import argparse
import pathlib
import shutil
import time

import numpy as np

from t2mjax.files import bvh
from t2mjax.data import build
from t2mjax.data.readers import bvh as bvh_reader
from tests.conftest import EXAMPLES

SOURCE_CLIP = "05_root_path"


def tiled_clip(num_frames):
    """(joints [T, 30, 3], global rotations [T, 30, 3, 3]) of the source clip repeated to num_frames."""
    data = np.load(EXAMPLES / SOURCE_CLIP / "motion.npz")
    joints, rotations = data["posed_joints"].astype(np.float64), data["global_rot_mats"].astype(np.float64)
    travel = joints[-1, 0] - joints[0, 0]
    travel[1] = 0.0
    repeats = -(-num_frames // len(joints))
    tiled = np.concatenate([joints + repeat * travel for repeat in range(repeats)])[:num_frames]
    return tiled, np.concatenate([rotations] * repeats)[:num_frames]


def time_length(work, num_frames):
    folder = work / f"frames{num_frames}"
    folder.mkdir(parents=True)
    path = folder / f"tiled{num_frames}.bvh"
    bvh.write_bvh(path, *tiled_clip(num_frames), units="cm")
    path.with_suffix(".txt").write_text("a person walks along a winding path\n")
    started = time.perf_counter()
    bvh_reader.read_bvh(path)
    read = time.perf_counter() - started
    times = []
    for attempt in ("fresh", "warm"):
        started = time.perf_counter()
        report = build.build_dataset([path], work / f"out{num_frames}-{attempt}")
        times.append(time.perf_counter() - started)
        assert report.clips == 1 and report.frames == num_frames and not report.skipped, report.summary_lines()
    return read, times


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, nargs="+", default=[1000, 10000, 50000])
    parser.add_argument("--work", default="/tmp/t2mjax-scaling")
    args = parser.parse_args(argv)
    work = pathlib.Path(args.work)
    shutil.rmtree(work, ignore_errors=True)
    print("| frames | BVH read | fresh build | frames/s | warm build | frames/s |")
    print("|---|---|---|---|---|---|")
    for num_frames in args.frames:
        read, (fresh, warm) = time_length(work, num_frames)
        print(f"| {num_frames:,} | {read:.2f} s | {fresh:.2f} s | {num_frames / fresh:,.0f} | {warm:.2f} s | "
              f"{num_frames / warm:,.0f} |", flush=True)
    shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
