"""Waypoints sampled from a ground-truth path in the five published modes.

Axis letters: B batch, T frames, K waypoints (padded, with a mask). Rows are (frame, x, z), sorted by frame.
Every mode includes the frame-0 waypoint (the start; the controller starts there), and then:
- single keyframe: one frame in [T/2, T-1];
- multi keyframe: 2-4 distinct frames in [10, T-1];
- sparse trajectory: every s frames, s in [20, 45], plus the last frame;
- dense trajectory: every s frames, s in [4, 10], plus the last frame;
- full trajectory: every frame.
"""

import numpy as np

MODES = ("single_keyframe", "multi_keyframe", "sparse_trajectory", "dense_trajectory", "full_trajectory")


def sample_frames(rng, T, mode):
    """Sorted distinct waypoint frames [n] (int) for one clip of T frames; always starts with 0."""
    if T < 2:
        raise ValueError(f"T: need at least 2 frames to sample waypoints, got {T}")
    if mode == "single_keyframe":
        later = [int(rng.integers(T // 2, T))]
    elif mode == "multi_keyframe":
        candidates = np.arange(min(10, T - 1), T)
        count = min(len(candidates), int(rng.integers(2, 5)))
        later = rng.choice(candidates, size=count, replace=False).tolist()
    elif mode in ("sparse_trajectory", "dense_trajectory"):
        low, high = (20, 45) if mode == "sparse_trajectory" else (4, 10)
        stride = int(rng.integers(low, high + 1))
        later = list(range(stride, T, stride)) + [T - 1]
    elif mode == "full_trajectory":
        later = list(range(1, T))
    else:
        raise ValueError(f"mode: unknown waypoint mode {mode!r}; expected one of {MODES}")
    return np.array(sorted(set([0] + [int(f) for f in later if 0 < f < T])), np.int64)


def waypoints_from_path(path_T2, frames, max_waypoints):
    """(waypoints [K, 3] float32, mask [K] bool) with the path's positions at `frames`, padded to max_waypoints."""
    if len(frames) > max_waypoints:
        raise ValueError(f"frames: {len(frames)} waypoints is more than max_waypoints = {max_waypoints}")
    waypoints = np.zeros((max_waypoints, 3), np.float32)
    mask = np.zeros((max_waypoints,), bool)
    waypoints[:len(frames), 0] = frames
    waypoints[:len(frames), 1:] = path_T2[frames]
    mask[:len(frames)] = True
    return waypoints, mask


def sample_batch(rng, paths_BT2, mode_probabilities, max_waypoints, T=None):
    """Waypoints [B, K, 3], mask [B, K], and the mode index [B] of each clip (modes drawn per clip)."""
    T = paths_BT2.shape[1] if T is None else T
    probabilities = np.asarray(mode_probabilities, np.float64)
    if probabilities.shape != (len(MODES),) or np.any(probabilities < 0) or probabilities.sum() <= 0:
        raise ValueError(f"mode_probabilities: need {len(MODES)} non-negative weights ({MODES}), got {mode_probabilities}")
    modes = rng.choice(len(MODES), size=len(paths_BT2), p=probabilities / probabilities.sum())
    rows = [waypoints_from_path(path, sample_frames(rng, T, MODES[m]), max_waypoints) for path, m in zip(paths_BT2, modes)]
    return np.stack([r[0] for r in rows]), np.stack([r[1] for r in rows]), modes
