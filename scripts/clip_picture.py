"""A still picture of a generated clip (the README's): the skeleton every N frames along its path, in 3D; or, with
--frame, one frame of the mp4 exactly as `t2mjax render` draws it (t2mjax.files.render, the same frames).

    .venv/bin/python scripts/clip_picture.py out/clip.npz --out docs/main_job.png [--every 25]
    .venv/bin/python scripts/clip_picture.py out/clip.npz --out docs/side_view.png --frame 120 [--view top]

Reads the .npz that `t2mjax generate` writes (joints, controller_path, waypoints, caption). Poses fade from light
to dark with time; the waypoints are red rings on the ground, the controller's path a dashed orange line.
"""

import argparse
import pathlib
import sys

import numpy as np

REPO = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


def draw(joints_TJ3, path_T2, waypoints_K3, title, out, every=25, size=(8.0, 4.5), dpi=100):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from t2mjax.geometry import skeleton

    parents = np.array(skeleton.PARENTS)
    children = np.flatnonzero(parents >= 0)
    figure = plt.figure(figsize=size, dpi=dpi)
    axes = figure.add_subplot(projection="3d")
    frames = list(range(0, len(joints_TJ3), every)) + [len(joints_TJ3) - 1]
    shades = plt.cm.Blues(np.linspace(0.35, 1.0, len(frames)))
    for shade, t in zip(shades, frames):
        pose = joints_TJ3[t]
        for child in children:  # matplotlib's 3D y axis is the ground's z, its z axis the height
            pair = pose[[child, parents[child]]]
            axes.plot(pair[:, 0], pair[:, 2], pair[:, 1], color=shade, linewidth=1.4)
    pelvis = joints_TJ3[:, skeleton.PELVIS]
    axes.plot(pelvis[:, 0], pelvis[:, 2], 0.0 * pelvis[:, 0], color="tab:blue", linewidth=1.0, label="root (ground)")
    if path_T2 is not None:
        axes.plot(path_T2[:, 0], path_T2[:, 1], 0.0 * path_T2[:, 0], "--", color="tab:orange", linewidth=1.0,
                  label="controller path")
    if len(waypoints_K3):
        axes.scatter(waypoints_K3[:, 1], waypoints_K3[:, 2], 0.0 * waypoints_K3[:, 1], s=50, facecolors="none",
                     edgecolors="tab:red", linewidths=1.5, label="waypoints", depthshade=False)
    low, high = joints_TJ3.reshape(-1, 3).min(0), joints_TJ3.reshape(-1, 3).max(0)
    centre, half = (low + high) / 2, max(float((high - low)[[0, 2]].max()) / 2, 1.0)
    axes.set_xlim(centre[0] - half, centre[0] + half)
    axes.set_ylim(centre[2] - half, centre[2] + half)
    axes.set_zlim(0.0, max(2.0, float(high[1])))
    axes.set_zticks([0.0, 1.0, 2.0])
    axes.set_box_aspect((1.0, 1.0, max(2.0, float(high[1])) / (2 * half)), zoom=1.35)
    axes.set_xlabel("x (m)")
    axes.set_ylabel("z (m)")
    axes.set_zlabel("y (m)")
    axes.view_init(elev=20, azim=-28)
    axes.set_title(title, fontsize=9)
    axes.legend(loc="upper left", fontsize=7)
    figure.subplots_adjust(left=0.0, right=1.0, bottom=0.0, top=0.95)
    out = pathlib.Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(out, dpi=dpi)
    plt.close(figure)
    return out


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("clip", help="a clip .npz written by `t2mjax generate`")
    parser.add_argument("--out", required=True, help="PNG to write")
    parser.add_argument("--every", type=int, default=25, help="frames between drawn poses (default 25)")
    parser.add_argument("--frame", type=int, help="write this frame (0-based) of the rendered video instead")
    parser.add_argument("--view", choices=("side", "top"), default="side", help="the video's view, with --frame")
    args = parser.parse_args(argv)
    if args.frame is not None:
        from t2mjax.files import render

        print(render.render_clip_file(args.clip, png=args.out, frame=args.frame, view=args.view)[0])
        return 0
    with np.load(args.clip, allow_pickle=False) as clip:
        joints = np.asarray(clip["joints"], np.float32)
        path = np.asarray(clip["controller_path"], np.float32) if "controller_path" in clip.files else None
        waypoints = np.asarray(clip["waypoints"], np.float32).reshape(-1, 3)
        caption = str(clip["caption"]) if "caption" in clip.files else ""
    title = f'"{caption}", {len(joints)} frames: a pose every {args.every} frames'
    print(draw(joints, path, waypoints, title, args.out, every=args.every))
    return 0


if __name__ == "__main__":
    sys.exit(main())
