"""Streaming generation (Engine.stream): the controller's path first, then output frames in chunks as soon as
the body tokens they depend on exist. The frames equal Engine.generate's with cleanup=False for the same request
and key (the foot cleanup pins a stance span at its mean, which needs the span's end).

Axis letters: B batch (one row, padded to the engine's batch bucket), T frames (the frame bucket), N tokens (the
pass's token buffer, all rounds), F body frames (4 N), W tokens of a decode window, J joints.

docs/STREAMING.md states the rule: a body frame is final once every token inside the VQ decoder's receptive
field exists (t2mjax/nn/decoder_reach.py), an output frame once the A-warp maps it and the next frame (whose
position its velocity reads) into final body frames. Every call is a fixed-shape jitted function (the sampler
advancing a traced number of tokens, a decode window, the placement), so chunks never compile anything.
"""

import dataclasses
from typing import Optional

import jax
import jax.numpy as jnp
import numpy as np

from t2mjax.nn import decoder_reach, sampling, token_stream
from t2mjax.geometry import motion
from t2mjax.runtime import pipeline, requests
from t2mjax import vq, warp
from t2mjax.text.captions import features_of
from t2mjax.runtime.results import Clip

DEFAULT_CHUNK = 30  # frames per chunk: one second at 30 fps
MIN_WINDOW_GAIN = 8  # tokens of new frames each decode window yields at least, beyond its two margins


@dataclasses.dataclass(frozen=True)
class StreamPath:
    """The controller's path, the stream's first item: [T, 2], [T], [T]."""

    P: np.ndarray
    head: np.ndarray
    delta: np.ndarray


@dataclasses.dataclass(frozen=True)
class StreamChunk:
    """Output frames [start, start + len(features)) of the clip, final: they equal generate's."""

    start: int
    features: np.ndarray  # [n, 369]
    joints: np.ndarray  # [n, J, 3]
    tokens: int  # body tokens that existed when the chunk was emitted
    round: int  # the sampling round (0 = first pass, then the cap-and-reinfer follow-ups)
    clip: Optional[Clip] = None  # the whole clip, on the last chunk only

    @property
    def stop(self):
        return self.start + len(self.features)

    @property
    def last(self):
        return self.clip is not None


# ------------------------------------------------------------------------------------------ jitted pieces


@jax.jit
def _round_keys(keys_B2, round_index):
    return sampling.fold_rows(sampling.row_keys(keys_B2, keys_B2.shape[0]), round_index)


def _decode_window(spec, width, weights, ids_BN, first, tokens_B, body_BF_, first_F, last_F):
    """Decode tokens [first, first + width) (the clip ends at tokens_B) into body_BF_ (raw layout, before
    to_absolute), overwriting only the frames whose receptive field the window holds whole."""
    batch, per_token = ids_BN.shape[0], spec.vq.frames_per_token
    ids_BW = jax.lax.dynamic_slice(ids_BN, (0, first), (batch, width))
    lengths_B = jnp.clip(tokens_B - first, 0, width)
    normalised_BFA = vq.decode_padded(weights.vq, spec.vq, ids_BW, lengths_B)
    active_BFA = motion.denormalise(normalised_BFA, weights.mean, weights.std)
    window_BF_ = motion.expand_active(active_BFA, np.asarray(spec.active_dims), weights.const_fill)
    frame_F = per_token * first + jnp.arange(per_token * width)
    first_tok_F, last_tok_F = jnp.asarray(first_F)[frame_F], jnp.asarray(last_F)[frame_F]
    whole_F = (first == 0) | (first_tok_F >= first)  # no left edge of the window inside the field
    inside_BF = (last_tok_F[None] < first + width) | (tokens_B[:, None] <= first + width)
    write_BF = whole_F[None] & inside_BF & (frame_F[None] < per_token * tokens_B[:, None])
    old_BF_ = jax.lax.dynamic_slice_in_dim(body_BF_, per_token * first, per_token * width, axis=1)
    new_BF_ = jnp.where(write_BF[..., None], window_BF_, old_BF_)
    return jax.lax.dynamic_update_slice_in_dim(body_BF_, new_BF_, per_token * first, axis=1)


