"""The A-warp and the recompose: put a body clip on the controller's path (../shared/docs/SYSTEM.md, Recompose).

Axis letters: Tb body frames, T controller frames, J joints (30). Every function takes leading batch axes
[...]; they broadcast between the body and the controller inputs (one body on many paths, or many on one).

No parameters, jittable, differentiable with finite gradients everywhere (standing bodies, zero-length paths
and coincident path points included). Heading conventions come from t2mjax.geometry.angles, the 369 layout from
t2mjax.geometry.motion.
"""

from typing import NamedTuple

import jax
import jax.numpy as jnp

from t2mjax.core import numerics
from t2mjax.geometry import angles, motion

# Time term of the arc length (metres per frame): s + EPS_TIME * t is strictly increasing, so s_b is
# invertible while the body stands. Small next to a walk (~4 cm per frame), large enough to be resolved in
# float32 at tens of metres (ulp ~2e-6 m). A standing body thus "travels" EPS_TIME per frame: a standing
# controller plays a standing body at its own speed, a moving controller runs out of it quickly.
EPS_TIME = 1e-3
# Step-length floor (m): |d| is computed as sqrt(|d|^2 + f^2) - f. The raw norm has an undefined (NaN in JAX)
# gradient at d = 0; this smooth version is exactly 0 at d = 0 with gradient 0 there (the symmetric choice,
# which is what a central finite difference measures), its gradient is bounded by 1 everywhere, and it is
# within f of |d| (1e-6 m per frame, below float32 position noise at metres).
STEP_FLOOR = 1e-6
# Below this norm an interpolated (cos, sin) heading has no direction (opposite headings averaged).
_HEADING_FLOOR = 1e-12


def _check_frames(name, array, trailing, min_frames=2):
    """array has shape [..., T, *trailing] with T >= min_frames."""
    array = jnp.asarray(array)
    if array.ndim < 1 + len(trailing) or tuple(array.shape[array.ndim - len(trailing):]) != tuple(trailing):
        wanted = ", ".join(["...", "T"] + [str(n) for n in trailing])
        raise ValueError(f"{name}: expected shape [{wanted}], got {array.shape}")
    frames = array.shape[array.ndim - len(trailing) - 1]
    if frames < min_frames:
        raise ValueError(f"{name}: need at least {min_frames} frames, got shape {array.shape}")
    return array


def step_lengths(points):
    """Ground step lengths [..., T-1] of a path [..., T, 2], with the smooth floor of STEP_FLOOR."""
    steps = jnp.diff(points, axis=-2)
    return numerics.smooth_norm(steps, STEP_FLOOR) - STEP_FLOOR


def arc_length(points, eps_time=EPS_TIME):
    """Cumulative arc length plus time term s [..., T] of a ground path [..., T, 2]: s[0] = 0, strictly increasing."""
    points = _check_frames("points", points, (2,), min_frames=1)
    if not eps_time > 0:
        raise ValueError(f"eps_time: must be > 0 so that the arc length is strictly increasing, got {eps_time}")
    travelled = jnp.cumsum(step_lengths(points), axis=-1)
    travelled = jnp.concatenate([jnp.zeros_like(travelled[..., :1]), travelled], axis=-1)
    return travelled + eps_time * jnp.arange(points.shape[-2], dtype=travelled.dtype)


