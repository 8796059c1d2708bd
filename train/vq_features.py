"""What the body models see: 369-d clips in a root mode (t2mjax.geometry.motion.RootMode), normalised by stats of that mode.

Axis letters: T frames, C feature width (369), A active dims.
A built dataset stores the absolute layout. In 'delta' mode (the published team's "local velocity" variant,
MOTION_FORMAT.md) dims 0, 2 hold the per-frame ground displacement and dims 3:5 (cos, sin) of the per-frame
turn, so the codes describe motion, not where it happens. Frame 0 holds the absolute heading, as in
motion.from_absolute, but for x and z it repeats the first step instead of the absolute position: the
decoded body starts one step from the origin (a translation, which nothing downstream reads). Whole clips are
converted before windowing, so a window's first frame holds a true per-frame step. The stats of a mode keep
the dataset's ActiveDims; Mean, Std and ConstFill are recomputed over the converted train clips.
"""

import grain
import numpy as np

from t2mjax.geometry import motion
from t2mjax.data import stats as data_stats
from t2mjax.data import transforms

ROOT_X, ROOT_Z = motion.ROOT.start, motion.ROOT.start + 2
COS, SIN = motion.HEADING.start, motion.HEADING.start + 1


def in_mode(features_TC, mode):
    """[T, 369] absolute-layout features -> the layout of `mode` (a new float32 array; numpy only)."""
    features_TC = np.array(features_TC, np.float32)
    if motion.RootMode(mode) is motion.RootMode.ABSOLUTE:
        return features_TC
    theta_T = np.arctan2(features_TC[:, SIN].astype(np.float64), features_TC[:, COS].astype(np.float64))
    turn_T = np.concatenate([theta_T[:1], np.mod(np.diff(theta_T) + np.pi, 2 * np.pi) - np.pi])  # angles.wrap_angle
    for dim in (ROOT_X, ROOT_Z):
        features_TC[:, dim] = _first_step_repeated(np.diff(features_TC[:, dim].astype(np.float64)))
    features_TC[:, COS], features_TC[:, SIN] = np.cos(turn_T), np.sin(turn_T)
    return features_TC


def _first_step_repeated(steps_T1):
    """Per-frame steps [T - 1] -> [T]: frame 0 repeats the first step (0 for a 1-frame clip).

    A zero at frame 0 next to steps of centimetres is an edge the decoder smooths over, and the integrated
    root then carries that error through the whole clip."""
    return np.concatenate([steps_T1[:1] if len(steps_T1) else [0.0], steps_T1])


class InMode(grain.transforms.Map):
    """A source record's whole clip converted to `mode` (put it before the window transform)."""

    def __init__(self, mode):
        self.mode = motion.RootMode(mode).value

    def map(self, element):
        return {**element, "features": in_mode(element["features"], self.mode)}


def weight_root(stats, weight):
    """Std of root x and z divided by `weight`: their errors then count weight x more in a normalised loss, as
    HumanML3D's Std divides its foot-contact dims by feat_bias = 5 (T2M's cal_mean_variance)."""
    if weight == 1:
        return stats
    position = {int(dim): i for i, dim in enumerate(np.asarray(stats["ActiveDims"]))}
    std = np.array(stats["Std"], np.float32)
    for dim in (ROOT_X, ROOT_Z):
        std[position[dim]] /= weight
    return {**stats, "Std": std}


def mode_stats(dataset, positions, mode, base, root_weight=1.0):
    """bones_stats of the clips at `positions` in `mode` over the active dims of `base` (the dataset's stats),
    root x and z weighted by `root_weight` (weight_root)."""
    if motion.RootMode(mode) is motion.RootMode.ABSOLUTE:
        return weight_root(dict(base), root_weight)
    active = np.asarray(base["ActiveDims"])
    _, mean, variance = data_stats.moments(in_mode(dataset.features(p), mode) for p in positions)
    std = np.sqrt(variance)
    flat = active[std[active] <= data_stats.MIN_STD]
    if flat.size:
        raise ValueError(f"stats: active dims {flat[:10].tolist()} do not vary in {mode!r} mode (std <= "
                         f"{data_stats.MIN_STD}); Std is a divisor")
    inactive = np.setdiff1d(np.arange(motion.NUM_FEATURES), active)
    return weight_root({"Mean": mean[active].astype(np.float32), "Std": std[active].astype(np.float32),
                        "ActiveDims": active, "ConstFill": mean[inactive].astype(np.float32)}, root_weight)


def stats_mode(stats):
    """The root mode a bundle reads off these stats (motion.detect_root_mode)."""
    return motion.detect_root_mode(stats["Std"], stats.get("ActiveDims"))[0].value


def normaliser(stats):
    return transforms.Normalise(stats["Mean"], stats["Std"], stats.get("ActiveDims"))


def model_input(features_TC, stats, mode):
    """Stored clip features [T, 369] -> the VQ's normalised input [T, A] in `mode`."""
    return normaliser(stats).map({"features": in_mode(features_TC, mode)})["features"]