def _place(spec, frames, weights, body_BF_, frames_B, P_BT2, head_BT, delta_BT, T_B):
    """The recompose on the body's first frames_B frames, over its first `frames` buffer frames (the length the
    engine's pass decodes: 4 first_tokens in the first pass, 4 max_tokens after a follow-up round, so that
    the arc lengths sum alike): what pipeline._finish computes, plus both arc lengths."""
    del weights
    body_BF_ = pipeline.finish_body(spec, body_BF_[:, :frames], frames_B)
    placed = warp.recompose_rows(body_BF_, frames_B, P_BT2, head_BT, delta_BT, T_B, spec.fps, spec.face_sign,
                                 jnp.zeros(frames_B.shape, jnp.float32))
    tau_BT = pipeline.hold_after(placed.tau, placed.valid_len)
    return (placed.features, motion.features_to_joints(placed.features), placed.valid_len, tau_BT, placed.s_body,
            placed.s_ctrl)


def _prefix(spec, ids_BN, lengths_B):
    """The follow-up round's context, exactly as pipeline.extend takes it: the last `keep` tokens."""
    return jnp.take_along_axis(ids_BN, lengths_B[:, None] - spec.keep + jnp.arange(spec.keep)[None, :], axis=1)


def _append(options, ids_BN, state, offset):
    """The round's tokens so far written into the pass's token buffer at `offset` (PAD after them)."""
    return jax.lax.dynamic_update_slice_in_dim(ids_BN, token_stream.drawn(state, options), offset, axis=1)


_paths_jit = jax.jit(pipeline.controller_paths, static_argnums=0)
_decode_window_jit = jax.jit(_decode_window, static_argnums=(0, 1))
_place_jit = jax.jit(_place, static_argnums=(0, 1))
_prefix_jit = jax.jit(_prefix, static_argnums=0)
_append_jit = jax.jit(_append, static_argnums=0)
JITTED = (_round_keys, _paths_jit, _decode_window_jit, _place_jit, _prefix_jit, _append_jit, token_stream.start,
          token_stream.advance)


# ------------------------------------------------------------------------------------------ the stream


def check_chunk(chunk):
    if isinstance(chunk, bool) or not isinstance(chunk, (int, np.integer)) or chunk < 1:
        raise ValueError(f"chunk: must be an integer >= 1 (frames per chunk), got {chunk!r}")
    return int(chunk)


def window_tokens(spec):
    """Tokens per decode window after the first round: both receptive-field margins plus MIN_WINDOW_GAIN, and at
    least the first round's buffer (whose decode is always the whole of it, as the first pass decodes it)."""
    left, right = decoder_reach.reach(spec.vq)
    return min(spec.max_tokens, max(spec.first_tokens, left + right + MIN_WINDOW_GAIN))


