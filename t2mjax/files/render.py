"""Skeleton animations to mp4 / gif: a side view (a perspective camera that follows the body, the default) or a
top view (the XZ ground plane), with the root path, the target waypoints and the controller's path.

Axis letters: T frames, J joints (30), K waypoints.

Rendering is an optional extra (`pip install t2mjax[render]`): matplotlib and imageio are imported inside
the functions, so `import t2mjax` (and importing this module) never loads them. matplotlib is driven through
its Agg canvas directly, without pyplot, so no global backend is switched in the caller's process.

Views are true projections of the right-handed, Y-up world: "top" looks down -Y with +Z up the image, so +X
(the character's left at heading 0) points left; "side" looks along +X from the -X side, +Z to the right,
+Y up.
"""

import pathlib

import numpy as np

from t2mjax.geometry import skeleton
from t2mjax.core import staged_files
from t2mjax.geometry.constraints import ConstraintList
from t2mjax.files.views import DEFAULT_VIEW, VIEWS

FORMATS = (".mp4", ".gif")


def _as_xz(array, field, frames=None):
    array = np.asarray(array, np.float32)
    if array.ndim != 2 or array.shape[1] != 2 or (frames is not None and array.shape[0] != frames):
        want = f"({frames}, 2)" if frames is not None else "(N, 2)"
        raise ValueError(f"{field}: expected shape {want} of (x, z), got {array.shape}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{field}: values must be finite")
    return array


def _waypoint_rows(waypoints):
    """(frame, x, z) rows [K, 3] from a ConstraintList, a [K, 3] array or a (waypoints, mask) pair."""
    if waypoints is None:
        return np.zeros((0, 3), np.float32)
    if isinstance(waypoints, ConstraintList):
        return np.array([(c.frame, *c.value) for c in waypoints], np.float32).reshape(-1, 3)
    if isinstance(waypoints, tuple) and len(waypoints) == 2:
        rows, mask = (np.asarray(part) for part in waypoints)
        if mask.shape != rows.shape[:1]:
            raise ValueError(f"waypoints: mask shape {mask.shape} does not match waypoints {rows.shape}")
        waypoints = rows[mask.astype(bool)]
    rows = np.asarray(waypoints, np.float32)
    if rows.ndim != 2 or rows.shape[1] != 3:
        raise ValueError(f"waypoints: expected shape (K, 3) of (frame, x, z), got {rows.shape}")
    if not np.all(np.isfinite(rows)):
        raise ValueError("waypoints: values must be finite")
    return rows


def iter_frames(joints, path=None, waypoints=None, controller_path=None, view=DEFAULT_VIEW, size=480,
                title=None, fps=30.0):
    """Yield RGB frames uint8 [size, size, 3], one per frame of joints [T, J, 3].

    path [T, 2]: the root path to draw (default: the pelvis' (x, z)); waypoints: see `_waypoint_rows`
    (a waypoint turns solid once its frame is reached); controller_path [N, 2]: the controller's path in full.
    view "side": the chase camera of t2mjax.files.camera (fps sets its smoothing in seconds); "top": a fixed plot of
    the ground plane.
    """
    joints = np.asarray(joints, np.float32)
    if joints.ndim != 3 or joints.shape[1:] != (skeleton.NUM_JOINTS, 3):
        raise ValueError(f"joints: expected shape (T, {skeleton.NUM_JOINTS}, 3), got {joints.shape}")
    if joints.shape[0] < 1:
        raise ValueError("joints: need at least one frame, got T = 0")
    if not np.all(np.isfinite(joints)):
        raise ValueError("joints: values must be finite")
    if view not in VIEWS:
        raise ValueError(f"view: must be one of {VIEWS}, got {view!r}")
    if not isinstance(size, int) or size < 64 or size % 16:
        raise ValueError(f"size: must be an integer multiple of 16 (video macro blocks), >= 64, got {size!r}")
    num_frames = joints.shape[0]
    path = joints[:, skeleton.PELVIS, [0, 2]] if path is None else _as_xz(path, "path", num_frames)
    rows = _waypoint_rows(waypoints)
    controller = None if controller_path is None else _as_xz(controller_path, "controller_path")
    draw = _top_frames if view == "top" else _side_frames
    yield from draw(joints, path, rows, controller, size, title or f"{view} view", fps)


