"""The engine's pure, jitted passes: caption features + waypoints -> recomposed [B, T, 369] motion.

Axis letters: B batch (padded to a bucket), T frames (the frame bucket), K waypoints (the waypoint bucket),
N body tokens (the token buffer), F body frames (4 N), C caption feature width, J joints (30).

Everything static lives in one hashable PipelineSpec (configs, ActiveDims as a tuple, root mode, buckets),
so jax.jit caches one executable per spec and input shapes: calls that differ only in caption, waypoints,
waypoint count or T inside a bucket reuse it. Params and stats are arguments, never closures.

The body-length rule (SYSTEM.md, pipeline step 3), applied per row:
1. `first_pass`: the body GPT samples exactly ceil(T_b / 4) tokens for row b (END forbidden, the sampler's
   traced per-row limit), enough to cover the row's own T, continuing past one block with the sampler's sliding
   window. The limit is traced, so every T in a frame bucket shares one compilation, and the loop runs only as
   many steps as the batch's longest row needs (a T of 200 in the 256-frame bucket samples 50 tokens, not 64,
   and so never needs the sliding window's re-prefill).
2. After decoding and recomposing, a row "needs more" when its valid length is below its T, i.e. the body's
   own travel (plus the A-warp's time term) ran out before the controller's path did.
3. `extend` (cap-and-reinfer, gpt.continue_sample on the last `keep` tokens of the row) appends
   ceil(T_b / 4) more tokens (at most `follow_tokens` = first_tokens) to each row that needs more, then decodes
   and recomposes again; the engine calls it at most FOLLOW_UP_ROUNDS (2) times, so the maximum body is 3 x
   ceil(T_b / 4) tokens. All rounds
   use one token buffer of max_tokens, so they share one compilation. A row that is covered is never changed
   by a later round, so a row's result does not depend on the other rows of its batch.
Randomness: round r samples with fold_in(key, r); row b's draws depend on (key, b) only, not on the batch
size (threefry counters are per element), so padding rows never changes real ones.

`continue_pass` (Engine.continue_clip, cap-and-reinfer online adaptation) is the first pass of a new segment
that starts inside an existing clip: the controller restarts at a given (P, head) through rollout's start /
start_heading, the body GPT continues `context_tokens` tokens of the old body under the new caption, and the
A-warp starts at body frame `start_tau` of that decode (the frame the old clip was showing) instead of 0.
Every pass returns `tau` [B, T], the body frame shown at each output frame (held past valid_len), which is
how the engine maps output frames back to body tokens (token i covers body frames 4i .. 4i + 3).
"""

import dataclasses
from typing import Optional

import jax
import jax.numpy as jnp
import numpy as np

from t2mjax import controller as ctrl
from t2mjax import angles, gpt, motion, sampling, vq, warp
from t2mjax.clip import batch_bucket as _pow2_bucket


@dataclasses.dataclass(frozen=True)
class PipelineSpec:
    """Everything the passes treat as static. Hashable, so it is the jit cache key with the input shapes."""

    gpt: gpt.GPTConfig
    vq: vq.VQConfig
    controller: ctrl.ControllerConfig
    active_dims: tuple
    root_mode: str
    face_sign: float
    fps: float
    frames: int  # T bucket: controller steps and output frames
    first_tokens: int
    follow_tokens: int
    max_tokens: int  # token buffer: first_tokens + follow_up_rounds * follow_tokens
    window: int
    keep: int
    context_tokens: int = 0  # continue_pass: old body tokens given as GPT context at the head of the buffer
    greedy: bool = False
    temperature: float = 1.0
    top_k: Optional[int] = None
    top_p: Optional[float] = None

    def options(self, max_tokens, min_tokens):
        return sampling.SamplerOptions(max_tokens=max_tokens, min_tokens=min_tokens, greedy=self.greedy,
                                       temperature=self.temperature, top_k=self.top_k, top_p=self.top_p,
                                       window=self.window)


# ------------------------------------------------------------------------------------------ buckets

