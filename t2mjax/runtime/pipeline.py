"""The engine's pure, jitted passes: caption features + waypoints -> recomposed [B, T, 369] motion.

Axis letters: B batch (padded to a bucket), T frames (the frame bucket), K waypoints (the waypoint bucket),
N body tokens (the token buffer), F body frames (4 N), C caption feature width, J joints (30).

Everything static lives in one hashable PipelineSpec, so jax.jit caches one executable per spec and input
shapes; weights and requests are arguments (flax struct dataclasses), never closures. docs/PIPELINE.md states
the body-length rule (first pass, then at most FOLLOW_UP_ROUNDS cap-and-reinfer rounds), the randomness
(each row has its own key; round r samples with fold_in(key_b, r)) and the continuation pass.
"""

import dataclasses
from typing import Optional

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from t2mjax.geometry import kinematics, motion, skeleton
from t2mjax import gpt, vq, warp
from t2mjax.nn import sampling
from t2mjax import controller as ctrl

FOLLOW_UP_ROUNDS = 2
_REST_JOINTS = skeleton.rest_joints()  # the skeleton every decoded body is put on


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
    max_tokens: int  # token buffer: first_tokens + follow-up rounds * follow_tokens (+ context_tokens)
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


@struct.dataclass
class Weights:
    """The three components the passes run and the normalisation stats of the VQ-VAE's active dims."""

    gpt: dict
    vq: dict
    controller: dict
    mean: jax.Array  # [A] over the active dims
    std: jax.Array  # [A]
    const_fill: jax.Array  # [369 - A]


@struct.dataclass
class Request:
    caption: jax.Array  # [B, C] caption features
    waypoints: jax.Array  # [B, K, 3] rows (frame, x, z), padded
    mask: jax.Array  # [B, K] bool: real rows
    T: jax.Array  # [B] int32: each row's clip length (<= the frame bucket)
    keys: jax.Array  # [B, 2] uint32: each row's PRNG key (its draws depend on it alone)
    # [B, C'] the controller's caption features when it was trained on other features than the body GPT's (a
    # controller of caption classes in a CLIP bundle); None: the same as `caption`.
    controller_caption: Optional[jax.Array] = None

    def controller_features(self):
        return self.caption if self.controller_caption is None else self.controller_caption

    def round_keys(self, round_index):
        """The rows' keys for sampling round r: fold_in(key_b, r)."""
        return sampling.fold_rows(sampling.row_keys(self.keys, self.keys.shape[0]), round_index)


@struct.dataclass
class Continuation:
    """Where a continue_pass starts: inside an old clip."""

    context: jax.Array  # [B, context_tokens] old body tokens, the GPT's context
    start_tau: jax.Array  # [B] the body frame of the context's decode the old clip was showing
    start: jax.Array  # [B, 2] the controller's P[0]
    start_heading: jax.Array  # [B] the controller's head[0]


@struct.dataclass
class PassOutput:
    ids: jax.Array  # [B, max_tokens] body tokens (PAD after lengths)
    lengths: jax.Array  # [B]
    P: jax.Array  # [B, T, 2] the controller's path
    head: jax.Array  # [B, T]
    delta: jax.Array  # [B, T]
    features: jax.Array  # [B, T, 369] recomposed, frames from valid_len on held
    joints: jax.Array  # [B, T, J, 3]
    valid_len: jax.Array  # [B]
    needs_more: jax.Array  # [B] bool: the body's travel ran out before T
    tau: jax.Array  # [B, T] the body frame shown at each output frame (held past valid_len)
    start_tau: jax.Array  # [B]


@struct.dataclass
class FreeOutput:
    features: jax.Array  # [B, F, 369] the body's own motion and root
    frames: jax.Array  # [B]
    ids: jax.Array  # [B, N]
    lengths: jax.Array  # [B]
    joints: jax.Array  # [B, F, J, 3]


