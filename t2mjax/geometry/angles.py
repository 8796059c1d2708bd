"""Heading conventions: the one place where path angles and the 369 heading meet.

Axis letters: T frames. Functions take leading batch axes [..., T] (angles) or [..., T, 2] (ground paths x, z).

Two conventions live in the system (../shared/docs/SYSTEM.md, "angle conventions"):
- psi, the controller's path convention: a ground direction (dx, dz) has psi = atan2(dz, dx), so psi = 0 points
  along +X and psi = pi/2 along +Z. The controller's integrated travel heading head[t] and its yaw offset
  delta[t] = facing - travel (wrapped) are psi-convention angles.
- theta, the 369 heading (MOTION_FORMAT.md): facing direction (x, z) = (sin theta, cos theta), theta = 0 faces
  +Z. The same direction has theta = pi/2 - psi.
A facing of psi = head + delta is therefore theta = pi/2 - head - delta, i.e.
theta_target = (pi/2 - head) + face_sign * delta with face_sign = -1 (the published engine's "face_sign = -1.0,
convention, do not change"). face_sign stays a parameter so the convention is visible and testable.
"""

import jax.numpy as jnp
from jax import lax

FACE_SIGN = -1.0
# Below this step length (m per frame) a path is treated as standing still: its direction is noise.
STILL_STEP = 1e-3
# A window whose path is shorter than this (m, summed over its steps) stands in place: its body's world facing
# is whatever the capture had, and no waypoint says it, so no facing target or heading error is read off it.
MIN_TRAVEL = 0.25


def wrap_angle(angle):
    """Wrap to [-pi, pi); exact multiples of 2 pi apart map to the same value."""
    return jnp.mod(angle + jnp.pi, 2.0 * jnp.pi) - jnp.pi


def unwrap_angle(angle, axis=-1):
    """Continuous angle along `axis`: the first value, then cumulative wrapped differences (like np.unwrap)."""
    angle = jnp.asarray(angle)
    steps = wrap_angle(jnp.diff(angle, axis=axis))
    first = jnp.take(angle, jnp.array([0]), axis=axis)
    return jnp.concatenate([first, first + jnp.cumsum(steps, axis=axis)], axis=axis)


def path_angle(dx, dz):
    """psi of a ground direction (dx, dz): atan2(dz, dx)."""
    return jnp.arctan2(dz, dx)


def path_direction(psi):
    """Unit ground direction [..., 2] (x, z) = (cos psi, sin psi) of a psi-convention angle."""
    return jnp.stack([jnp.cos(psi), jnp.sin(psi)], axis=-1)


def theta_from_psi(psi):
    """The 369 heading theta of the direction psi: theta = pi/2 - psi (not wrapped)."""
    return jnp.pi / 2 - psi


def psi_from_theta(theta):
    """The path angle psi of the 369 heading theta: psi = pi/2 - theta (the map is its own inverse)."""
    return jnp.pi / 2 - theta


def theta_from_cos_sin(cos_sin):
    """The 369 heading theta [...] stored as (cos theta, sin theta) [..., 2]."""
    return jnp.arctan2(cos_sin[..., 1], cos_sin[..., 0])


def facing_direction(theta):
    """Unit ground direction [..., 2] (x, z) = (sin theta, cos theta) a 369 heading faces."""
    return jnp.stack([jnp.sin(theta), jnp.cos(theta)], axis=-1)


def theta_target(head, delta, face_sign=FACE_SIGN):
    """The 369 heading the recompose turns the body to: (pi/2 - head) + face_sign * delta (not wrapped)."""
    return theta_from_psi(head) + face_sign * delta


def facing_delta(theta, head):
    """delta = facing - travel in the psi convention, wrapped: the inverse of theta_target for face_sign = -1."""
    return wrap_angle(psi_from_theta(theta) - head)


def travel_heading(points, still_step=STILL_STEP):
    """Integrated travel heading head [..., T] (psi convention, unwrapped) of a ground path [..., T, 2].

    Frame t takes the direction of the step t -> t+1 (the last frame that of the step before it). Steps
    shorter than `still_step` carry no direction: such frames hold the heading of the last moving frame, and
    frames before the first moving one take its heading; a path that never moves has head = 0. Unwrapped so
    that it integrates like the controller's heading (a full turn ends at 2 pi, not 0).
    """
    points = jnp.asarray(points)
    if points.ndim < 2 or points.shape[-1] != 2 or points.shape[-2] < 2:
        raise ValueError(f"points: expected shape [..., T, 2] with T >= 2, got {points.shape}")
    steps = jnp.diff(points, axis=-2)
    steps = jnp.concatenate([steps, steps[..., -1:, :]], axis=-2)
    moving = jnp.sum(steps * steps, axis=-1) > still_step * still_step
    # atan2(0, 0) has a NaN gradient; still frames never use their own angle, so feed them a harmless one.
    safe_steps = jnp.where(moving[..., None], steps, jnp.array([1.0, 0.0], steps.dtype))
    raw = path_angle(safe_steps[..., 0], safe_steps[..., 1])
    frames = jnp.arange(points.shape[-2])
    last_moving = lax.cummax(jnp.where(moving, frames, -1), axis=moving.ndim - 1)
    first_moving = jnp.argmax(moving, axis=-1)[..., None]
    source = jnp.where(last_moving < 0, first_moving, last_moving)
    held = jnp.take_along_axis(raw, source, axis=-1)
    held = jnp.where(jnp.any(moving, axis=-1, keepdims=True), held, 0.0)
    return unwrap_angle(held)


def travels(points, min_travel=MIN_TRAVEL):
    """[...] bool: the ground path [..., T, 2] is at least `min_travel` long (the sum of its steps)."""
    points = jnp.asarray(points)
    steps = jnp.diff(points, axis=-2)
    return jnp.sum(jnp.sqrt(jnp.sum(steps * steps, axis=-1)), axis=-1) >= min_travel


def angle_error(a, b):
    """|a - b| on the circle, in [0, pi]."""
    return jnp.abs(wrap_angle(a - b))
