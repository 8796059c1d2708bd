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


def sample_batch(rng, paths_BT2, mode_probabilities, max_waypoints, T=None):
    """Waypoints [B, K, 3], mask [B, K], and the mode index [B] of each clip (modes drawn per clip)."""
    T = paths_BT2.shape[1] if T is None else T
    probabilities = np.asarray(mode_probabilities, np.float64)
    if probabilities.shape != (len(MODES),) or np.any(probabilities < 0) or probabilities.sum() <= 0:
        raise ValueError(f"mode_probabilities: need {len(MODES)} non-negative weights ({MODES}), got {mode_probabilities}")
    modes = rng.choice(len(MODES), size=len(paths_BT2), p=probabilities / probabilities.sum())
    rows = [waypoints_from_path(path, sample_frames(rng, T, MODES[m]), max_waypoints) for path, m in zip(paths_BT2, modes)]
    return np.stack([r[0] for r in rows]), np.stack([r[1] for r in rows]), modes