def sampler_window(gpt_cfg):
    """Half a block (25 of 50 tokens for block_size 51): the sliding window and the cap-and-reinfer context."""
    return max(1, min(gpt_cfg.max_context // 2, gpt_cfg.max_context - 1))


def tokens_for(vq_cfg, frames):
    """Body tokens that cover `frames` frames: ceil(frames / frames_per_token) (a Python int or an int array)."""
    per_token = vq_cfg.frames_per_token
    if isinstance(frames, (int, np.integer)):
        return -(-int(frames) // per_token)
    return ((jnp.asarray(frames, jnp.int32) + per_token - 1) // per_token).astype(jnp.int32)


def hold_after(x_BT_, length_B):
    """Frames >= length (per row) replaced by frame length - 1: [B, T, ...]."""
    frames = x_BT_.shape[1]
    source_BT = jnp.minimum(jnp.arange(frames)[None, :], jnp.maximum(length_B, 1)[:, None] - 1)
    source = source_BT.reshape(source_BT.shape + (1,) * (x_BT_.ndim - 2))
    return jnp.take_along_axis(x_BT_, source, axis=1)


def decode_body(spec, weights, ids_BN, lengths_B):
    """Tokens -> body [B, F, 369] in the absolute root layout, frames past each row's end held; and F_b [B]."""
    normalised_BFA = vq.decode_padded(weights.vq, spec.vq, ids_BN, lengths_B)
    active_BFA = motion.denormalise(normalised_BFA, weights.mean, weights.std)
    body_BF_ = motion.expand_active(active_BFA, np.asarray(spec.active_dims), weights.const_fill)
    frames_B = lengths_B * spec.vq.frames_per_token
    return finish_body(spec, body_BF_, frames_B), frames_B


def finish_body(spec, decoded_BF_, frames_B):
    """Decoded body [B, F, 369] (the bundle's root layout) -> the absolute root layout with every bone at the
    skeleton's length (kinematics.fit_bone_lengths: the decoder's bones stretch from frame to frame, which a
    planted foot cannot follow), frames past each row's end held."""
    # to_absolute integrates deltas causally, so the frames past a row's end cannot reach its valid frames.
    body_BF_ = motion.to_absolute(decoded_BF_, spec.root_mode)
    local_BFJ3 = kinematics.fit_bone_lengths(motion.local_positions(body_BF_), _REST_JOINTS)
    # Only the positions change: warp.place recomputes the velocities from the placed joints.
    body_BF_ = body_BF_.at[..., motion.LOCAL_POSITIONS].set(local_BFJ3.reshape(local_BFJ3.shape[:-2] + (-1,)))
    return hold_after(body_BF_, frames_B)


def controller_paths(spec, weights, request, start_B2=None, start_heading_B=None):
    """P [B, T, 2], head [B, T], delta [B, T]; one rollout per row so that every row has its own T."""
    stop = jnp.max(request.T)  # unbatched: the bucket's frames past the longest row are never stepped

    def one(caption_C, waypoints_K3, mask_K, T, *start):
        start_12, heading_1 = (start[0][None], start[1][None]) if start else (None, None)
        out = ctrl.rollout(weights.controller, spec.controller, caption_C[None], waypoints_K3[None], mask_K[None], T,
                           num_steps=spec.frames, start_B2=start_12, start_heading_B=heading_1, stop=stop)
        return out.P[0], out.head[0], out.delta[0]

    starts = () if start_B2 is None else (start_B2, start_heading_B)
    return jax.vmap(one)(request.controller_features(), request.waypoints, request.mask, request.T, *starts)


def place_on_path(spec, body_BF_, frames_B, P_BT2, head_BT, delta_BT, T_B, start_tau_B):
    """Recompose from body frame start_tau_B (warp.recompose_rows; for start 0 exactly warp.recompose's steps),
    the valid length against the body's real end. Returns (features [B, T, 369], valid_len [B], tau [B, T]),
    frames from valid_len on held."""
    placed = warp.recompose_rows(body_BF_, frames_B, P_BT2, head_BT, delta_BT, T_B, spec.fps, spec.face_sign,
                                 start_tau_B)
    return placed.features, placed.valid_len, hold_after(placed.tau, placed.valid_len)


def _finish(spec, weights, ids_BN, lengths_B, paths, T_B, start_tau_B):
    P_BT2, head_BT, delta_BT = paths
    body_BF_, frames_B = decode_body(spec, weights, ids_BN, lengths_B)
    features_BT_, valid_B, tau_BT = place_on_path(spec, body_BF_, frames_B, P_BT2, head_BT, delta_BT, T_B, start_tau_B)
    return PassOutput(ids=ids_BN, lengths=lengths_B, P=P_BT2, head=head_BT, delta=delta_BT, features=features_BT_,
                      joints=motion.features_to_joints(features_BT_), valid_len=valid_B, needs_more=valid_B < T_B,
                      tau=tau_BT, start_tau=start_tau_B)


def first_pass(spec, weights, request):
    """Controller rollout -> body GPT (ceil(T_b / 4) tokens per row, sliding window) -> VQ decode -> recompose."""
    paths = controller_paths(spec, weights, request)
    sampled = gpt.sample(weights.gpt, spec.gpt, request.caption, request.round_keys(0),
                         spec.options(spec.first_tokens, spec.first_tokens), limits_B=tokens_for(spec.vq, request.T))
    batch = request.caption.shape[0]
    # Decode and recompose the sampled tokens alone: the rest of the buffer is padding in this pass, and
    # decoding it was two thirds of the pass's VQ work. The returned ids keep the whole buffer for extend.
    out = _finish(spec, weights, sampled.ids, sampled.lengths, paths, request.T, jnp.zeros((batch,), jnp.float32))
    buffer_BN = jnp.full((batch, spec.max_tokens), spec.gpt.pad_id, jnp.int32).at[:, :spec.first_tokens].set(sampled.ids)
    return out.replace(ids=buffer_BN)


def continue_pass(spec, weights, request, continuation):
    """A new segment inside an old clip: the controller from (start, start_heading), the body GPT continuing the
    old tokens under the new caption, the recompose from body frame start_tau of that decode."""
    paths = controller_paths(spec, weights, request, continuation.start, continuation.start_heading)
    context = spec.context_tokens
    more = gpt.continue_sample(weights.gpt, spec.gpt, request.caption, continuation.context, context,
                               request.round_keys(0), spec.options(spec.first_tokens, spec.first_tokens))
    batch = request.caption.shape[0]
    ids_BN = (jnp.full((batch, spec.max_tokens), spec.gpt.pad_id, jnp.int32).at[:, :context].set(continuation.context)
              .at[:, context:context + spec.first_tokens].set(more.ids))
    lengths_B = jnp.full((batch,), context + spec.first_tokens, jnp.int32)
    return _finish(spec, weights, ids_BN, lengths_B, paths, request.T, continuation.start_tau)


def extend(spec, weights, request, previous, grow_B, round_index):
    """One cap-and-reinfer round: rows with grow_B get ceil(T_b / 4) more tokens; then decode and recompose."""
    lengths_B = previous.lengths
    prefix_BW = jnp.take_along_axis(previous.ids, lengths_B[:, None] - spec.keep + jnp.arange(spec.keep)[None, :], axis=1)
    limits_B = jnp.where(grow_B, tokens_for(spec.vq, request.T), 0)  # T_b <= the bucket, so <= follow_tokens
    more = gpt.continue_sample(weights.gpt, spec.gpt, request.caption, prefix_BW, spec.keep,
                               request.round_keys(round_index), spec.options(spec.follow_tokens, spec.follow_tokens),
                               limits_B=limits_B)
    appended_BN = jax.vmap(lambda row, new, start: jax.lax.dynamic_update_slice(row, new, (start,)))(
        previous.ids, more.ids, lengths_B)
    ids_BN = jnp.where(grow_B[:, None], appended_BN, previous.ids)
    lengths_B = lengths_B + jnp.where(grow_B, more.lengths, 0).astype(lengths_B.dtype)
    return _finish(spec, weights, ids_BN, lengths_B, (previous.P, previous.head, previous.delta), request.T,
                   previous.start_tau)


def free_pass(spec, weights, caption_BC, keys_B):
    """The body alone (no controller): natural END, at most max_tokens; its own root."""
    keys_B = sampling.fold_rows(sampling.row_keys(keys_B, caption_BC.shape[0]), 0)
    sampled = gpt.sample(weights.gpt, spec.gpt, caption_BC, keys_B, spec.options(spec.max_tokens, 1))
    body_BF_, frames_B = decode_body(spec, weights, sampled.ids, sampled.lengths)
    return FreeOutput(features=body_BF_, frames=frames_B, ids=sampled.ids, lengths=sampled.lengths,
                      joints=motion.features_to_joints(body_BF_))


first_pass_jit = jax.jit(first_pass, static_argnums=0)
extend_jit = jax.jit(extend, static_argnums=0)
continue_pass_jit = jax.jit(continue_pass, static_argnums=0)
free_pass_jit = jax.jit(free_pass, static_argnums=0)
JITTED = (first_pass_jit, extend_jit, continue_pass_jit, free_pass_jit)