def _bone_pairs():
    parents = np.array(skeleton.PARENTS)
    children = np.flatnonzero(parents >= 0)
    return children, parents[children]


def _top_frames(joints, path, rows, controller, size, title, fps):
    """The top view: a fixed plot of the ground plane (x, z) in metres, the whole clip in frame."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.collections import LineCollection
    from matplotlib.figure import Figure

    num_frames = joints.shape[0]
    screen_joints = joints[..., [0, 2]]  # [T, J, 2]
    screen_targets = rows[:, 1:]
    children, parents = _bone_pairs()

    everything = [screen_joints.reshape(-1, 2), path, screen_targets]
    if controller is not None:
        everything.append(controller)
    everything = np.concatenate(everything)
    low, high = everything.min(0), everything.max(0)
    centre, half = (low + high) / 2, max(float((high - low).max()) / 2, 0.5) * 1.1

    figure = Figure(figsize=(size / 100, size / 100), dpi=100)
    canvas = FigureCanvasAgg(figure)
    axes = figure.add_axes((0.14, 0.11, 0.82, 0.81))
    axes.set_xlim(centre[0] - half, centre[0] + half)
    axes.set_ylim(centre[1] - half, centre[1] + half)
    axes.set_aspect("equal")
    axes.invert_xaxis()  # looking down -Y with +Z up puts +X on the left
    axes.set_xlabel("x (m)")
    axes.set_ylabel("z (m)")
    axes.grid(True, color="0.9")
    axes.set_title(title, fontsize=9)

    if controller is not None:
        axes.plot(*controller.T, "--", color="tab:orange", linewidth=1.2, label="controller")
    axes.plot(*path.T, color="0.75", linewidth=1.0)
    # Moving artists are `animated`: the static background is drawn once and each frame only redraws them.
    (trail,) = axes.plot([], [], color="tab:blue", linewidth=1.5, label="root path", animated=True)
    target_marks = axes.scatter(*screen_targets.T, s=40, marker="o", edgecolors="tab:red", facecolors="none",
                                label="waypoints", zorder=3, animated=True)
    bones = LineCollection([], colors="black", linewidths=1.5, zorder=4, animated=True)
    axes.add_collection(bones)
    counter = axes.text(0.02, 0.97, "", transform=axes.transAxes, va="top", fontsize=8, animated=True)
    axes.legend(loc="upper right", fontsize=7)
    canvas.draw()
    background = canvas.copy_from_bbox(figure.bbox)

    for t in range(num_frames):
        bones.set_segments(np.stack([screen_joints[t, children], screen_joints[t, parents]], 1))
        trail.set_data(path[: t + 1, 0], path[: t + 1, 1])
        reached = rows[:, 0] <= t
        target_marks.set_facecolors(np.where(reached[:, None], [[0.84, 0.15, 0.16, 1.0]], [[0, 0, 0, 0]]))
        counter.set_text(f"frame {t + 1}/{num_frames}")
        canvas.restore_region(background)
        for artist in (trail, target_marks, bones, counter):
            axes.draw_artist(artist)
        yield np.asarray(canvas.buffer_rgba())[..., :3].copy()


GRID_STEP_M = 0.5  # ground grid spacing
GRID_HALF_M = 8.0  # the grid drawn around the look-at point
GRID_PIECE_M = 1.0  # grid lines are cut into pieces this long, each shaded by its own depth
GRID_SHADES = 4
LEGEND_MIN_SIZE = 320  # pixels
WAYPOINT_RADIUS_M = 0.2
BONE_COLOURS = {"Left": "tab:blue", "Right": "tab:red"}  # the legs told apart, so the gait reads


def _grid_pieces():
    """Ground grid segments around the origin: (starts [N, 3], ends [N, 3]) at height 0."""
    lines = np.arange(-GRID_HALF_M, GRID_HALF_M + 1e-9, GRID_STEP_M)
    cuts = np.arange(-GRID_HALF_M, GRID_HALF_M + 1e-9, GRID_PIECE_M)
    across, along = np.meshgrid(lines, cuts[:-1], indexing="ij")
    across, along = across.ravel(), along.ravel()
    zeros = np.zeros_like(across)
    starts = np.concatenate([np.stack([across, zeros, along], -1), np.stack([along, zeros, across], -1)])
    ends = np.concatenate([np.stack([across, zeros, along + GRID_PIECE_M], -1),
                           np.stack([along + GRID_PIECE_M, zeros, across], -1)])
    return starts, ends


def _on_ground(xz):
    xz = np.asarray(xz, np.float64).reshape(-1, 2)
    return np.stack([xz[:, 0], np.zeros(len(xz)), xz[:, 1]], -1)


def _joined(segments):
    """(xs, ys) of pixel segments [M, 2, 2] as one NaN-broken polyline: one matplotlib path per artist is far
    cheaper to draw than a collection of M paths."""
    broken = np.concatenate([segments, np.full((len(segments), 1, 2), np.nan)], 1).reshape(-1, 2)
    return broken[:, 0], broken[:, 1]


def _side_frames(joints, path, rows, controller, size, title, fps):
    """The side view: a perspective chase camera (t2mjax.files.camera) over a ground grid, with the whole root path,
    the controller's path and the waypoints drawn on the ground."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.collections import PolyCollection
    from matplotlib.colors import to_rgba
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D

    from t2mjax.files import camera as chase

    num_frames = joints.shape[0]
    cameras = chase.follow(joints, size, fps)
    children, parents = _bone_pairs()
    bone_side = np.array([next((side for side in BONE_COLOURS if skeleton.JOINT_NAMES[child].startswith(side)), "")
                          for child in children])
    grid_starts, grid_ends = _grid_pieces()
    path_points = _on_ground(path)
    controller_points = None if controller is None else _on_ground(controller)
    angles = np.linspace(0.0, 2 * np.pi, 25)
    ring = WAYPOINT_RADIUS_M * np.stack([np.cos(angles), np.sin(angles)], -1)  # [24 + 1, 2]
    rings = [_on_ground(row[1:] + ring) for row in rows]
    waypoint_colour = to_rgba("tab:purple")

    figure = Figure(figsize=(size / 100, size / 100), dpi=100)
    canvas = FigureCanvasAgg(figure)
    axes = figure.add_axes((0.0, 0.0, 1.0, 1.0))
    axes.set_xlim(0, size)
    axes.set_ylim(size, 0)  # image rows grow downwards
    axes.set_axis_off()
    axes.text(0.5, 0.985, title, transform=axes.transAxes, ha="center", va="top", fontsize=9)

    def line(colour, width, **style):
        (artist,) = axes.plot([], [], color=colour, linewidth=width, animated=True, **style)
        return artist

    # The grid fades with depth in GRID_SHADES steps (one artist each), so its far edge does not end in a hard line.
    grid = [line(shade, 0.8) for shade in np.linspace(0.55, 0.95, GRID_SHADES).astype(str)]
    full_path, trail = line("0.6", 1.0, label="root path"), line("tab:green", 2.0, label="travelled")
    planned = line("tab:orange", 1.2, linestyle="--", label="controller") if controller is not None else None
    targets = PolyCollection([], edgecolors=[waypoint_colour], linewidths=1.5, animated=True)
    axes.add_collection(targets)
    bones = {side: line(BONE_COLOURS.get(side, "0.1"), 2.2, solid_capstyle="round", label=side.lower() or None)
             for side in ("", *BONE_COLOURS)}
    counter = axes.text(0.02, 0.02, "", transform=axes.transAxes, va="bottom", fontsize=8, animated=True)
    handles = [full_path, trail] + ([planned] if planned is not None else []) + [
        Line2D([], [], marker="o", linestyle="", markerfacecolor="none", color=waypoint_colour, label="waypoints"),
        bones["Left"], bones["Right"]]
    if size >= LEGEND_MIN_SIZE:  # in a small panel (the evaluation's gif grid) the legend would cover the body
        axes.legend(handles=handles, loc="upper right", bbox_to_anchor=(1.0, 0.95), fontsize=6, frameon=False)
    canvas.draw()
    background = canvas.copy_from_bbox(figure.bbox)

    for t in range(num_frames):
        # The grid stays at world multiples of GRID_STEP_M, so it slides under the camera as the body moves.
        look_at = cameras.eye[t] + chase.DISTANCE_M * cameras.forward[t]
        anchor = np.round(look_at / GRID_STEP_M) * GRID_STEP_M * np.array([1.0, 0.0, 1.0])
        segments, _, depth = cameras.project_segments(t, grid_starts + anchor, grid_ends + anchor)
        shade = np.clip((depth - chase.DISTANCE_M) / (GRID_HALF_M - 1.0) * GRID_SHADES, 0, GRID_SHADES - 1).astype(int)
        for level, artist in enumerate(grid):
            artist.set_data(*_joined(segments[shade == level]))
        full_path.set_data(*_joined(cameras.project_segments(t, path_points[:-1], path_points[1:])[0]))
        trail.set_data(*_joined(cameras.project_segments(t, path_points[:t], path_points[1:t + 1])[0]))
        if planned is not None:
            planned.set_data(*_joined(cameras.project_segments(t, controller_points[:-1], controller_points[1:])[0]))
        visible, faces = [], []
        for row, points in zip(rows, rings):
            pixels, depth = cameras.project(t, points)
            if np.all(depth > chase.NEAR_M):
                visible.append(pixels)
                faces.append(waypoint_colour if row[0] <= t else (0.0, 0.0, 0.0, 0.0))
        targets.set_verts(visible)
        targets.set_facecolors(faces)
        pose = cameras.project(t, joints[t])[0]
        pose_segments = np.stack([pose[children], pose[parents]], 1)
        for side, artist in bones.items():
            artist.set_data(*_joined(pose_segments[bone_side == side]))
        counter.set_text(f"frame {t + 1}/{num_frames}")
        canvas.restore_region(background)
        for artist in [*grid, full_path, *([planned] if planned is not None else []), trail, targets,
                       *bones.values(), counter]:
            axes.draw_artist(artist)
        yield np.asarray(canvas.buffer_rgba())[..., :3].copy()


