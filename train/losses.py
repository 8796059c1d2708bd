"""The controller's training losses and held-out metrics (closed loop: everything is on the rollout).

Axis letters: B batch, T frames (the scan length), K waypoints. Angles are psi = atan2(dz, dx).

Terms (SYSTEM.md, "Controller"), each weighted by TrainConfig:
- path: mean distance to the GT path, over frames up to the last waypoint's frame (after it the GT goes on
  somewhere the waypoints do not say); a free row (only its start given, train/controller_batches.py) follows
  the GT path to the window's end and has no arrival;
- waypoint: mean distance at the waypoint frames (frame 0 excluded: the rollout starts there);
- smooth: angular jerk of the facing head + delta (third difference; squared, in units of 0.01 rad);
- arrive: arrive-radius gating of the last waypoint. After its frame the rollout should stay within
  arrive_radius of it and stand still (excess distance / radius, squared speed / speed_scale); during
  the final segment, once inside the radius, it should not turn (squared turn / max_turn_rate): no orbiting;
- travel: travel-relative heading on moving frames, |head - GT travel direction| (Huber on the wrapped angle),
  and the facing head + delta against the GT facing on every frame up to the last waypoint, in windows whose GT
  path travels (t2mjax.geometry.angles.travels: a body standing in place faces where its capture had it, which no
  waypoint says, so chasing it would only teach the controller to turn on the spot);
- still: target-zero turn rate on still frames (GT speed below moving_speed), squared turn / max_turn_rate.
The GT travel direction at frame t is that of the GT step t-1 -> t (t2mjax.geometry.angles.travel_heading shifted by a
frame), because the rollout's head[t] is the direction it stepped in to reach P[t].
"""

import jax
import jax.numpy as jnp

from t2mjax.geometry import angles, metrics
from t2mjax.core.numerics import masked_mean, safe_norm

JERK_UNIT = 0.01  # rad
HUBER_ANGLE = 0.1  # rad


def _huber(x, width):
    ax = jnp.abs(x)
    return jnp.where(ax < width, 0.5 * ax * ax / width, ax - 0.5 * width)


def gt_travel(path_BT2, fps, moving_speed):
    """(travel direction [B, T] of the step into each frame, moving [B, T] bool) of a GT path."""
    travel = angles.travel_heading(path_BT2)
    travel = jnp.concatenate([travel[:, :1], travel[:, :-1]], axis=1)
    steps = jnp.diff(path_BT2, axis=1)
    speed = safe_norm(steps) * fps
    speed = jnp.concatenate([speed[:, :1], speed], axis=1)
    return travel, speed > moving_speed


def _last_two_frames(waypoints_BK3, mask_BK):
    frames = jnp.where(mask_BK, waypoints_BK3[..., 0], -1.0)
    last = jnp.max(frames, axis=-1)
    previous = jnp.max(jnp.where(frames < last[:, None], frames, -1.0), axis=-1)
    index = jnp.argmax(frames, axis=-1)
    target = jnp.take_along_axis(waypoints_BK3[..., 1:3], index[:, None, None], axis=1)[:, 0]
    return last, jnp.maximum(previous, 0.0), target


def loss_terms(out, batch, ccfg, tcfg, T):
    """{term: scalar} for a rollout `out` (controller.rollout_padded) against `batch` (path, facing, waypoints, mask)."""
    P, head, delta, speed, turn = out.P, out.head, out.delta, out.speed, out.turn
    path, facing_gt = batch["path"], batch["facing"]
    waypoints, mask = batch["waypoints"], batch["mask"]
    frames = jnp.arange(P.shape[1])[None, :]
    in_clip = frames < T
    last, previous, last_target = _last_two_frames(waypoints, mask)
    free = batch.get("free", jnp.zeros(P.shape[0], bool))
    last = jnp.where(free, T - 1, last)
    after = frames > last[:, None]
    followed = in_clip & ~after
    travel_gt, moving = gt_travel(path, ccfg.fps, tcfg.moving_speed)
    facing = head + delta

    terms = {}
    terms["path"] = masked_mean(safe_norm(P - path), followed)
    terms["waypoint"] = masked_mean(metrics.path_errors(P, waypoints), mask & (waypoints[..., 0] > 0))
    jerk = jnp.diff(angles.wrap_angle(jnp.diff(facing, axis=1)), n=2, axis=1) / JERK_UNIT
    terms["smooth"] = masked_mean(jerk * jerk, in_clip[:, 3:])
    distance_last = safe_norm(P - last_target[:, None, :])
    excess = jax.nn.relu(distance_last - tcfg.arrive_radius) / tcfg.arrive_radius
    hold = excess + (speed / ccfg.speed_scale) ** 2
    inside = (jax.lax.stop_gradient(distance_last < tcfg.arrive_radius) & (frames >= previous[:, None]) & in_clip
              & ~free[:, None])
    turn_units = turn / ccfg.max_turn_rate
    terms["arrive"] = masked_mean(hold, after & in_clip) + masked_mean(turn_units ** 2, inside)
    terms["travel"] = (masked_mean(_huber(angles.wrap_angle(head - travel_gt), HUBER_ANGLE), moving & followed)
                       + masked_mean(_huber(angles.wrap_angle(facing - facing_gt), HUBER_ANGLE),
                                     followed & angles.travels(path)[:, None]))
    terms["still"] = masked_mean(turn_units ** 2, ~moving & in_clip)
    return terms


def total_loss(terms, tcfg):
    return sum(getattr(tcfg, f"weight_{name}") * value for name, value in terms.items())


def clip_metrics(out, batch, T):
    """Per clip [B]: waypoint error (m, frames > 0), heading error (deg, facing vs GT, all frames; NaN for a window
    that stands in place, t2mjax.geometry.angles.travels), jitter (deg/frame)."""
    P, facing = out.P[:, :T], (out.head + out.delta)[:, :T]
    waypoints, mask = batch["waypoints"], batch["mask"]
    travels = angles.travels(batch["path"][:, :T])
    return {
        "waypoint_error_m": metrics.waypoint_error(P, waypoints, mask & (waypoints[..., 0] > 0)),
        "heading_error_deg": jnp.where(travels, metrics.heading_error(facing, batch["facing"][:, :T]), jnp.nan),
        "travels": travels,
        "jitter_deg_per_frame": metrics.jitter(facing),
    }