def a_warp(s_body, s_ctrl):
    """Body time tau [..., T] = s_b^-1(s_c(t)), piecewise linear between body frames, in [0, Tb - 1].

    s_body [..., Tb] must be strictly increasing (arc_length). Controller distances beyond the body's travel
    clamp to its last frame. The bracketing frames come from searchsorted (no gradient, integers); the
    gradient flows through the interpolation weight, so d tau / d s_c = 1 / (s_b[i+1] - s_b[i]), finite.
    """
    s_body = _check_frames("s_body", s_body, ())
    s_ctrl = _check_frames("s_ctrl", s_ctrl, (), min_frames=1)
    body_frames, ctrl_frames = s_body.shape[-1], s_ctrl.shape[-1]
    lead = jnp.broadcast_shapes(s_body.shape[:-1], s_ctrl.shape[:-1])
    s_body = jnp.broadcast_to(s_body, lead + (body_frames,))
    s_ctrl = jnp.broadcast_to(s_ctrl, lead + (ctrl_frames,))
    search = jax.vmap(lambda knots, queries: jnp.searchsorted(knots, queries, side="right"))
    upper = search(jax.lax.stop_gradient(s_body).reshape(-1, body_frames),
                   jax.lax.stop_gradient(s_ctrl).reshape(-1, ctrl_frames)).reshape(lead + (ctrl_frames,))
    # side="right" puts a query equal to knot k at lower = k, weight 0: frames on knots come back exactly.
    upper = jnp.clip(upper, 1, body_frames - 1)
    lower = upper - 1
    s_lower = jnp.take_along_axis(s_body, lower, axis=-1)
    s_upper = jnp.take_along_axis(s_body, upper, axis=-1)
    weight = jnp.clip((s_ctrl - s_lower) / (s_upper - s_lower), 0.0, 1.0)
    return lower.astype(s_ctrl.dtype) + weight


def _safe_unit(vectors, floor):
    """vectors / |vectors|, and (1, 0) where the norm is below `floor` (keeps atan2 and its gradient finite)."""
    squared = jnp.sum(vectors * vectors, axis=-1, keepdims=True)
    degenerate = squared < floor * floor
    fallback = jnp.zeros_like(vectors).at[..., 0].set(1.0)
    safe = jnp.where(degenerate, fallback, vectors)
    return safe / jnp.sqrt(jnp.where(degenerate, 1.0, squared))


def _resample_parts(features, tau):
    """resample() before packing: (root, (cos, sin) heading, local positions, rotation matrices, velocities,
    contacts), so that place() turns the matrices without a rot6d round trip."""
    features = _check_frames("features", features, (motion.NUM_FEATURES,))
    tau = _check_frames("tau", tau, (), min_frames=1)
    body_frames = features.shape[-2]
    lead = jnp.broadcast_shapes(features.shape[:-2], tau.shape[:-1])
    features = jnp.broadcast_to(features, lead + features.shape[-2:])
    tau = jnp.clip(jnp.broadcast_to(tau, lead + tau.shape[-1:]), 0.0, body_frames - 1.0)
    lower = jnp.clip(jnp.floor(jax.lax.stop_gradient(tau)), 0, body_frames - 2).astype(jnp.int32)
    frac = (tau - lower)[..., None]
    before = jnp.take_along_axis(features, lower[..., None], axis=-2)
    after = jnp.take_along_axis(features, lower[..., None] + 1, axis=-2)
    # (1 - w) a + w b, not a + w (b - a): exact at w = 0 and w = 1, so frames on knots come back unchanged.
    mixed = (1.0 - frac) * before + frac * after
    return (
        motion.root(mixed),
        _safe_unit(mixed[..., motion.HEADING], _HEADING_FLOOR),
        motion.local_positions(mixed),
        motion.global_rotations(mixed),  # re-orthonormalised by the 6D -> matrix map
        motion.velocities(mixed),
        (motion.contacts(mixed) > 0.5).astype(mixed.dtype),
    )


def resample(features, tau):
    """Body features [..., Tb, 369] at fractional frames tau [..., T] -> [..., T, 369].

    Linear between the two bracketing frames for the root, local positions, velocities and rot6d (then
    re-orthonormalised through the 3x3 matrix); the heading is the interpolated (cos, sin) renormalised;
    contacts are interpolated, then thresholded at 0.5. tau is clamped to [0, Tb - 1].
    """
    root_xyz, heading, local, rotations, velocities, contacts = _resample_parts(features, tau)
    theta = angles.theta_from_cos_sin(heading)
    return motion.assemble(root_xyz, theta, local, rotations, velocities, contacts)


