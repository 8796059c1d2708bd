"""Resampling a BVH's local transforms to another frame rate (60 or 120 fps captures -> SOMA's 30 fps).

Axis letters: T frames, J joints.
When the source rate is an integer multiple of the target (within RATE_TOLERANCE) every n-th frame is kept, so
nothing is interpolated; otherwise each target frame interpolates its two neighbours: offsets linearly, local
rotations by slerp (the shorter arc). Target frames run from time 0 up to the last source frame's time.
"""

import numpy as np
from scipy.spatial.transform import Rotation

from t2mjax.files import bvh as bvh_io

RATE_TOLERANCE = 1e-4  # relative: Frame Time is printed with 6-7 digits (0.0333333 s reads as 30.00003 fps)


def _decimation_step(fps, target_fps):
    ratio = fps / target_fps
    step = round(ratio)
    return step if step >= 1 and abs(ratio / step - 1.0) < RATE_TOLERANCE else None


def resample_local(local_rot_mats, local_offsets, fps, target_fps):
    """(local_rot_mats [T', J, 3, 3], local_offsets [T', J, 3]) at target_fps from [T, J, ...] at fps; unchanged
    when the rates agree within RATE_TOLERANCE."""
    step = _decimation_step(fps, target_fps)
    if step is not None:
        return local_rot_mats[::step], local_offsets[::step]
    frames = len(local_rot_mats)
    count = int(np.floor((frames - 1) * target_fps / fps + 1e-9)) + 1
    position = np.minimum(np.arange(count) * fps / target_fps, frames - 1)
    before = np.minimum(np.floor(position).astype(int), frames - 1)
    after = np.minimum(before + 1, frames - 1)
    weight = position - before
    offsets = local_offsets[before] * (1 - weight)[:, None, None] + local_offsets[after] * weight[:, None, None]
    rotations = slerp(local_rot_mats[before], local_rot_mats[after], weight.reshape(count, 1))
    return rotations, offsets


def kinematics_at(parsed, target_fps):
    """(joints [T', J, 3], global_rot_mats [T', J, 3, 3]) of a parsed BVH (t2mjax.files.bvh.parse_bvh) at target_fps,
    in the file's axes and units: its local transforms resampled, then chained."""
    local, offsets = bvh_io.local_transforms(parsed)
    local, offsets = resample_local(local, offsets, 1.0 / parsed.frame_time, target_fps)
    return bvh_io.chain_transforms(local, offsets, parsed.parents)


def slerp(start, end, weight):
    """Rotations [..., 3, 3] a fraction `weight` (broadcast against [...]) along the shorter arc from start to end."""
    shape = start.shape[:-2]
    q0 = Rotation.from_matrix(start.reshape(-1, 3, 3)).as_quat().reshape(*shape, 4)
    q1 = Rotation.from_matrix(end.reshape(-1, 3, 3)).as_quat().reshape(*shape, 4)
    q1 = np.where((q0 * q1).sum(-1, keepdims=True) < 0, -q1, q1)  # q and -q are one rotation: take the short arc
    angle = np.arccos(np.clip((q0 * q1).sum(-1, keepdims=True), -1.0, 1.0))
    w = np.broadcast_to(np.asarray(weight, np.float64), shape)[..., None]
    sin = np.sin(angle)
    # Nearly equal quaternions: the linear blend is the slerp to rounding (and avoids 0 / 0).
    safe = sin > 1e-8
    a = np.where(safe, np.sin((1 - w) * angle) / np.where(safe, sin, 1.0), 1 - w)
    b = np.where(safe, np.sin(w * angle) / np.where(safe, sin, 1.0), w)
    blended = a * q0 + b * q1
    blended /= np.linalg.norm(blended, axis=-1, keepdims=True)
    return Rotation.from_quat(blended.reshape(-1, 4)).as_matrix().reshape(*shape, 3, 3)
