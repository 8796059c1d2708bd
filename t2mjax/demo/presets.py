"""What the demo offers ready-made: validated captions, five preset constraint modes, trajectory shapes.

Axis letters: K waypoints, S samples of a dense curve. Waypoint rows are (frame, x, z), metres, +Z forward,
+X the character's left at heading 0 (t2mjax.files.render's convention), sorted by frame.

Presets are drawn from a real clip's root path (assets/preset_root_path.npy, a slow forward walk; see the .md
beside it), sampled the way the controller's training data samples waypoints (train/waypoints.py), but
deterministically so that a preset is the same every time:
- single: the start and the last frame;
- multi: the start and three evenly spaced later frames;
- small_traj: every SMALL_TRAJ_STRIDE frames plus the last (a sparse trajectory);
- big_traj: every BIG_TRAJ_STRIDE frames plus the last (a dense trajectory);
- full_traj: every frame.
A preset covers min(T, 300) frames: the clip's own timing is kept (stretching it would change its speed and
take the controller out of distribution), so with T above 300 the frames past 299 are unconstrained.

The trajectory builder lays `num_waypoints` waypoints equally spaced in arc length along a shape and spreads
their frames evenly over [0, T-1] (about constant speed, as the model card advises).
"""

import functools
import math
import pathlib

import numpy as np

VALIDATED_CAPTIONS = (  # model card, "Captions that work well"
    "a neutral paced forward walk from start to finish",
    "A person is walking forward at a steady pace.",
    "A person jogs forward at a steady pace.",
    "person jogs forward without speeding up to a run",
)
PRESET_MODES = ("single", "multi", "small_traj", "big_traj", "full_traj")
SMALL_TRAJ_STRIDE = 30  # inside the sparse-trajectory training range [20, 45]
BIG_TRAJ_STRIDE = 8  # inside the dense-trajectory training range [4, 10]
MULTI_LATER_FRAMES = 3

TRAJECTORY_SHAPES = ("straight", "curve_left", "curve_right", "zigzag", "s_curve", "arc90")
ZIGZAG_PERIODS = 2
_CURVE_SAMPLES = 4001

PRESET_PATH_FILE = pathlib.Path(__file__).resolve().parent.parent / "assets" / "preset_root_path.npy"


@functools.lru_cache(maxsize=1)
def preset_path():
    """The reference root path [300, 2] (x, z) in metres, read-only."""
    path = np.load(PRESET_PATH_FILE, allow_pickle=False)
    if path.ndim != 2 or path.shape[1] != 2 or not np.all(np.isfinite(path)):
        raise ValueError(f"{PRESET_PATH_FILE}: expected finite values of shape (N, 2), got {path.shape}")
    path.setflags(write=False)
    return path


def _check_frames(frames, minimum=1):
    if isinstance(frames, bool) or not isinstance(frames, (int, np.integer)) or frames < minimum:
        raise ValueError(f"frames: must be an integer >= {minimum}, got {frames!r}")
    return int(frames)


def preset_frames(mode, frames, path_length):
    """Sorted distinct waypoint frames of a preset mode for a clip of `frames` frames."""
    if mode not in PRESET_MODES:
        raise ValueError(f"mode: unknown preset {mode!r}; expected one of {PRESET_MODES}")
    frames = _check_frames(frames)
    last = min(frames, path_length) - 1
    if mode == "single":
        chosen = [0, last]
    elif mode == "multi":
        chosen = [0] + [round(last * (i + 1) / MULTI_LATER_FRAMES) for i in range(MULTI_LATER_FRAMES)]
    elif mode in ("small_traj", "big_traj"):
        stride = SMALL_TRAJ_STRIDE if mode == "small_traj" else BIG_TRAJ_STRIDE
        chosen = list(range(0, last + 1, stride)) + [last]
    else:
        chosen = list(range(last + 1))
    return np.array(sorted(set(int(f) for f in chosen)), np.int64)