def valid_length(s_body, s_ctrl):
    """Number of controller frames [...] whose distance s_c does not exceed the body's total travel (>= 1)."""
    return jnp.sum(s_ctrl <= s_body[..., -1:], axis=-1)


def padded_valid_length(s_body_BF, s_ctrl_BT, frames_B, T_B):
    """valid_length on padded rows [B]: measured against the body's real last frame frames_B - 1 (not its held
    tail) and counting only frames before the row's own T (later ones are the bucket's padding); >= 1."""
    s_end_B1 = jnp.take_along_axis(s_body_BF, frames_B[:, None] - 1, axis=1)
    in_clip_BT = jnp.arange(s_ctrl_BT.shape[1])[None, :] < T_B[:, None]
    return jnp.maximum(jnp.sum((s_ctrl_BT <= s_end_B1) & in_clip_BT, axis=1), 1).astype(jnp.int32)


class RowPlacement(NamedTuple):
    features: jax.Array  # [B, T, 369], frames from valid_len on held
    valid_len: jax.Array  # [B] int32
    tau: jax.Array  # [B, T] body time of every frame (not held)
    s_body: jax.Array  # [B, F] the body's arc length
    s_ctrl: jax.Array  # [B, T] the controller's arc length (shifted to start at the body's s at start_tau)


def _arc_length_at(s_BF, frame_B):
    """s [B, F] read at fractional frames [B] (linear between frames; exact on a frame)."""
    lower_B = jnp.clip(jnp.floor(frame_B), 0, s_BF.shape[1] - 2).astype(jnp.int32)
    frac_B = frame_B - lower_B
    below = jnp.take_along_axis(s_BF, lower_B[:, None], axis=1)[:, 0]
    above = jnp.take_along_axis(s_BF, lower_B[:, None] + 1, axis=1)[:, 0]
    return (1.0 - frac_B) * below + frac_B * above


def recompose_rows(body_BF_, frames_B, P_BT2, head_BT, delta_BT, T_B, fps, face_sign=angles.FACE_SIGN,
                   start_tau_B=None):
    """recompose's steps on padded rows, the one assembly the engine's passes, streaming and the evaluated systems
    share: each row's body has frames_B real frames and its path T_B; with start_tau_B the recompose starts at
    that body frame (the controller's arc length shifted by the body's there), so that tau[0] = start_tau."""
    s_body_BF = arc_length(motion.root(body_BF_)[..., (0, 2)])
    s_ctrl_BT = arc_length(P_BT2)
    if start_tau_B is not None:
        s_ctrl_BT = s_ctrl_BT + _arc_length_at(s_body_BF, start_tau_B)[:, None]
    tau_BT = a_warp(s_body_BF, s_ctrl_BT)
    target_BT = angles.theta_target(head_BT, delta_BT, face_sign)
    valid_B = padded_valid_length(s_body_BF, s_ctrl_BT, frames_B, T_B)
    features_BT_ = place(body_BF_, tau_BT, P_BT2, target_BT, valid_B, fps)
    return RowPlacement(features_BT_, valid_B, tau_BT, s_body_BF, s_ctrl_BT)