def _open_writer(out, fps):
    if out.suffix == ".mp4":
        from t2mjax.files.video import Mp4Writer

        return Mp4Writer(out, fps)
    import imageio.v2 as imageio

    return imageio.get_writer(out, mode="I", duration=1000.0 / fps, loop=0)


def check_written(path, frames):
    """Read a rendered file back: an mp4 must decode to `frames` frames; a gif must decode to its last frame
    (the gif writer may merge equal frames, so its count can be lower). OSError when it does not."""
    path = pathlib.Path(path)
    if path.suffix == ".mp4":
        from t2mjax.files.video import count_frames

        found = count_frames(path)
        if found != frames:
            raise OSError(f"{path} holds {found} of its {frames} frames")
        return
    from PIL import Image

    try:
        with Image.open(path) as image:
            for index in range(getattr(image, "n_frames", 1)):
                image.seek(index)
                image.load()
    except (OSError, ValueError, EOFError) as error:
        raise OSError(f"{path} does not decode ({error})") from None


def render_clip(joints, path=None, waypoints=None, controller_path=None, out="clip.mp4", view=DEFAULT_VIEW, fps=30,
                size=480, title=None, replace=True):
    """Write the animation of joints [T, J, 3] to `out` (a .mp4 or .gif path, or several); returns the paths.

    One frame per motion frame, played at `fps`. See `iter_frames` for the overlays. Each file is read back
    (`check_written`) before it gets its name; replace=False refuses to replace a file that exists by then.
    """
    outs = [pathlib.Path(out)] if isinstance(out, (str, pathlib.Path)) else [pathlib.Path(o) for o in out]
    if not outs:
        raise ValueError("out: need at least one output path")
    for target in outs:
        if target.suffix not in FORMATS:
            raise ValueError(f"out: {target} must end in one of {FORMATS}")
    if not (isinstance(fps, (int, float)) and fps > 0):
        raise ValueError(f"fps: must be a positive number, got {fps!r}")
    frames = iter_frames(joints, path, waypoints, controller_path, view, size, title, fps)
    first = next(frames)  # validates the inputs before any file is created
    # Written under a staging name and renamed once read back whole: an interrupted or failed render leaves no
    # file that looks finished (a rerun of `t2mjax batch` trusts the files it finds).
    staging = [staged_files.staging_path(target) for target in outs]
    writers, count = [], np.asarray(joints).shape[0]
    try:
        try:
            for target in staging:
                target.parent.mkdir(parents=True, exist_ok=True)
                writers.append(_open_writer(target, fps))
            for frame in _chain(first, frames):
                for writer in writers:
                    writer.append_data(frame)
        finally:
            for writer in writers:
                writer.close()
        for target in staging:
            check_written(target, count)
        for target, final in zip(staging, outs):
            staged_files.commit(target, final, replace=replace)
    except FileExistsError:
        raise
    except (OSError, RuntimeError) as error:  # ffmpeg's and the file system's failures, with the path named
        raise ValueError(f"render: could not write {', '.join(map(str, outs))} ({type(error).__name__}: "
                         f"{str(error).strip().splitlines()[0] if str(error).strip() else ''})") from None
    finally:
        for target in staging:
            target.unlink(missing_ok=True)
    return outs


