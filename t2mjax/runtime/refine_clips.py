"""Engine.refine's clip side: Clips -> the recompose's inputs, and the refined Clips with their report in the notes.

Axis letters: B clips (padded to the batch bucket), T frames (the frame bucket), N tokens, F body frames (4 N),
K waypoints (the waypoint bucket).

A Clip carries its body tokens, its path P, head, delta, timing tau and valid_len; the body before placement is
its tokens decoded again (vq.decode_padded's rows equal the pass's decode), put on the skeleton as every pass
does (pipeline.decode_body). The clip's tau must follow from that body and its path (the recompose's A-warp, to
TAU_TOLERANCE): a clip continued inside another (its tokens decode to other bodies around the join), or one
whose tau or path was edited, is refused with the reason, as is a clip saved before tau was stored.
"""

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

from t2mjax.core import buckets
from t2mjax.geometry import motion
from t2mjax.runtime import pipeline
from t2mjax import vq, warp
from t2mjax.runtime.refine import Placement

TAU_TOLERANCE = 1e-2  # body frames: the stored timing against the A-warp of the decoded body


def check_clips(clips, max_frames):
    """The clips' fields refine needs, each with a message naming the clip and the field."""
    clips = list(clips)
    if not clips:
        raise ValueError("clips: need at least one clip")
    for index, clip in enumerate(clips):
        name = f"clips[{index}]"
        if getattr(clip, "tau", None) is None:
            raise ValueError(f"{name}: has no tau (a clip.npz written before refine existed stores none); refine "
                             f"reruns the recompose from the body frame shown at each frame: generate it again")
        frames = len(clip.features)
        if not 1 <= frames <= max_frames:
            raise ValueError(f"{name}: {frames} frames; refine takes 1 to the bundle's max_frames = {max_frames}")
        for field in ("path", "head", "delta", "tau"):
            if len(getattr(clip, field)) != frames:
                raise ValueError(f"{name}.{field}: {len(getattr(clip, field))} frames, the clip has {frames}")
        if len(clip.tokens) == 0:
            raise ValueError(f"{name}.tokens: empty; refine decodes the body from the clip's tokens")
        if not 1 <= int(clip.valid_len) <= frames:
            raise ValueError(f"{name}.valid_len: {clip.valid_len} is not in [1, {frames}]")
    return clips


@functools.partial(jax.jit, static_argnums=0)
def _bodies(spec, weights, ids_BN, lengths_B, P_BT2, tau_BT, valid_B):
    """The decoded bodies [B, F, 369], their frames [B], and the largest gap [B] between the stored tau and the
    A-warp of the body onto P over the valid frames."""
    body_BF_, frames_B = pipeline.decode_body(spec, weights, ids_BN, lengths_B)
    s_body_BF = warp.arc_length(motion.root(body_BF_)[..., (0, 2)])
    warped_BT = warp.a_warp(s_body_BF, warp.arc_length(P_BT2))
    valid_BT = jnp.arange(P_BT2.shape[1])[None, :] < valid_B[:, None]
    gap_B = jnp.max(jnp.where(valid_BT, jnp.abs(warped_BT - tau_BT), 0.0), axis=1)
    return body_BF_, frames_B, gap_B


def _held(rows, frames, dtype=np.float32):
    """Per-clip arrays [T_i, ...] -> [B, frames, ...], each padded by repeating its last frame."""
    out = np.zeros((len(rows), frames) + np.asarray(rows[0]).shape[1:], dtype)
    for index, row in enumerate(rows):
        row = np.asarray(row, dtype)
        out[index, :len(row)] = row
        out[index, len(row):] = row[-1]
    return out


def placements(engine, clips):
    """(Placement of the padded batch, spec) for `clips`; raises ValueError for a clip refine cannot rerun."""
    clips = check_clips(clips, engine.max_frames)
    count = len(clips)
    padded = buckets.batch_bucket(count)
    rows = clips + [clips[0]] * (padded - count)
    frames = buckets.frame_bucket(max(len(clip.features) for clip in rows), engine.max_frames)
    spec = engine.spec(frames)
    ids, lengths = vq.pad_token_rows([np.asarray(clip.tokens, np.int32) for clip in rows])
    P = _held([clip.path for clip in rows], frames)
    tau = _held([clip.tau for clip in rows], frames)
    valid = np.array([int(clip.valid_len) for clip in rows], np.int32)
    body, body_frames, gap = _bodies(spec, engine.weights, ids, lengths, P, tau, valid)
    for index, clip_gap in enumerate(np.asarray(gap)[:count]):
        if not clip_gap <= TAU_TOLERANCE:
            raise ValueError(f"clips[{index}].tau: differs by {clip_gap:.3g} body frames from the A-warp of its "
                             f"tokens' body onto its path (at most {TAU_TOLERANCE}): a clip continued inside another "
                             f"(continue_clip) or edited cannot be refined; refine the clips Engine.generate returns")
    bucket = buckets.waypoint_bucket(max(len(np.asarray(clip.waypoints).reshape(-1, 3)) for clip in rows),
                                     engine.max_waypoints)
    waypoints = np.zeros((padded, bucket, 3), np.float32)
    mask = np.zeros((padded, bucket), bool)
    for index, clip in enumerate(rows):
        real = np.asarray(clip.waypoints, np.float32).reshape(-1, 3)
        waypoints[index, :len(real)], mask[index, :len(real)] = real, True
    placement = Placement(body=body, body_end=(np.asarray(body_frames) - 1).astype(np.float32), P=P,
                          head=_held([clip.head for clip in rows], frames),
                          delta=_held([clip.delta for clip in rows], frames), tau=tau, valid_len=valid,
                          waypoints=waypoints, mask=mask)
    return jax.tree_util.tree_map(jnp.asarray, placement)


def report_lines(objectives, before, after, best_step, steps):
    """One clip's report for its notes: a summary line, then every objective before -> after."""
    weights = np.array([objective.weight for objective in objectives])
    lines = [f"refine: {steps} steps, kept step {int(best_step)}; weighted loss "
             f"{float(weights @ before):.4g} -> {float(weights @ after):.4g}"]
    lines += [f"refine {objective.name}: {float(b):.4g} -> {float(a):.4g} {objective.unit}".rstrip()
              for objective, b, a in zip(objectives, before, after)]
    return tuple(lines)


def refined_clips(clips, result, objectives, steps, features, joints, extra_notes):
    """The refined Clips: features, joints, path, delta and tau replaced; the report added to the notes."""
    host = jax.device_get(result)
    features, joints = np.asarray(features), np.asarray(joints)
    out = []
    for index, clip in enumerate(clips):
        frames = len(clip.features)
        notes = tuple(clip.notes) + report_lines(objectives, host.before[:, index], host.after[:, index],
                                                 host.best_step[index], steps) + tuple(extra_notes[index])
        out.append(dataclasses.replace(
            clip, features=features[index, :frames].astype(np.float32), joints=joints[index, :frames].astype(np.float32),
            path=host.refined.P[index, :frames].astype(np.float32),
            delta=host.refined.delta[index, :frames].astype(np.float32),
            tau=host.refined.tau[index, :frames].astype(np.float32), notes=notes))
    return out
