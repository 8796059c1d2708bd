"""Skating clips for the foot-contact cleanup: the shared clips recomposed onto paths their bodies did not walk.

Each clip goes onto its own root path scaled about its start (1.5x and 2x: curves the body did not walk), with
the A-warp, facing its travel by the head-facing rule. "follow": the facing offset delta is the body's own
(facing - travel) at the body frame being shown (tau), so only the path's shape differs; "fixed": delta is the
body's offset at the controller frame t instead, a facing offset that does not follow the body frame shown
(issue 21). Used by tests/test_cleanup.py and bench/cleanup.py.
"""

import jax
import jax.numpy as jnp
import numpy as np

from t2mjax.geometry import angles, motion, skeleton
from t2mjax import warp

FACTORS = (1.5, 2.0)
FACINGS = ("follow", "fixed")


def load_clips(examples_dir, names, frames=None):
    """Encoded 369 features [N, T, 369] (numpy) of the named shared clips, cut to their first `frames` frames
    (all clips must then have the same length; default: one clip, its full length)."""
    joints, rotations = [], []
    for name in names:
        data = np.load(examples_dir / name / "motion.npz")
        joints.append(data["posed_joints"][:frames])
        rotations.append(data["global_rot_mats"][:frames])
    return np.asarray(motion.encode_features(np.stack(joints), np.stack(rotations)))


def _interpolate_on_circle(angle, tau):
    """angle [T] (radians) read at fractional frames tau [T'], interpolated as unit vectors."""
    unit = jnp.stack([jnp.cos(angle), jnp.sin(angle)], -1)
    lower = jnp.clip(jnp.floor(tau).astype(jnp.int32), 0, angle.shape[-1] - 2)
    frac = (tau - lower)[..., None]
    mixed = (1 - frac) * unit[lower] + frac * unit[lower + 1]
    return jnp.arctan2(mixed[..., 1], mixed[..., 0])


def scaled_path_controls(features, factor, facing):
    """(path [T, 2], head [T], delta [T]) putting one clip [T, 369] on its own path scaled by `factor`."""
    if facing not in FACINGS:
        raise ValueError(f"facing: must be one of {FACINGS}, got {facing!r}")
    features = jnp.asarray(features)
    path = motion.root(features)[:, (0, 2)]
    body_head = angles.travel_heading(path)
    body_delta = angles.facing_delta(motion.heading_angle(features), body_head)
    long_path = path[:1] + factor * (path - path[:1])
    head = angles.travel_heading(long_path)
    if facing == "fixed":
        return long_path, head, body_delta
    tau = warp.a_warp(warp.arc_length(path), warp.arc_length(long_path))
    return long_path, head, _interpolate_on_circle(body_delta, tau)


_recompose = jax.jit(warp.recompose)


def skating_cases(clips):
    """Every clip [N, T, 369] on every (factor, facing): (features [M, T, 369], valid_len [M], labels) with
    M = N x len(FACTORS) x len(FACINGS) and labels (clip index, factor, facing), clip index fastest."""
    labels, controls = [], []
    for factor in FACTORS:
        for facing in FACINGS:
            for index in range(clips.shape[0]):
                labels.append((index, factor, facing))
                controls.append(scaled_path_controls(clips[index], factor, facing))
    paths, heads, deltas = (jnp.stack(parts) for parts in zip(*controls))
    bodies = jnp.asarray(clips)[jnp.array([label[0] for label in labels])]
    out, valid_len = _recompose(bodies, paths, heads, deltas)
    return np.asarray(out), np.asarray(valid_len), labels


def short_skating_clip(examples_dir, frames):
    """05_root_path's first 60 frames on its own path scaled 1.5x, facing not following the body, cut to
    `frames` (<= 40) valid frames [frames, 369]: several pinned spans, fades and a pelvis drop, small enough
    for gradient checks and eager runs."""
    body = load_clips(examples_dir, ["05_root_path"], 60)[0]
    out, valid_len = _recompose(body, *scaled_path_controls(body, 1.5, "fixed"))
    if int(valid_len) < frames:
        raise ValueError(f"frames: the recomposed clip has only {int(valid_len)} valid frames, asked for {frames}")
    return np.asarray(out[:frames])


def bone_lengths(joints):
    """|p[j] - p[parent(j)]| [..., T, J - 1] of global joints [..., T, J, 3] (numpy)."""
    parents = np.array(skeleton.PARENTS)
    return np.linalg.norm(joints[..., 1:, :] - joints[..., parents[1:], :], axis=-1)
