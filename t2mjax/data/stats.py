"""Normalisation stats from a dataset, in the published bones_stats layout (Mean, Std, ActiveDims, ConstFill).

Axis letters: T frames, C feature width.
Moments are accumulated clip by clip in float64 (Chan et al.'s pairwise update). Active dims, a choice the
published files do not document: the NUM_ACTIVE dims with the largest standard deviation (root x and z
always among them, as the root mode is read off their Std). Replacing a dim by a constant costs at best
its standard deviation (RMS, in the dim's own units), so these are the dims whose ConstFill (their mean)
loses least. docs/DATA.md says more.
"""

import numpy as np

from t2mjax import motion

NUM_ACTIVE = 310
REQUIRED_ACTIVE = (0, 2)  # root x, z: detect_root_mode reads them
MIN_STD = 1e-6  # an active dim must vary: Std is a divisor


def moments(feature_arrays):
    """(frames, mean [C], variance [C]) over all frames of the [T, C] arrays, in float64."""
    count, mean, m2 = 0, None, None
    for array in feature_arrays:
        array = np.asarray(array, np.float64)
        n, clip_mean = len(array), array.mean(axis=0)
        clip_m2 = ((array - clip_mean) ** 2).sum(axis=0)
        if mean is None:
            count, mean, m2 = n, clip_mean, clip_m2
            continue
        delta, total = clip_mean - mean, count + n
        mean = mean + delta * (n / total)
        m2 = m2 + clip_m2 + delta * delta * (count * n / total)
        count = total
    if not count:
        raise ValueError("features: no frames to compute stats from")
    return count, mean, m2 / count


def choose_active_dims(std, num_active=NUM_ACTIVE):
    """Ascending indices of the num_active dims with the largest std (ties: lower index), REQUIRED_ACTIVE in."""
    std = np.asarray(std, np.float64)
    ranked = [int(d) for d in np.argsort(-std, kind="stable")]
    chosen = list(REQUIRED_ACTIVE) + [d for d in ranked if d not in REQUIRED_ACTIVE][:num_active - len(REQUIRED_ACTIVE)]
    active = np.sort(np.array(chosen, np.int64))
    flat = active[std[active] <= MIN_STD]
    if flat.size:
        raise ValueError(f"stats: only {int(np.sum(std > MIN_STD))} dims vary (std > {MIN_STD}) in this dataset; "
                         f"{num_active} active dims need std > {MIN_STD}, dims {flat[:10].tolist()} do not")
    return active


def bones_stats(feature_arrays, num_active=NUM_ACTIVE):
    """{'Mean', 'Std' [num_active], 'ActiveDims' [num_active], 'ConstFill' [369 - num_active]} of 369-d clips."""
    frames, mean, variance = moments(feature_arrays)
    if mean.shape != (motion.NUM_FEATURES,):
        raise ValueError(f"features: bones_stats needs {motion.NUM_FEATURES}-d clips, got width {mean.shape[0]}")
    std = np.sqrt(variance)
    active = choose_active_dims(std, num_active)
    inactive = np.setdiff1d(np.arange(motion.NUM_FEATURES), active)
    out = {"Mean": mean[active].astype(np.float32), "Std": std[active].astype(np.float32),
           "ActiveDims": active, "ConstFill": mean[inactive].astype(np.float32)}
    motion.check_active_dims(out["ActiveDims"])
    return out, frames


def plain_stats(feature_arrays):
    """{'Mean', 'Std'} over every dim (e.g. 263-d clips without a tree's own Mean/Std)."""
    frames, mean, variance = moments(feature_arrays)
    std = np.sqrt(variance)
    flat = np.flatnonzero(std <= MIN_STD)
    if flat.size:
        raise ValueError(f"stats: dims {flat[:10].tolist()} do not vary (std <= {MIN_STD}); Std must be > 0")
    return {"Mean": mean.astype(np.float32), "Std": std.astype(np.float32)}, frames
