"""Body-aware controller losses: a real body recomposed onto the rollout (t2mjax.warp), gradients through the A-warp.

Axis letters: B batch, T frames (the window; the body has T frames too), J joints.

With the body's arc length s_b and the rollout's s_c (warp.arc_length), the A-warp gives body time
tau = s_b^-1(s_c(t)); over the frames whose s_c is within the body's travel (valid_len):
- warp_rate: mean (dtau/dt - 1)^2, the body's cadence distorted by a path too fast or too slow for it;
- body_skate: Kimodo's foot skate (m/s, predicted contacts) of the recomposed joints (warp.recompose);
- facing_gap: mean Huber |wrap(delta - d_b(tau))| where d_b is the body's own facing offset (facing - travel,
  interpolated on the circle at tau) on frames where the body moves: head + delta against head + d_b.
"""

import jax
import jax.numpy as jnp

from t2mjax.geometry import angles, metrics, motion
from t2mjax import warp
from t2mjax.core.numerics import masked_mean

HUBER_ANGLE = 0.1  # rad


def _huber(x, width):
    ax = jnp.abs(x)
    return jnp.where(ax < width, 0.5 * ax * ax / width, ax - 0.5 * width)


def at_body_time(values_BT, tau_BT):
    """values [B, T] (any leading axes) linearly interpolated at fractional frames tau [B, T]."""
    lower = jnp.clip(jnp.floor(jax.lax.stop_gradient(tau_BT)).astype(jnp.int32), 0, values_BT.shape[-1] - 2)
    frac = tau_BT - lower
    below = jnp.take_along_axis(values_BT, lower, axis=-1)
    above = jnp.take_along_axis(values_BT, lower + 1, axis=-1)
    return (1 - frac) * below + frac * above


def angle_at_body_time(angle_BT, tau_BT):
    """An angle [B, T] interpolated on the circle at tau (its (cos, sin) interpolated, then atan2)."""
    c, s = at_body_time(jnp.cos(angle_BT), tau_BT), at_body_time(jnp.sin(angle_BT), tau_BT)
    # A (0, 0) average has no direction; nudge it so atan2 keeps a finite gradient.
    return jnp.arctan2(s, jnp.where(c * c + s * s < 1e-12, 1e-6, c))


def body_terms(P_BT2, head_BT, delta_BT, body_BT369, fps, moving_speed):
    """{"warp_rate", "body_skate", "facing_gap"} scalars for the rollout (P, head, delta) and bodies."""
    body_P = motion.root(body_BT369)[..., (0, 2)]
    s_body, s_ctrl = warp.arc_length(body_P), warp.arc_length(P_BT2)
    tau_BT = warp.a_warp(s_body, s_ctrl)
    valid_B = warp.valid_length(s_body, s_ctrl)
    frames = jnp.arange(P_BT2.shape[1])[None, :]
    valid_BT = frames < valid_B[:, None]
    terms = {}
    rate = jnp.diff(tau_BT, axis=1)
    terms["warp_rate"] = masked_mean((rate - 1.0) ** 2, valid_BT[:, 1:])

    recomposed, valid_len = warp.recompose(body_BT369, P_BT2, head_BT, delta_BT, fps=fps)
    terms["body_skate"] = jnp.mean(metrics.foot_skate(motion.features_to_joints(recomposed),
                                                      motion.contacts(recomposed), fps, valid_len=valid_len))

    body_head = angles.travel_heading(body_P)
    body_delta = angles.facing_delta(motion.heading_angle(body_BT369), body_head)
    speed = jnp.linalg.norm(jnp.diff(body_P, axis=1), axis=-1) * fps
    speed = jnp.concatenate([speed, speed[:, -1:]], axis=1)
    moving = jax.lax.stop_gradient(at_body_time(speed, tau_BT)) > moving_speed
    gap = angles.wrap_angle(delta_BT - angle_at_body_time(body_delta, tau_BT))
    terms["facing_gap"] = masked_mean(_huber(gap, HUBER_ANGLE), moving & valid_BT)
    return terms
