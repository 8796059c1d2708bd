"""Normalisation stats from a dataset, in the published bones_stats layout (Mean, Std, ActiveDims, ConstFill).

Axis letters: T frames, C feature width.
Moments are accumulated clip by clip in float64 (Chan et al.'s pairwise update). Active dims, a choice the
published files do not document: every dim but 59, which are the dims that do not vary and then the
quietest joint velocities (smallest std). The velocities are forward differences of the positions and the
recompose recomputes them from the placed joints, so a constant there (ConstFill, the mean) loses nothing the
output reads. docs/DATA.md says more.
"""

import numpy as np

from t2mjax.geometry import motion

NUM_ACTIVE = 310
REQUIRED_ACTIVE = (0, 2)  # root x, z: detect_root_mode reads their Std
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
    """Ascending indices into 369 of the num_active active dims. Inactive first: the dims that do not vary
    (std <= MIN_STD: their ConstFill is exact), then the joint velocities with the smallest std (ties: lower
    index) until 369 - num_active are inactive."""
    std = np.asarray(std, np.float64)
    frame_dims = np.arange(motion.NUM_FEATURES)
    flat = frame_dims[std <= MIN_STD]
    if flat.size > motion.NUM_FEATURES - num_active or np.isin(REQUIRED_ACTIVE, flat).any():
        raise ValueError(f"stats: only {int(np.sum(std > MIN_STD))} dims vary (std > {MIN_STD}) in this dataset; "
                         f"{num_active} active dims, root x and z among them, need std > {MIN_STD}; dims "
                         f"{flat[:10].tolist()} do not")
    velocities = np.setdiff1d(frame_dims[motion.VELOCITIES], flat)
    quietest = velocities[np.argsort(std[velocities], kind="stable")]
    inactive = np.concatenate([flat, quietest[:motion.NUM_FEATURES - num_active - flat.size]])
    if inactive.size != motion.NUM_FEATURES - num_active:
        raise ValueError(f"num_active: {num_active} needs {motion.NUM_FEATURES - num_active} inactive dims; only "
                         f"{inactive.size} are constant or joint velocities")
    return np.setdiff1d(frame_dims, inactive).astype(np.int64)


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