def place(body369, tau, P, theta_target, valid_len, fps=30.0):
    """Body frames at body times tau, rooted on P and turned to theta_target; frames >= valid_len held.

    body369 [..., Tb, 369], tau [..., T], P [..., T, 2], theta_target [..., T] (369 heading), valid_len [...].
    recompose() is a_warp + place; calling place with another tau (e.g. tau = t) gives the unwarped placement.
    """
    body_root, body_heading, body_local, body_rotations, _, contacts = _resample_parts(body369, tau)
    dtype = body_root.dtype
    lead, num_frames = body_root.shape[:-2], body_root.shape[-2]
    P = jnp.broadcast_to(jnp.asarray(P, dtype), lead + P.shape[-2:])
    theta_target = jnp.broadcast_to(jnp.asarray(theta_target, dtype), lead + theta_target.shape[-1:])
    valid_len = jnp.broadcast_to(jnp.asarray(valid_len), lead)

    # Yaw about the root: local positions are relative to the root's ground point, so rotating them (and the
    # global rotations) turns the body in place; the heading becomes theta_body + yaw = theta_target.
    body_theta = angles.theta_from_cos_sin(body_heading)
    yaw = motion.yaw_matrix(theta_target - body_theta)
    local = jnp.einsum("...ij,...kj->...ki", yaw, body_local)
    rotations = jnp.einsum("...ij,...kjl->...kil", yaw, body_rotations)
    root_xyz = jnp.stack([P[..., 0], body_root[..., 1], P[..., 1]], axis=-1)
    ground = root_xyz * jnp.array([1.0, 0.0, 1.0], dtype)
    joints = local + ground[..., None, :]

    # Velocities are recomputed from the new joints (the yawed body velocities would ignore the new path).
    # The valid part is a clip of its own: its last frame copies the previous velocity; one frame stands still.
    forward = motion.joint_velocities(joints, fps)
    frame_index = jnp.arange(num_frames)
    last_step = jnp.clip(valid_len - 2, 0, num_frames - 1)[..., None, None, None]
    copied = jnp.take_along_axis(forward, last_step, axis=-3)
    new_velocities = jnp.where((frame_index < valid_len[..., None] - 1)[..., None, None], forward, copied)
    new_velocities = jnp.where((valid_len >= 2)[..., None, None, None], new_velocities, 0.0)

    out = motion.assemble(root_xyz, theta_target, local, rotations, new_velocities, contacts)
    # Invalid frames (the body has no travel left for them) hold the last valid frame, velocities included.
    last_valid = jnp.take_along_axis(out, (valid_len - 1)[..., None, None], axis=-2)
    return jnp.where((frame_index < valid_len[..., None])[..., None], out, last_valid)


def recompose(body369, P, head, delta, face_sign=angles.FACE_SIGN, eps_time=EPS_TIME, fps=30.0):
    """A-warp the body by arc length onto P and face it by the head-facing rule (SYSTEM.md, Recompose).

    body369 [..., Tb, 369] (absolute root layout), P [..., T, 2] the controller's root path (x, z), head [..., T]
    its integrated travel heading and delta [..., T] its yaw offset (psi convention, t2mjax.geometry.angles).
    Returns (out369 [..., T, 369], valid_len [...]):
    - root x, z = P[t]; root y, limbs (local positions and rotations, yawed) and contacts from the body at
      tau(t) = s_b^-1(s_c(t)); heading = theta_target = (pi/2 - head) + face_sign * delta; velocities
      recomputed from the new joints.
    - valid_len: frames whose s_c(t) is within the body's total travel (a prefix, always >= 1). Frames from
      valid_len on are copies of frame valid_len - 1 (the clip holds its last valid pose, in place).
    """
    body369 = _check_frames("body369", body369, (motion.NUM_FEATURES,))
    P = _check_frames("P", P, (2,))
    control_shape = P.shape[:-1]
    for name, value in (("head", head), ("delta", delta)):
        value = jnp.asarray(value)
        if value.shape[-1:] != control_shape[-1:]:
            raise ValueError(f"{name}: expected shape [..., T] with T = {control_shape[-1]} (from P), got {value.shape}")
    s_body = arc_length(motion.root(body369)[..., (0, 2)], eps_time)
    s_ctrl = arc_length(P, eps_time)
    tau = a_warp(s_body, s_ctrl)
    valid_len = valid_length(s_body, s_ctrl)
    target = angles.theta_target(jnp.asarray(head), jnp.asarray(delta), face_sign)
    lead = jnp.broadcast_shapes(body369.shape[:-2], P.shape[:-2], target.shape[:-1])
    target = jnp.broadcast_to(target, lead + target.shape[-1:])
    out = place(body369, tau, P, target, valid_len, fps)
    return out, jnp.broadcast_to(valid_len, lead)