class _Body:
    """The body decoded so far: a device buffer of raw frames and how many of them are final (host ints).

    In the first round every decode is of tokens [0, first_tokens), the very shapes of the engine's first pass,
    so that a clip without follow-up rounds streams the pass's exact floats; later windows slide.
    """

    def __init__(self, spec, weights, batch, sharding):
        self.spec, self.weights, self.sharding = spec, weights, sharding
        self.per_token = spec.vq.frames_per_token
        frames = self.per_token * spec.max_tokens
        self.first_F, self.last_F = (x.astype(np.int32) for x in decoder_reach.token_span(spec.vq, frames))
        self.width = window_tokens(spec)
        self.frames_BF_ = sharding.shard(np.zeros((batch, frames, motion.NUM_FEATURES), np.float32))
        self.final = 0  # frames [0, final) equal the finished clip's body
        self.first_round = True

    def rows(self, padded, value):
        """[B] int32 of one value, laid over the devices as the request is (one jit signature throughout)."""
        return self.sharding.shard(np.full((padded,), value, np.int32))

    def _window(self, ids_BN, first, width, tokens_B):
        self.frames_BF_ = _decode_window_jit(self.spec, width, self.weights, ids_BN, jnp.int32(first), tokens_B,
                                             self.frames_BF_, self.first_F, self.last_F)

    def decode(self, ids_BN, tokens, tokens_B, complete):
        """Decode until every frame that `tokens` tokens make final is in the buffer. complete: the clip ends at
        `tokens` for now (every frame up to 4 tokens, decoded with the end's zero padding). Returns that count."""
        goal = self.per_token * tokens if complete else decoder_reach.final_frames(self.last_F, tokens)
        if self.first_round:
            if self.final < goal:
                self._window(ids_BN, 0, self.spec.first_tokens, tokens_B)
            return goal
        covered = self.final
        while covered < goal:
            first = int(np.clip(self.first_F[covered], 0, self.spec.max_tokens - self.width))
            self._window(ids_BN, first, self.width, tokens_B)
            if complete and tokens <= first + self.width:
                covered = goal
            else:
                covered = decoder_reach.final_frames(self.last_F, min(tokens, first + self.width))
        return goal

    def place(self, padded, paths, T_B):
        """The recompose of the final body frames (nothing while fewer than two are final)."""
        if self.final < 2:
            return _Placed(None, None, 0, None, None, None)
        frames = self.per_token * (self.spec.first_tokens if self.first_round else self.spec.max_tokens)
        out = _place_jit(self.spec, frames, self.weights, self.frames_BF_, self.rows(padded, self.final), *paths, T_B)
        features, joints, valid, tau, s_body, s_ctrl = (np.asarray(x)[0] for x in out)
        return _Placed(features, joints, int(valid), tau, s_body, s_ctrl)

    def warm(self, ids_BN, padded, paths, T_B):
        """Compile the follow-up rounds' window and placement now, not in the middle of a stream."""
        key = (self.spec, padded)
        if key not in _WARMED:
            self.frames_BF_ = _decode_window_jit(self.spec, self.width, self.weights, ids_BN, jnp.int32(0),
                                                 self.rows(padded, 0), self.frames_BF_, self.first_F, self.last_F)
            _place_jit(self.spec, self.per_token * self.spec.max_tokens, self.weights, self.frames_BF_,
                       self.rows(padded, 2), *paths, T_B)
            _prefix_jit(self.spec, ids_BN, self.rows(padded, self.spec.first_tokens))
            _WARMED.add(key)


_WARMED = set()


@dataclasses.dataclass
class _Placed:
    """One placement on the host: row 0's features [T, 369], joints, valid length, tau and arc lengths."""

    features: np.ndarray
    joints: np.ndarray
    valid: int
    tau: np.ndarray
    s_body: Optional[np.ndarray]
    s_ctrl: Optional[np.ndarray]


def _needed_tokens(body, s_body_F, s_ctrl_T, target_frame):
    """Tokens that probably make output frame `target_frame` ready: the body frame whose arc length reaches the
    controller's there, extrapolated from the body's pace over its last final frames."""
    final = body.final
    if final < 2:
        frame = target_frame + 1
    else:
        back = max(0, final - 1 - 4 * body.per_token)
        pace = max((s_body_F[final - 1] - s_body_F[back]) / max(final - 1 - back, 1), warp.EPS_TIME)
        frame = final + int(np.ceil(max(s_ctrl_T[target_frame] - s_body_F[final - 1], 0.0) / pace)) + 1
    frame = min(frame, body.last_F.size - 1)
    return int(body.last_F[frame]) + 1


def stream(engine, caption, constraints, T, key, chunk=DEFAULT_CHUNK):
    """Engine.stream: a generator of one StreamPath, then StreamChunks covering frames [0, T) in order."""
    requests.check_caption(caption)
    requests.check_constraints(constraints, engine.max_waypoints)
    (T,) = requests.check_lengths(T, 1, engine.max_frames)
    chunk = check_chunk(chunk)
    features, names = features_of(engine.captions, [caption])
    rows = requests.pad_batch(features, [constraints], [T], key, engine.sharding.count, engine.max_frames,
                              engine.max_waypoints)
    return _stream(engine, rows, caption, names[0], constraints, T, chunk)


