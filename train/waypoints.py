"""Waypoints sampled from a ground-truth path in the five published modes, for the controller's batches.

Axis letters: B batch, T frames, K waypoints (padded, with a mask). Rows are (frame, x, z), sorted by frame.
The modes and their frames are the benchmark's (t2mjax.evaluation.modes, docs/EVALUATION.md "Modes"), so the
controller trains on what it is scored on.
"""

import numpy as np

from t2mjax.evaluation.modes import MODES, sample_frames  # noqa: F401  (the trainer's names for them)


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


FREE_LOOKAHEAD_M = 0.2  # a free row's start heading points at the first GT point this far from its start


def start_heading(path_BT2, facing_BT):
    """[B] psi at each GT path's start: towards its first point at least FREE_LOOKAHEAD_M away, or the GT facing
    at frame 0 for a path that never gets that far (a body standing in place)."""
    offsets = path_BT2 - path_BT2[:, :1]
    far = np.linalg.norm(offsets, axis=-1) >= FREE_LOOKAHEAD_M
    index = far.argmax(axis=1)
    target = offsets[np.arange(len(index)), index]
    return np.where(far.any(axis=1), np.arctan2(target[:, 1], target[:, 0]), facing_BT[:, 0]).astype(np.float32)


def start_only(waypoints_BK3, mask_BK, path_BT2, rows_B):
    """The waypoints with the rows `rows_B` (bool [B]) cut to one: their path's start at frame 0."""
    waypoints, mask = waypoints_BK3.copy(), mask_BK.copy()
    waypoints[rows_B] = 0.0
    mask[rows_B] = False
    waypoints[rows_B, 0, 1:] = path_BT2[rows_B, 0]
    mask[rows_B, 0] = True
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
