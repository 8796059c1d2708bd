"""Autoregressive token sampling as pure `lax.while_loop`s (steps inside sliding windows), apart from any model.

Axis letters: B batch, V output classes (codes + END), P context tokens given up front, W window tokens,
M max_tokens (the fixed output buffer).

The model is seen through step_fn(token_B, cache, position) and refill_fn(context_BW, cache), each returning
(logits_BV, cache); docs/PIPELINE.md ("The sampler") states what END, the per-row limits and the window mean.
"""

import dataclasses
from typing import NamedTuple, Optional

import jax
import jax.numpy as jnp
from flax import struct


@dataclasses.dataclass(frozen=True)
class SamplerOptions:
    """How to pick tokens. The default is the published choice: plain multinomial over the softmax."""

    max_tokens: int = 50
    min_tokens: int = 0
    greedy: bool = False
    temperature: float = 1.0
    top_k: Optional[int] = None
    top_p: Optional[float] = None
    window: int = 25

    def __post_init__(self):
        def is_int(value):
            return isinstance(value, int) and not isinstance(value, bool)

        if not is_int(self.max_tokens) or self.max_tokens < 1:
            raise ValueError(f"SamplerOptions.max_tokens: must be an int >= 1, got {self.max_tokens!r}")
        if not is_int(self.min_tokens) or not 0 <= self.min_tokens <= self.max_tokens:
            raise ValueError(
                f"SamplerOptions.min_tokens: must be an int in [0, max_tokens] = [0, {self.max_tokens}], "
                f"got {self.min_tokens!r}"
            )
        if not isinstance(self.greedy, bool):
            raise ValueError(f"SamplerOptions.greedy: must be a bool, got {self.greedy!r}")
        if not isinstance(self.temperature, (int, float)) or not self.temperature > 0:
            raise ValueError(f"SamplerOptions.temperature: must be > 0, got {self.temperature!r}")
        if self.top_k is not None and (not is_int(self.top_k) or self.top_k < 1):
            raise ValueError(f"SamplerOptions.top_k: must be None or an int >= 1, got {self.top_k!r}")
        if self.top_p is not None and (not isinstance(self.top_p, (int, float)) or not 0 < self.top_p <= 1):
            raise ValueError(f"SamplerOptions.top_p: must be None or in (0, 1], got {self.top_p!r}")
        if not is_int(self.window) or self.window < 1:
            raise ValueError(f"SamplerOptions.window: must be an int >= 1, got {self.window!r}")


class SampleOutput(NamedTuple):
    ids: jax.Array  # [B, M] int32, PAD after each row's length (END itself is not stored)
    lengths: jax.Array  # [B] int32, tokens before END (M where a row never ended)
    steps: jax.Array  # [] int32, loop iterations run (< M when every row ended early)


def row_keys(key, batch):
    """One PRNG key per row, [B] typed keys: a [B] key array as it is, one key as fold_in(key, b) for row b."""
    key = jnp.asarray(key) if not isinstance(key, jax.Array) else key
    if not jax.dtypes.issubdtype(key.dtype, jax.dtypes.prng_key):
        key = jax.random.wrap_key_data(key.astype(jnp.uint32))
    if key.ndim == 1:
        return key
    return jax.vmap(jax.random.fold_in, in_axes=(None, 0))(key, jnp.arange(batch))


def fold_rows(keys_B, data):
    """fold_in(key_b, data) for every row's key."""
    return jax.vmap(jax.random.fold_in, in_axes=(0, None))(keys_B, data)


def end_masked(logits_BV, end_forbidden, end_id):
    """float32 logits with END ruled out where `end_forbidden` (too few tokens yet for the END rule)."""
    logits_BV = logits_BV.astype(jnp.float32)
    classes_V = jnp.arange(logits_BV.shape[-1])
    return jnp.where((classes_V == end_id) & end_forbidden, -jnp.inf, logits_BV)


def narrowed(logits_BV, options):
    """Logits to draw from: divided by the temperature, then cut to top_k and to the top_p mass when set."""
    logits_BV = logits_BV / options.temperature
    if options.top_k is not None:
        kth_B1 = jax.lax.top_k(logits_BV, options.top_k)[0][:, -1:]
        logits_BV = jnp.where(logits_BV < kth_B1, -jnp.inf, logits_BV)
    if options.top_p is not None:
        # Keep the smallest set of most likely classes whose probability reaches top_p.
        sorted_BV = jnp.sort(logits_BV, axis=-1)[:, ::-1]
        mass_before_BV = jnp.cumsum(jax.nn.softmax(sorted_BV, axis=-1), axis=-1) - jax.nn.softmax(sorted_BV, axis=-1)
        kept_BV = mass_before_BV < options.top_p
        threshold_B1 = jnp.min(jnp.where(kept_BV, sorted_BV, jnp.inf), axis=-1, keepdims=True)
        logits_BV = jnp.where(logits_BV < threshold_B1, -jnp.inf, logits_BV)
    return logits_BV


def choose_tokens(logits_BV, keys_B, options, num_tokens, end_id):
    """Pick one token per row from `logits_BV` with that row's key, given that `num_tokens` tokens already exist."""
    logits_BV = end_masked(logits_BV, num_tokens < options.min_tokens, end_id)
    if options.greedy:
        return jnp.argmax(logits_BV, axis=-1).astype(jnp.int32)
    return jax.vmap(jax.random.categorical)(keys_B, narrowed(logits_BV, options)).astype(jnp.int32)