def preset_waypoints(mode, frames, path=None):
    """Waypoints [K, 3] (frame, x, z) float64 of a preset mode, taken from `path` (default: preset_path())."""
    path = preset_path() if path is None else np.asarray(path, np.float64)
    chosen = preset_frames(mode, frames, len(path))
    return np.concatenate([chosen[:, None].astype(np.float64), path[chosen].astype(np.float64)], axis=1)


def _finite(value, field, minimum=None, strict=False):
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)) \
            or not math.isfinite(value):
        raise ValueError(f"{field}: must be a finite number, got {value!r}")
    if minimum is not None and (value <= minimum if strict else value < minimum):
        raise ValueError(f"{field}: must be {'>' if strict else '>='} {minimum}, got {value!r}")
    return float(value)


def shape_curve(shape, length, amplitude, samples=_CURVE_SAMPLES):
    """A dense polyline [S, 2] (x, z) of a trajectory shape, starting at the origin heading +Z.

    `length` is the forward extent (z at the end) for every shape but arc90, where it is the arc's length
    (a quarter circle turning left, radius 2 length / pi; `amplitude` is not used there). `amplitude` is the
    largest lateral offset: curve_left/curve_right bend quadratically to +/- amplitude, zigzag is a triangle
    wave of ZIGZAG_PERIODS periods, s_curve one period of a sine.
    """
    if shape not in TRAJECTORY_SHAPES:
        raise ValueError(f"shape: unknown trajectory shape {shape!r}; expected one of {TRAJECTORY_SHAPES}")
    length = _finite(length, "length", 0.0, strict=True)
    amplitude = _finite(amplitude, "amplitude", 0.0)
    u = np.linspace(0.0, 1.0, samples)
    if shape == "arc90":
        radius = 2.0 * length / math.pi
        angle = u * math.pi / 2
        return np.stack([radius * (1.0 - np.cos(angle)), radius * np.sin(angle)], axis=1)
    if shape == "straight":
        lateral = np.zeros_like(u)
    elif shape == "curve_left":
        lateral = amplitude * u ** 2
    elif shape == "curve_right":
        lateral = -amplitude * u ** 2
    elif shape == "zigzag":
        lateral = amplitude * (2.0 / math.pi) * np.arcsin(np.sin(2.0 * math.pi * ZIGZAG_PERIODS * u))
    else:  # s_curve
        lateral = amplitude * np.sin(2.0 * math.pi * u)
    return np.stack([lateral, length * u], axis=1)


def resample_by_arc_length(curve, count):
    """`count` points [count, 2] equally spaced in arc length along a polyline [S, 2], ends included."""
    curve = np.asarray(curve, np.float64)
    steps = np.linalg.norm(np.diff(curve, axis=0), axis=1)
    cumulative = np.concatenate([[0.0], np.cumsum(steps)])
    targets = np.linspace(0.0, cumulative[-1], count)
    return np.stack([np.interp(targets, cumulative, curve[:, i]) for i in range(2)], axis=1)


def trajectory_waypoints(shape, num_waypoints, length, amplitude, frames, start=(0.0, 0.0)):
    """Waypoints [K, 3] (frame, x, z): K = num_waypoints points of the shape, equal arc length apart, with
    frames round(k (T - 1) / (K - 1)) spread evenly over the clip, the shape shifted to begin at `start`."""
    frames = _check_frames(frames, minimum=2)
    if isinstance(num_waypoints, bool) or not isinstance(num_waypoints, (int, np.integer)) \
            or not 2 <= num_waypoints <= frames:
        raise ValueError(f"num_waypoints: must be an integer in [2, T] = [2, {frames}] (one frame each), "
                         f"got {num_waypoints!r}")
    points = resample_by_arc_length(shape_curve(shape, length, amplitude), int(num_waypoints))
    points = points + np.asarray(start, np.float64)
    chosen = np.round(np.linspace(0, frames - 1, int(num_waypoints)))
    return np.concatenate([chosen[:, None], points], axis=1)
