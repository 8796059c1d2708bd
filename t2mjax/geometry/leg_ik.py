"""Analytic two-bone leg IK (hip-knee-ankle), then the toe, as rotation deltas on the leg's global rotations.

Axis letters: none beyond [..., 3] points and [..., 3, 3] rotations; every function is per frame and
broadcasts over leading axes (frames, clips, legs).

The solve keeps the clip's own bone vectors: it returns world-space rotation deltas G (R_global <- G @ R_global)
for the thigh, the shin and the foot, and the new positions are the old bone vectors turned by the same deltas
(knee = hip + G_thigh (knee - hip), ...), so bone lengths never change and positions stay exactly as
consistent with the rotations as they were. Both leg deltas map the old bend-plane normal onto the new one,
so the knee's local rotation changes only about its hinge axis. Everything is differentiable with finite
gradients (safe norms, clamped square roots); a target at the current ankle gives the identity (to ~1 um,
the bend hint's tilt).
"""

import jax.numpy as jnp

from t2mjax.core import numerics

# Distances (m). A leg never straightens past its length minus REACH_MARGIN (the knee keeps ~2 cm of bend),
# unless the clip's own leg already does.
REACH_MARGIN = 1e-3
# Weight (m^2) of the hint in the bend-plane normal: it decides only when the leg is straight to ~3e-6 rad
# (25x float32 position noise); elsewhere it tilts the hinge by about BEND_HINT_WEIGHT / |thigh x hip-ankle|.
BEND_HINT_WEIGHT = 1e-6
_NORM_FLOOR = 1e-12


def norm(vectors):
    """|v| [...] over the last axis, with a tiny floor so that its gradient is finite at 0."""
    return numerics.smooth_norm(vectors, _NORM_FLOOR)


def unit(vectors):
    """v / |v| over the last axis (finite at 0)."""
    return vectors / norm(vectors)[..., None]


def _dot(a, b):
    return jnp.sum(a * b, axis=-1)


def orthonormal_frame(direction, normal):
    """Rotation [..., 3, 3] with columns (x, y, z): x along `direction`, z along `normal` made orthogonal to x."""
    x = unit(direction)
    z = unit(normal - _dot(normal, x)[..., None] * x)
    y = jnp.cross(z, x)
    return jnp.stack([x, y, z], axis=-1)


def _frame_change(old_direction, old_normal, new_direction, new_normal):
    """The rotation taking the frame of (old_direction, old_normal) onto that of (new_direction, new_normal)."""
    new = orthonormal_frame(new_direction, new_normal)
    old = orthonormal_frame(old_direction, old_normal)
    return jnp.einsum("...ij,...kj->...ik", new, old)


def aim_rotation(from_direction, to_direction):
    """Smallest rotation [..., 3, 3] turning from_direction onto to_direction (Rodrigues, without angles)."""
    u, v = unit(from_direction), unit(to_direction)
    w = jnp.cross(u, v)
    cosine = _dot(u, v)
    zero = jnp.zeros_like(cosine)
    skew = jnp.stack([
        jnp.stack([zero, -w[..., 2], w[..., 1]], -1),
        jnp.stack([w[..., 2], zero, -w[..., 0]], -1),
        jnp.stack([-w[..., 1], w[..., 0], zero], -1),
    ], -2)
    identity = jnp.broadcast_to(jnp.eye(3, dtype=u.dtype), skew.shape)
    # Opposite directions have no unique answer; the floor keeps the formula finite (never met by a foot).
    return identity + skew + (skew @ skew) / jnp.maximum(1.0 + cosine, 1e-6)[..., None, None]


def leg_reach(hip, knee, ankle):
    """Largest hip-to-ankle distance [...] the solve will use: the leg length minus REACH_MARGIN, or the
    clip's own hip-ankle distance where that is longer."""
    length = norm(knee - hip) + norm(ankle - knee)
    return jnp.maximum(length - REACH_MARGIN, norm(ankle - hip))


