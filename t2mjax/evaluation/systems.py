"""The evaluated systems on padded bucket arrays: each turns a case's clip window into the motion it scores.

Axis letters: B rows, F frames (bucket; each row's own T <= F), K waypoints, C caption feature width.

- gt: the window itself (in the case's frame);
- recompose-gt: the window's body recomposed (A-warp + head-facing rule) onto its own path and facing: the
  recompose's ceiling;
- controller: the controller's rollout through the case's targets, with the window's body recomposed onto it;
- naive: the same path and facing with the body placed frame by frame (tau = t, no A-warp);
- engine: the whole pipeline (t2mjax.runtime.engine), run by the runner, not here.
Frames from a row's valid length on hold its last valid frame (warp.place's rule), as the engine's clips do.
Pure and jittable: the runner jits `outputs` with the system name, the controller config and fps static.
"""

from typing import NamedTuple

import jax
import jax.numpy as jnp

from t2mjax.geometry import angles, motion
from t2mjax import warp
from t2mjax import controller as ctrl

SYSTEMS = ("gt", "recompose-gt", "controller", "naive", "engine")
ARRAY_SYSTEMS = SYSTEMS[:4]
NEEDS_CONTROLLER = ("controller", "naive")


class Output(NamedTuple):
    features: jax.Array  # [B, F, 369]
    valid_len: jax.Array  # [B] int32: frames before the body ran out of travel (<= T)
    gt_heading: jax.Array  # [B, F] the window's own 369 heading (the target of the heading error)
    gt_path: jax.Array  # [B, F, 2] the window's own smoothed root (x, z) (the reference of the path error)


def in_case_frame(body_BF, canonical_B):
    """The window turned and shifted into its case's frame: canonical rows as motion.canonicalize puts them."""
    canonical_BF, _, _ = motion.canonicalize(body_BF)
    return jnp.where(canonical_B[:, None, None], canonical_BF, body_BF)


def own_path(body_BF):
    """(P [B, F, 2], head [B, F], delta [B, F]) of the body's own smoothed root and facing (psi convention)."""
    P_BF2 = motion.root(body_BF)[..., (0, 2)]
    head_BF = angles.travel_heading(P_BF2)
    return P_BF2, head_BF, angles.facing_delta(motion.heading_angle(body_BF), head_BF)


def controller_path(variables, cfg, caption_BC, waypoints_BK3, mask_BK, frames_B, num_steps):
    """The controller's (P, head, delta), one rollout per row so that each row stops at its own T; the scan
    stops at the chunk's longest T."""
    stop = jnp.max(frames_B)

    def one(caption_C, waypoints_K3, mask_K, T):
        out = ctrl.rollout(variables, cfg, caption_C[None], waypoints_K3[None], mask_K[None], T,
                           num_steps=num_steps, stop=stop)
        return out.P[0], out.head[0], out.delta[0]

    return jax.vmap(one)(caption_BC, waypoints_BK3, mask_BK, frames_B)


def recompose_on(body_BF, frames_B, P_BF2, head_BF, delta_BF, fps):
    """warp.recompose's steps on padded rows (warp.recompose_rows, T = the case's frames): the valid length is
    measured against the body's real last frame (frames_B - 1), not its held tail. Returns (features, valid_len)."""
    placed = warp.recompose_rows(body_BF, frames_B, P_BF2, head_BF, delta_BF, frames_B, fps)
    return placed.features, placed.valid_len


def unwarped_on(body_BF, frames_B, P_BF2, head_BF, delta_BF, fps):
    """The body placed on the path frame by frame (tau = t): root replaced, no time warp."""
    frame_BF = jnp.arange(body_BF.shape[1], dtype=body_BF.dtype)[None, :]
    tau_BF = jnp.minimum(frame_BF, (frames_B[:, None] - 1).astype(body_BF.dtype))
    target_BF = angles.theta_target(head_BF, delta_BF)
    return warp.place(body_BF, tau_BF, P_BF2, target_BF, frames_B, fps), frames_B


def outputs(name, body_BF, frames_B, canonical_B, waypoints_BK3, mask_BK, caption_BC=None, variables=None, cfg=None,
            fps=30.0):
    """Output of system `name` (one of ARRAY_SYSTEMS) for padded rows; caption_BC, variables and cfg are the
    controller's (only controller and naive use them)."""
    body_BF = in_case_frame(body_BF, canonical_B)
    gt_heading_BF = motion.heading_angle(body_BF)
    gt_path_BF2 = motion.root(body_BF)[..., (0, 2)]
    if name == "gt":
        return Output(body_BF, frames_B, gt_heading_BF, gt_path_BF2)
    if name == "recompose-gt":
        features, valid = recompose_on(body_BF, frames_B, *own_path(body_BF), fps)
        return Output(features, valid, gt_heading_BF, gt_path_BF2)
    if name not in NEEDS_CONTROLLER:
        raise ValueError(f"system: {name!r} is not one of {list(ARRAY_SYSTEMS)}")
    paths = controller_path(variables, cfg, caption_BC, waypoints_BK3, mask_BK, frames_B, body_BF.shape[1])
    place = recompose_on if name == "controller" else unwarped_on
    features, valid = place(body_BF, frames_B, *paths, fps)
    return Output(features, valid, gt_heading_BF, gt_path_BF2)