@struct.dataclass
class SamplerState:
    """What travels through the loops: the token buffer (context then new tokens), the cache and per-row status."""

    num_tokens: jax.Array  # [] tokens drawn so far
    context_len: jax.Array  # [] positions after the condition that the cache holds
    cache: object
    history: jax.Array  # [B, P + M] the given context, then the drawn tokens (PAD where done)
    done: jax.Array  # [B] bool
    lengths: jax.Array  # [B] tokens before END (or the row's limit)


def sample_loop(step_fn, refill_fn, logits_BV, cache, keys_B, options, *, context_BP, max_context, end_id, pad_id,
                limits_B=None):
    """Run the sampler: (SampleOutput with ids [B, options.max_tokens], the final cache).

    limits_B [B] (int, may be traced; default M for every row): row b stops after limits_B[b] tokens, as if it
    had ended there (its length is limits_B[b] unless END came first). A limit does not change which tokens a
    row draws before it.

    logits_BV are the logits for the first new token (after the prefill of the condition and the P
    context tokens, which sit at positions 1..P). `max_context` is how many tokens fit after the
    condition (block_size - 1). When a new token does not fit, refill_fn rebuilds the context from the
    last `options.window` tokens (the given context counts as history). keys_B are the rows' keys ([B], or one
    key: row_keys); row b's step n draws with fold_in(keys_B[b], n), so a row's tokens depend on its own key.
    """
    batch, num_context = context_BP.shape
    keys_B = row_keys(keys_B, batch)
    max_tokens, window = options.max_tokens, options.window
    if num_context > max_context:
        raise ValueError(f"context_BP: {num_context} tokens exceed max_context = {max_context}")
    if window >= max_context:
        raise ValueError(f"options.window: {window} must be < max_context = {max_context}")
    # A refill happens once the history outgrows one block and a further token is wanted; a buffer too
    # short for that never traces the refill branch (whose window slice would not fit it).
    can_slide = num_context + max_tokens >= max_context + 2
    history_BH = jnp.concatenate(
        [context_BP.astype(jnp.int32), jnp.full((batch, max_tokens), pad_id, jnp.int32)], axis=1
    )
    if limits_B is None:
        limits_B = jnp.full((batch,), max_tokens, jnp.int32)
    limits_B = jnp.clip(jnp.asarray(limits_B, jnp.int32), 0, max_tokens)

    def draw(state, logits_BV):
        """The state after drawing token number state.num_tokens (keys fold_in(key_b, n)) for every row. A row that
        draws END, or reaches its limit, is done: its later draws are stored as PAD, its length is fixed."""
        num_tokens = state.num_tokens
        token_B = choose_tokens(logits_BV, fold_rows(keys_B, num_tokens), options, num_tokens, end_id)
        ends_now_B = ~state.done & (token_B == end_id)
        done_B = state.done | ends_now_B
        token_B = jnp.where(done_B, pad_id, token_B)
        history_BH = jax.lax.dynamic_update_slice(state.history, token_B[:, None], (0, num_context + num_tokens))
        lengths_B = jnp.where(ends_now_B, num_tokens, state.lengths)
        num_tokens = num_tokens + 1
        return state.replace(num_tokens=num_tokens, history=history_BH, done=done_B | (num_tokens >= limits_B),
                             lengths=lengths_B)

    state = draw(SamplerState(num_tokens=jnp.int32(0), context_len=jnp.int32(num_context), cache=cache,
                              history=history_BH, done=limits_B <= 0, lengths=limits_B), logits_BV)
    state = state.replace(num_tokens=jnp.where(jnp.all(limits_B <= 0), 0, state.num_tokens))  # nothing was wanted

    def finished(state):
        return (state.num_tokens >= max_tokens) | jnp.all(state.done)

    # Two loops so that no branch ever carries the cache: XLA:CPU copies every cache array into and out of
    # a lax.cond/switch branch (64 copies of each layer's keys and values per step when the step sat in a
    # three-way switch). The inner loop feeds tokens while they fit in the block; the outer one re-prefills
    # the sliding window once per window, the only place a branch (identity or refill) remains.
    def feed_while_it_fits(state):
        def fits(state):
            return ~finished(state) & (state.context_len < max_context)

        def step(state):
            last_B = jax.lax.dynamic_slice_in_dim(state.history, num_context + state.num_tokens - 1, 1, axis=1)
            logits_BV, cache = step_fn(last_B[:, 0], state.cache, state.context_len + 1)
            return draw(state.replace(cache=cache, context_len=state.context_len + 1), logits_BV)

        return jax.lax.while_loop(fits, step, state)

    def slide(state):
        start = num_context + state.num_tokens - window
        context_BW = jax.lax.dynamic_slice(state.history, (0, start), (batch, window))
        logits_BV, cache = refill_fn(context_BW, state.cache)
        return draw(state.replace(cache=cache, context_len=jnp.int32(window)), logits_BV)

    def window_round(state):
        state = feed_while_it_fits(state)
        if not can_slide:
            return state
        return jax.lax.cond(finished(state), lambda s: s, slide, state)

    final = jax.lax.while_loop(lambda s: ~finished(s), window_round, state)
    return SampleOutput(final.history[:, num_context:], final.lengths, final.num_tokens), final.cache