def drop_to_reach(hip, ankle_target, reach):
    """Pelvis drop (m, >= 0) [...] that brings ankle_target [..., 3] within `reach` of the hip lowered along -Y.

    Solves |target - (hip - drop Y)| = reach for the smaller root. Where the target is within reach the drop
    is 0; where no drop can reach it (horizontally too far, or above the hip) the result is the drop that
    brings the hip down to the target's height, which the caller caps.
    """
    offset = ankle_target - hip
    horizontal_sq = offset[..., 0] ** 2 + offset[..., 2] ** 2
    room = jnp.maximum(reach * reach - horizontal_sq, 0.0)
    drop = -offset[..., 1] - jnp.sqrt(room + _NORM_FLOOR)
    beyond = norm(offset) > reach
    return jnp.where(beyond, jnp.maximum(drop, 0.0), 0.0)


def two_bone(hip, knee, ankle, target, bend_hint):
    """Turn the thigh and shin so that the ankle reaches `target` (or the nearest reachable point on the way).

    hip, knee, ankle, target, bend_hint [..., 3]; bend_hint is the direction the knee's hinge axis points
    when the leg is straight (the character's left: the knee bends forward). The knee stays in the leg's
    current bend plane, turned with the leg. Returns (thigh_delta, shin_delta [..., 3, 3], shortfall [...]),
    shortfall = how far (m) the target lies beyond the leg's reach.
    """
    thigh, shin = knee - hip, ankle - knee
    thigh_length, shin_length = norm(thigh), norm(shin)
    normal = jnp.cross(thigh, ankle - hip) + BEND_HINT_WEIGHT * bend_hint
    to_target = target - hip
    distance = norm(to_target)
    reach = leg_reach(hip, knee, ankle)
    closest = jnp.abs(thigh_length - shin_length) + REACH_MARGIN
    solved = jnp.clip(distance, closest, reach)
    along = unit(to_target)
    # Law of cosines: the knee's distance along the hip-target line and away from it.
    knee_along = (thigh_length ** 2 - shin_length ** 2 + solved ** 2) / (2.0 * solved)
    knee_away = jnp.sqrt(jnp.maximum(thigh_length ** 2 - knee_along ** 2, 0.0) + _NORM_FLOOR)
    new_normal = unit(normal - _dot(normal, along)[..., None] * along)
    new_knee = hip + knee_along[..., None] * along + knee_away[..., None] * jnp.cross(along, new_normal)
    new_ankle = hip + solved[..., None] * along
    thigh_delta = _frame_change(thigh, normal, new_knee - hip, new_normal)
    shin_delta = _frame_change(shin, normal, new_ankle - new_knee, new_normal)
    return thigh_delta, shin_delta, jnp.maximum(distance - reach, 0.0)


def solve_leg(hip, knee, ankle, toe, ankle_target, toe_target, bend_hint):
    """Two-bone IK for the ankle, then the smallest foot rotation that points the toe at its target.

    All inputs [..., 3]. Returns (positions, deltas, shortfall): positions (knee, ankle, toe) [..., 3] moved
    rigidly by the deltas from the unchanged hip, deltas (thigh, shin, foot) [..., 3, 3] to left-multiply the
    global rotations of the hip, knee and ankle joints (and the toe joint, which turns with the foot), and
    the ankle target's shortfall beyond reach (m) [...].
    """
    thigh_delta, shin_delta, shortfall = two_bone(hip, knee, ankle, ankle_target, bend_hint)
    new_knee = hip + jnp.einsum("...ij,...j->...i", thigh_delta, knee - hip)
    new_ankle = new_knee + jnp.einsum("...ij,...j->...i", shin_delta, ankle - knee)
    foot_delta = aim_rotation(toe - ankle, toe_target - new_ankle)
    new_toe = new_ankle + jnp.einsum("...ij,...j->...i", foot_delta, toe - ankle)
    return (new_knee, new_ankle, new_toe), (thigh_delta, shin_delta, foot_delta), shortfall