FRAME_BUCKETS = (64, 128, 256, 400, 600)
WAYPOINT_BUCKETS = (16, 64, 256)
FOLLOW_UP_ROUNDS = 2


def frame_bucket(frames, max_frames):
    """The smallest bucket >= frames; the buckets are FRAME_BUCKETS below max_frames, then max_frames."""
    for bucket in FRAME_BUCKETS:
        if frames <= bucket < max_frames:
            return bucket
    return max_frames


def waypoint_bucket(count, max_waypoints):
    for bucket in WAYPOINT_BUCKETS:
        if count <= bucket < max_waypoints:
            return bucket
    return max_waypoints


def batch_bucket(batch, num_devices):
    """Next power of two, then up to a multiple of the device count (one code path for 1 or N devices)."""
    padded = _pow2_bucket(batch)
    return -(-padded // num_devices) * num_devices


def sampler_window(gpt_cfg):
    """Half a block (25 of 50 tokens for block_size 51): the sliding window and the cap-and-reinfer context."""
    return max(1, min(gpt_cfg.max_context // 2, gpt_cfg.max_context - 1))


# ------------------------------------------------------------------------------------------ pieces

def tokens_for(spec, T_B):
    """Body tokens that cover T_B frames: ceil(T_B / frames_per_token), per row [B] (T_B may be traced)."""
    per_token = spec.vq.frames_per_token
    return ((jnp.asarray(T_B, jnp.int32) + per_token - 1) // per_token).astype(jnp.int32)


def hold_after(x_BT_, length_B):
    """Frames >= length (per row) replaced by frame length - 1: [B, T, ...]."""
    frames = x_BT_.shape[1]
    source_BT = jnp.minimum(jnp.arange(frames)[None, :], jnp.maximum(length_B, 1)[:, None] - 1)
    source = source_BT.reshape(source_BT.shape + (1,) * (x_BT_.ndim - 2))
    return jnp.take_along_axis(x_BT_, source, axis=1)


def _active_stats(spec, stats):
    mean, std = stats["Mean"], stats["Std"]
    if mean.shape[-1] == motion.NUM_FEATURES:  # a 369-long Mean/Std: the VQ speaks the active dims only
        active = np.asarray(spec.active_dims)
        mean, std = mean[active], std[active]
    return mean, std


def decode_body(spec, vq_variables, stats, ids_BN, lengths_B):
    """Tokens -> body [B, F, 369] in the absolute root layout, frames past each row's end held; and F_b [B]."""
    normalised_BFA = vq.decode_padded(vq_variables, spec.vq, ids_BN, lengths_B)
    mean, std = _active_stats(spec, stats)
    active_BFA = motion.denormalise(normalised_BFA, mean, std)
    body_BF_ = motion.expand_active(active_BFA, np.asarray(spec.active_dims), stats["ConstFill"])
    # to_absolute integrates deltas causally, so the frames past a row's end cannot reach its valid frames.
    body_BF_ = motion.to_absolute(body_BF_, spec.root_mode)
    frames_B = lengths_B * spec.vq.frames_per_token
    return hold_after(body_BF_, frames_B), frames_B


def controller_paths(spec, controller_params, feats_BC, waypoints_BK3, mask_BK, T_B, start_B2=None,
                     start_heading_B=None):
    """P [B, T, 2], head [B, T], delta [B, T]; one rollout per row so that every row has its own T.

    start_B2 / start_heading_B (both or neither): each row's P[0] and head[0] (a continuation's restart).
    """
    stop = jnp.max(T_B)  # unbatched: the bucket's frames past the longest row are never stepped

    def one(feat_C, waypoints_K3, mask_K, T, *start):
        start_12, heading_1 = (start[0][None], start[1][None]) if start else (None, None)
        out = ctrl.rollout_padded(controller_params, spec.controller, feat_C[None], waypoints_K3[None], mask_K[None],
                                  T, num_steps=spec.frames, start_B2=start_12, start_heading_B=heading_1, stop=stop)
        return out["P"][0], out["head"][0], out["delta"][0]

    starts = () if start_B2 is None else (start_B2, start_heading_B)
    return jax.vmap(one)(feats_BC, waypoints_BK3, mask_BK, T_B, *starts)


def _arc_length_at(s_BF, frame_B):
    """s [B, F] read at fractional frames [B] (linear between frames; exact on a frame)."""
    lower_B = jnp.clip(jnp.floor(frame_B), 0, s_BF.shape[1] - 2).astype(jnp.int32)
    frac_B = frame_B - lower_B
    below = jnp.take_along_axis(s_BF, lower_B[:, None], axis=1)[:, 0]
    above = jnp.take_along_axis(s_BF, lower_B[:, None] + 1, axis=1)[:, 0]
    return (1.0 - frac_B) * below + frac_B * above


def place_on_path(spec, body_BF_, frames_B, P_BT2, head_BT, delta_BT, T_B, start_tau_B=None):
    """Recompose from body frame start_tau_B (default 0), then the valid length against the body's real end.

    warp.recompose's steps (a_warp of the arc lengths, place), with the controller's arc length shifted by the
    body's arc length at start_tau so that tau[0] = start_tau; for start 0 this is exactly warp.recompose.
    Returns (features [B, T, 369], valid_len [B], tau [B, T]), frames from valid_len on held.
    """
    s_body_BF = warp.arc_length(motion.root(body_BF_)[..., (0, 2)])
    s_ctrl_BT = warp.arc_length(P_BT2)
    if start_tau_B is not None:
        s_ctrl_BT = s_ctrl_BT + _arc_length_at(s_body_BF, start_tau_B)[:, None]
    tau_BT = warp.a_warp(s_body_BF, s_ctrl_BT)
    target_BT = angles.theta_target(head_BT, delta_BT, spec.face_sign)
    out_BT_ = warp.place(body_BF_, tau_BT, P_BT2, target_BT, warp.valid_length(s_body_BF, s_ctrl_BT), spec.fps)
    # The body's held tail (past its last token) only adds time terms: the real end is frame frames_B - 1.
    s_end_B1 = jnp.take_along_axis(s_body_BF, frames_B[:, None] - 1, axis=1)
    in_clip_BT = jnp.arange(spec.frames)[None, :] < T_B[:, None]
    valid_B = jnp.maximum(jnp.sum((s_ctrl_BT <= s_end_B1) & in_clip_BT, axis=1), 1)
    return hold_after(out_BT_, valid_B), valid_B, hold_after(tau_BT, valid_B)


def _finish(spec, params, stats, ids_BN, lengths_B, P_BT2, head_BT, delta_BT, T_B, start_tau_B):
    body_BF_, frames_B = decode_body(spec, params["vq"], stats, ids_BN, lengths_B)
    features_BT_, valid_B, tau_BT = place_on_path(spec, body_BF_, frames_B, P_BT2, head_BT, delta_BT, T_B,
                                                  start_tau_B)
    return dict(ids=ids_BN, lengths=lengths_B, P=P_BT2, head=head_BT, delta=delta_BT, features=features_BT_,
                joints=motion.features_to_joints(features_BT_), valid_len=valid_B, needs_more=valid_B < T_B,
                tau=tau_BT, start_tau=start_tau_B)


# ------------------------------------------------------------------------------------------ passes

def first_pass(spec, params, stats, feats_BC, waypoints_BK3, mask_BK, T_B, key):
    """Controller rollout -> body GPT (ceil(T_b / 4) tokens per row, sliding window) -> VQ decode -> recompose."""
    P_BT2, head_BT, delta_BT = controller_paths(spec, params["controller"], feats_BC, waypoints_BK3, mask_BK, T_B)
    options = spec.options(spec.first_tokens, spec.first_tokens)
    sampled = gpt.sample(params["gpt"], spec.gpt, feats_BC, jax.random.fold_in(key, 0), options,
                         limits_B=tokens_for(spec, T_B))
    batch = feats_BC.shape[0]
    # Decode and recompose the sampled tokens alone: the rest of the buffer is padding in this pass, and
    # decoding it was two thirds of the pass's VQ work. The returned ids keep the whole buffer for extend.
    out = _finish(spec, params, stats, sampled.ids, sampled.lengths, P_BT2, head_BT, delta_BT, T_B,
                  jnp.zeros((batch,), jnp.float32))
    out["ids"] = jnp.full((batch, spec.max_tokens), spec.gpt.pad_id, jnp.int32).at[:, :spec.first_tokens].set(sampled.ids)
    return out


def continue_pass(spec, params, stats, feats_BC, context_BK, start_tau_B, start_B2, start_heading_B, waypoints_BK3,
                  mask_BK, T_B, key):
    """A new segment inside an old clip: controller from (start, start_heading), body GPT continuing the old
    tokens context_BK [B, context_tokens] under feats_BC, recompose from body frame start_tau of that decode."""
    P_BT2, head_BT, delta_BT = controller_paths(spec, params["controller"], feats_BC, waypoints_BK3, mask_BK, T_B,
                                                start_B2, start_heading_B)
    context = spec.context_tokens
    options = spec.options(spec.first_tokens, spec.first_tokens)
    more = gpt.continue_sample(params["gpt"], spec.gpt, feats_BC, context_BK, context, jax.random.fold_in(key, 0),
                               options)
    batch = feats_BC.shape[0]
    ids_BN = (jnp.full((batch, spec.max_tokens), spec.gpt.pad_id, jnp.int32).at[:, :context].set(context_BK)
              .at[:, context:context + spec.first_tokens].set(more.ids))
    lengths_B = jnp.full((batch,), context + spec.first_tokens, jnp.int32)
    return _finish(spec, params, stats, ids_BN, lengths_B, P_BT2, head_BT, delta_BT, T_B, start_tau_B)


def extend(spec, params, stats, feats_BC, ids_BN, lengths_B, grow_B, P_BT2, head_BT, delta_BT, T_B, key, round_index,
           start_tau_B):
    """One cap-and-reinfer round: rows with grow_B get ceil(T_b / 4) more tokens; then decode and recompose."""
    prefix_BW = jnp.take_along_axis(ids_BN, lengths_B[:, None] - spec.keep + jnp.arange(spec.keep)[None, :], axis=1)
    options = spec.options(spec.follow_tokens, spec.follow_tokens)
    limits_B = jnp.where(grow_B, tokens_for(spec, T_B), 0)  # T_b <= the bucket, so <= follow_tokens
    more = gpt.continue_sample(params["gpt"], spec.gpt, feats_BC, prefix_BW, spec.keep,
                               jax.random.fold_in(key, round_index), options, limits_B=limits_B)
    appended_BN = jax.vmap(lambda row, new, start: jax.lax.dynamic_update_slice(row, new, (start,)))(
        ids_BN, more.ids, lengths_B)
    ids_BN = jnp.where(grow_B[:, None], appended_BN, ids_BN)
    lengths_B = lengths_B + jnp.where(grow_B, more.lengths, 0).astype(lengths_B.dtype)
    return _finish(spec, params, stats, ids_BN, lengths_B, P_BT2, head_BT, delta_BT, T_B, start_tau_B)


def free_pass(spec, params, stats, feats_BC, key):
    """The body alone (no controller): natural END, at most max_tokens; its own root. ([B, F, 369], F_b [B])."""
    options = spec.options(spec.max_tokens, 1)
    sampled = gpt.sample(params["gpt"], spec.gpt, feats_BC, jax.random.fold_in(key, 0), options)
    body_BF_, frames_B = decode_body(spec, params["vq"], stats, sampled.ids, sampled.lengths)
    return dict(features=body_BF_, frames=frames_B, ids=sampled.ids, lengths=sampled.lengths,
                joints=motion.features_to_joints(body_BF_))


first_pass_jit = jax.jit(first_pass, static_argnums=0)
extend_jit = jax.jit(extend, static_argnums=0)
continue_pass_jit = jax.jit(continue_pass, static_argnums=0)
free_pass_jit = jax.jit(free_pass, static_argnums=0)
JITTED = (first_pass_jit, extend_jit, continue_pass_jit, free_pass_jit)
