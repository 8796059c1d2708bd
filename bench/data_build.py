"""Dataset build throughput: `t2mjax data build` on >= 1 hour of motion made from the 8 shared clips.

Each source is a Kimodo clip folder: one of the shared clips, cropped at a random start and length (>= 60 %
of it), yawed by a random angle, moved on the ground, mirrored half of the time, with 1 mm joint jitter, so
lengths vary as in real data (the encoder compiles once per padded length, not per clip). Times a fresh
build, a rebuild with nothing changed and a rebuild with one source changed.

    .venv/bin/python -m bench.data_build [--hours 1.0] [--work /tmp/t2mjax-data-bench]
"""

import argparse
import json
import pathlib
import shutil
import time

import numpy as np

REPO = pathlib.Path(__file__).resolve().parents[1]
from t2mjax.geometry import motion
from t2mjax.data import build, encode, mirror
from tests.conftest import CLIP_NAMES, EXAMPLES

FPS = 30


def _caption(meta):
    return meta["text"] if "text" in meta else meta["texts"][0]


def make_sources(folder, hours, seed=0):
    """Write perturbed copies of the shared clips until they hold `hours` of motion; returns the frame count."""
    rng = np.random.default_rng(seed)
    clips = [(dict(np.load(EXAMPLES / name / "motion.npz")), json.loads((EXAMPLES / name / "meta.json").read_text()))
             for name in CLIP_NAMES]
    frames, count = 0, 0
    while frames < hours * 3600 * FPS:
        data, meta = clips[count % len(clips)]
        length = len(data["posed_joints"])
        keep = int(rng.integers(int(0.6 * length), length + 1))
        start = int(rng.integers(0, length - keep + 1))
        joints = data["posed_joints"][start:start + keep].astype(np.float64)
        rotations = data["global_rot_mats"][start:start + keep].astype(np.float64)
        yaw = np.asarray(motion.yaw_matrix(rng.uniform(-np.pi, np.pi)), np.float64)
        joints = joints @ yaw.T + np.array([rng.uniform(-5, 5), 0.0, rng.uniform(-5, 5)])
        rotations = yaw @ rotations
        joints = joints + rng.normal(0.0, 0.001, joints.shape)
        caption = _caption(meta)
        if rng.random() < 0.5:
            joints, rotations = mirror.mirror_joints(joints), mirror.mirror_rotations(rotations)
            caption = mirror.mirror_caption(caption)
        clip = folder / f"clip{count:05d}"
        clip.mkdir(parents=True)
        np.savez(clip / "motion.npz", posed_joints=joints.astype(np.float32),
                 global_rot_mats=rotations.astype(np.float32))
        (clip / "meta.json").write_text(json.dumps({"text": caption}))
        frames += keep
        count += 1
    return frames, count


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--hours", type=float, default=1.0)
    parser.add_argument("--work", default="/tmp/t2mjax-data-bench")
    args = parser.parse_args(argv)
    work = pathlib.Path(args.work)
    shutil.rmtree(work, ignore_errors=True)
    sources, out = work / "sources", work / "dataset"
    started = time.perf_counter()
    frames, count = make_sources(sources, args.hours)
    lengths = [len(np.load(p / "motion.npz")["posed_joints"]) for p in sorted(sources.iterdir())]
    shapes = {encode.padded_length(n) for n in lengths}
    print(f"sources: {count} clips, {frames} frames = {frames / FPS / 3600:.3f} h, {len(set(lengths))} distinct "
          f"lengths, {len(shapes)} padded lengths (written in {time.perf_counter() - started:.1f} s)")

    started = time.perf_counter()
    report = build.build_dataset([sources], out)
    fresh = time.perf_counter() - started
    assert report.clips == count and not report.skipped, report.summary_lines()
    print(f"fresh build: {fresh:.1f} s = {report.frames / fresh:.0f} frames/s ({report.clips / fresh:.1f} clips/s), "
          f"{report.hours:.3f} h of motion")

    started = time.perf_counter()
    report = build.build_dataset([sources], work / "again")
    warm = time.perf_counter() - started
    print(f"fresh build into another folder, encoder already compiled: {warm:.1f} s = "
          f"{report.frames / warm:.0f} frames/s (so compiling the {len(shapes)} padded shapes took about "
          f"{fresh - warm:.0f} s of the first)")

    started = time.perf_counter()
    report = build.build_dataset([sources], out)
    unchanged = time.perf_counter() - started
    assert not report.encoded
    print(f"rebuild, nothing changed: {unchanged:.1f} s ({len(report.reused)} reused)")

    meta = sources / "clip00003" / "meta.json"
    meta.write_text(json.dumps({"text": "a person walks in a circle"}))
    started = time.perf_counter()
    report = build.build_dataset([sources], out)
    one = time.perf_counter() - started
    assert report.encoded == ["sources/clip00003"]
    print(f"rebuild, one source changed: {one:.1f} s ({len(report.encoded)} re-encoded, {len(report.reused)} reused)")


if __name__ == "__main__":
    main()