def _stream(engine, rows, item, name, constraints, T, chunk):
    spec, weights = engine.spec(rows.frames), engine.weights
    options = spec.options(spec.first_tokens, spec.first_tokens)
    batch, padded = rows.batch, len(rows.T)
    request = engine._request(rows, [item])
    paths = _paths_jit(spec, weights, request)  # dispatched first: it runs while the first tokens are drawn
    limit = int(pipeline.tokens_for(spec.vq, T))
    limits_B = np.asarray(pipeline.tokens_for(spec.vq, rows.T), np.int32)
    context_BP = engine.sharding.shard(np.zeros((padded, spec.keep), np.int32))
    state = token_stream.start(weights.gpt, spec.gpt, options, request.caption, context_BP, jnp.int32(0),
                               _round_keys(request.keys, 0), engine.sharding.shard(limits_B))
    ids_BN = engine.sharding.shard(np.full((padded, spec.max_tokens), spec.gpt.pad_id, np.int32))
    body = _Body(spec, weights, padded, engine.sharding)
    body.warm(ids_BN, padded, paths, request.T)
    yield StreamPath(*(np.asarray(x)[0, :T] for x in paths))

    emitted, offset, round_index, drawn = 0, 0, 0, min(1, limit)
    shown = []  # the chunks' (features, joints), which the Clip is made of
    needed = _needed_tokens(body, None, None, min(chunk, T - 1))
    while True:
        round_end = drawn >= limit
        if not round_end and offset + drawn < needed:
            step = min(needed - offset - drawn, limit - drawn)
            state = token_stream.advance(weights.gpt, spec.gpt, options, state, jnp.int32(step))
            drawn += step
            continue
        ids_BN = _append_jit(options, ids_BN, state, jnp.int32(offset))
        tokens = offset + drawn
        body.final = body.decode(ids_BN, tokens, body.rows(padded, tokens), complete=round_end)
        placed = body.place(padded, paths, request.T)
        last_round = round_end and (placed.valid >= T or round_index == pipeline.FOLLOW_UP_ROUNDS)
        if round_end and not last_round:
            # The body ran out of travel: a cap-and-reinfer round appends tokens, which changes the decode of the
            # frames near this round's end, so only the frames whose field these tokens fill stay final.
            round_index += 1
            grow_B = np.arange(padded) < batch
            lengths_B = body.rows(padded, tokens)
            state = token_stream.start(weights.gpt, spec.gpt, options, request.caption,
                                       _prefix_jit(spec, ids_BN, lengths_B), jnp.int32(spec.keep),
                                       _round_keys(request.keys, round_index),
                                       engine.sharding.shard(np.where(grow_B, limits_B, 0).astype(np.int32)))
            offset, drawn = tokens, min(1, limit)
            body.final, body.first_round = decoder_reach.final_frames(body.last_F, tokens), False
            placed = body.place(padded, paths, request.T)
        ready = T if (last_round or placed.valid >= T) else max(placed.valid - 1, 0)
        # Full chunks as they are ready; the chunk that ends the clip waits for the last round (it carries the Clip).
        while (ready - emitted >= chunk and emitted + chunk < T) or (last_round and emitted < T):
            stop = min(emitted + chunk, ready)
            shown.append((placed.features[emitted:stop], placed.joints[emitted:stop]))
            clip = None
            if stop == T:
                clip = _clip(engine, name, constraints, rows, T, placed, shown, paths, ids_BN, tokens, round_index)
            yield StreamChunk(emitted, *shown[-1], tokens, round_index, clip)
            emitted = stop
        if last_round:
            return
        if emitted + chunk >= T:  # only the last chunk is left: it waits for the last round's end
            needed = offset + limit
        else:
            needed = max(_needed_tokens(body, placed.s_body, placed.s_ctrl, emitted + chunk), offset + drawn + 1)


def _clip(engine, name, constraints, rows, T, placed, shown, paths, ids_BN, tokens, rounds):
    """The Clip that Engine.generate(..., cleanup=False) returns for this request (Engine._clip's fields)."""
    P, head, delta = (np.asarray(x)[0, :T] for x in paths)
    features, joints = (np.concatenate(parts).astype(np.float32) for parts in zip(*shown))
    return Clip(caption=name, features=features, joints=joints, valid_len=placed.valid, path=P, head=head, delta=delta,
                waypoints=rows.waypoints[0][rows.mask[0]], tokens=np.asarray(ids_BN)[0, :tokens],
                follow_up_rounds=rounds, tau=placed.tau[:T].astype(np.float32),
                notes=engine._notes(name, constraints))
