"""Benchmark (not a test): how fast `--mp4` draws and writes a 200-frame clip, side view against top view.

    .venv/bin/python -m bench.render [--clip out/clip.npz] [--rounds 3] [--size 480] [--out bench/results/render.md]

Times, for each view: drawing the frames alone (t2mjax.files.render.iter_frames, after a first frame that pays for
matplotlib's import and the figure) and the whole render_clip to an mp4 (drawing, the ffmpeg encode, the
read-back frame count). Views alternate within each round, so a slow spell of this shared machine falls on both.
Then the side view's mp4 is decoded and its body measured from the pixels (the bone colours): the body's height
over the frame height, every frame. The clip: --clip (a `t2mjax generate` npz; the README's main job), else
the first 200 frames of the shared example 05_root_path. Writes the .md and a .json beside it.
"""

import argparse
import json
import os
import pathlib
import sys
import tempfile
import time

import numpy as np

REPO = pathlib.Path(__file__).resolve().parents[1]
FRAMES = 200
DEFAULT_CLIP = REPO.parent / "shared" / "data" / "kimodo-soma30-examples" / "05_root_path" / "motion.npz"


def load(clip):
    from t2mjax.files import render

    if clip is None:
        joints = np.load(DEFAULT_CLIP)["posed_joints"][:FRAMES]
        return joints, {"title": "05_root_path"}, f"{DEFAULT_CLIP.parent.name} (first {FRAMES} frames)"
    stored = render.read_clip_arrays(clip)
    overlays = {"waypoints": stored.get("waypoints"), "controller_path": stored.get("controller_path"),
                "title": str(stored.get("caption", pathlib.Path(clip).stem))}
    return stored["joints"], overlays, str(clip)


def draw_seconds(joints, overlays, view, size):
    from t2mjax.files import render

    frames = render.iter_frames(joints, view=view, size=size, **overlays)
    next(frames)
    start = time.perf_counter()
    count = sum(1 for _ in frames)
    return (time.perf_counter() - start) / count


def mp4_seconds(joints, overlays, view, size, out):
    from t2mjax.files import render

    start = time.perf_counter()
    render.render_clip(joints, out=out, view=view, size=size, **overlays)
    return time.perf_counter() - start


def body_height_fraction(mp4, size):
    """Per decoded frame: (top of the highest bone pixel to the bottom of the lowest) / frame height."""
    import imageio.v2 as imageio
    from matplotlib.colors import to_rgb

    from t2mjax.files import render

    colours = [np.array(to_rgb(colour)) * 255 for colour in render.BONE_COLOURS.values()]
    fractions = []
    with imageio.get_reader(mp4) as reader:
        for frame in reader:
            frame = frame.astype(np.float32)
            bone = np.zeros(frame.shape[:2], bool)
            for colour in colours:
                bone |= np.abs(frame - colour).max(-1) < 40
            bone[: int(0.35 * size), int(0.7 * size):] = False  # the legend's colour samples
            rows = np.flatnonzero(bone.any(1))
            fractions.append((rows.max() - rows.min()) / size if rows.size else 0.0)
    return np.array(fractions)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--clip", help="a clip .npz written by `t2mjax generate` (default: a shared example)")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--size", type=int, default=480)
    parser.add_argument("--out", default=str(REPO / "bench" / "results" / "render.md"))
    args = parser.parse_args(argv)
    sys.path.insert(0, str(REPO))
    joints, overlays, source = load(args.clip)
    load_start = os.getloadavg()
    views = ("side", "top")
    draw = {view: [] for view in views}
    write = {view: [] for view in views}
    with tempfile.TemporaryDirectory() as scratch:
        for round_ in range(args.rounds):
            for view in views:
                draw[view].append(draw_seconds(joints, overlays, view, args.size))
                write[view].append(mp4_seconds(joints, overlays, view, args.size, pathlib.Path(scratch) / f"{view}.mp4"))
                print(f"round {round_} {view}: {1 / draw[view][-1]:.1f} frames/s drawn, "
                      f"{len(joints) / write[view][-1]:.1f} frames/s to mp4", flush=True)
        heights = body_height_fraction(pathlib.Path(scratch) / "side.mp4", args.size)
    results = {
        "clip": source, "frames": int(len(joints)), "size": args.size, "rounds": args.rounds,
        "cpu_count": os.cpu_count(), "load_start": load_start, "load_end": os.getloadavg(),
        "draw_frames_per_s": {view: float(1 / np.median(draw[view])) for view in views},
        "mp4_frames_per_s": {view: float(len(joints) / np.median(write[view])) for view in views},
        "mp4_seconds": {view: float(np.median(write[view])) for view in views},
        "side_body_height_fraction": {"min": float(heights.min()), "median": float(np.median(heights)),
                                      "max": float(heights.max()), "frames": int(heights.size),
                                      "frames_under_40_percent": [int(t) for t in np.flatnonzero(heights < 0.4)]},
        "command": "python -m bench.render" + (f" --clip {args.clip}" if args.clip else ""),
    }
    out = pathlib.Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.with_suffix(".json").write_text(json.dumps(results, indent=2) + "\n")
    out.write_text(report(results))
    print(out.read_text())
    return 0


def report(results):
    side, top = results["mp4_frames_per_s"]["side"], results["mp4_frames_per_s"]["top"]
    height = results["side_body_height_fraction"]
    return "\n".join([
        f"# Rendering speed: {results['frames']} frames at {results['size']} x {results['size']} px", "",
        f"Measured by `{results['command']}` on {results['cpu_count']} shared cores (load average "
        f"{results['load_start'][0]:.1f} at the start, {results['load_end'][0]:.1f} at the end), median of "
        f"{results['rounds']} rounds, views alternating. Clip: {results['clip']}.", "",
        "| view | frames/s drawn (iter_frames) | frames/s to mp4 (render_clip) | s per mp4 |",
        "|---|---|---|---|",
        *[f"| {view} | {results['draw_frames_per_s'][view]:.1f} | {results['mp4_frames_per_s'][view]:.1f} | "
          f"{results['mp4_seconds'][view]:.2f} |" for view in ("side", "top")],
        "",
        f"The side view writes its mp4 at {side / top:.2f} x the top view's rate. Its body, measured from the decoded "
        f"mp4's bone pixels: {height['min']:.0%} of the frame height at the least, {height['median']:.0%} median, "
        f"{height['max']:.0%} at most, over {height['frames']} frames; under 40 % in "
        f"{len(height['frames_under_40_percent'])} frames {height['frames_under_40_percent']}.", "",
    ])


if __name__ == "__main__":
    sys.exit(main())