def _chain(first, rest):
    yield first
    yield from rest


# Keys read from a clip .npz, in order of preference for the skeleton.
CLIP_JOINT_KEYS = ("joints", "posed_joints")  # [T, J, 3]; "posed_joints" as in the shared Kimodo examples
CLIP_FEATURE_KEY = "features"  # [T, 369], used when no joints are stored


def read_clip_arrays(clip):
    """{key: array} of a clip .npz, or a ValueError naming the file. Pickled entries are refused without
    pointing at numpy's allow_pickle (that loads code from whoever wrote the file)."""
    try:
        with np.load(clip) as data:
            return {key: data[key] for key in data.files}
    except (OSError, ValueError, EOFError, KeyError, AttributeError) as error:
        lines = str(error).strip().splitlines()
        reason = ("not an .npz archive: numpy would have to unpickle it, which t2mjax never does (that can run "
                  "code)") if "pickle" in str(error) else lines[0] if lines else ""
        raise ValueError(f"clip: {clip} is not a readable .npz of arrays ({reason or type(error).__name__})") from None


def render_clip_file(clip, mp4=None, gif=None, view=DEFAULT_VIEW, fps=None, size=480, replace=True, png=None,
                     frame=0):
    """Render a clip .npz (the CLI's `t2mjax render`); returns the written paths.

    Reads "joints" (or "posed_joints", or else "features" [T, 369] decoded with motion.features_to_joints),
    and when present "path" [T, 2], "waypoints" [K, 3] (with "waypoint_mask" [K]), "controller_path" [N, 2],
    "fps", "caption" (the title; else the file's name). With neither mp4 nor gif nor png given, writes the clip's
    name with .mp4. png: a picture of motion frame `frame` (0-based), drawn by the same frames as the video.
    """
    clip = pathlib.Path(clip)
    stored = read_clip_arrays(clip)
    joint_key = next((key for key in CLIP_JOINT_KEYS if key in stored), None)
    if joint_key is not None:
        joints = stored[joint_key]
    elif CLIP_FEATURE_KEY in stored:
        from t2mjax.geometry import motion

        joints = np.asarray(motion.features_to_joints(stored[CLIP_FEATURE_KEY]))
    else:
        raise ValueError(
            f"clip: {clip} holds none of {CLIP_JOINT_KEYS + (CLIP_FEATURE_KEY,)}; found {sorted(stored)}"
        )
    waypoints = stored.get("waypoints")
    if waypoints is not None and "waypoint_mask" in stored:
        waypoints = (waypoints, stored["waypoint_mask"])
    if fps is None:
        fps = float(stored["fps"]) if "fps" in stored else 30.0
    title = str(stored["caption"])[:TITLE_CHARACTERS] if "caption" in stored else clip.stem
    overlays = dict(path=stored.get("path"), waypoints=waypoints, controller_path=stored.get("controller_path"),
                    view=view, size=size, title=title)
    written = []
    if png is not None:
        written.append(_write_png(iter_frames(joints, fps=fps, **overlays), len(joints), frame, png, replace))
    outs = [o for o in (mp4, gif) if o is not None] or ([] if written else [clip.with_suffix(".mp4")])
    if outs:
        written += render_clip(joints, out=outs, fps=fps, replace=replace, **overlays)
    return written


TITLE_CHARACTERS = 60


def _write_png(frames, count, frame, out, replace):
    """Motion frame `frame` of the `count` frames to the .png `out`, staged and committed like the videos."""
    from PIL import Image

    out = pathlib.Path(out)
    if out.suffix != ".png":
        raise ValueError(f"png: {out} must end in .png")
    if not (isinstance(frame, int) and 0 <= frame < count):
        raise ValueError(f"frame: must be an integer in [0, {count - 1}] (the clip's frames), got {frame!r}")
    for index, picture in enumerate(frames):
        if index == frame:
            break
    staging = staged_files.staging_path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    try:
        Image.fromarray(picture).save(staging, format="PNG")
        return staged_files.commit(staging, out, replace=replace)
    finally:
        staging.unlink(missing_ok=True)
