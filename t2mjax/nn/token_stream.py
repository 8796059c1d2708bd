"""The body GPT's sampler, a fixed number of tokens per call: what streaming (t2mjax/runtime/streaming.py) runs.

Axis letters: B batch, V output classes, P context slots (the cap-and-reinfer `keep`, used or not), M the round's
token buffer, W window tokens.

`start` and `advance` draw exactly the tokens that `gpt.sample` / `gpt.continue_sample` draw for the same
condition, context, keys, options and limits (the same per-step keys fold_in(key_b, n), the same sliding-window
refills at the same tokens), but `advance` stops after `steps` more draws and hands the state back. The context
length is traced (the context sits in a `P`-slot buffer, zero-padded), so a first round (no context) and a
follow-up round (`keep` tokens) run the same executables: no compilation between chunks or rounds.
"""

import functools

import jax
import jax.numpy as jnp
from flax import struct

from t2mjax import gpt
from t2mjax.nn import sampling


@struct.dataclass
class StreamState:
    """A sampler paused between tokens (SamplerState's fields, plus what the loop closed over)."""

    num_tokens: jax.Array  # [] tokens drawn so far in this round
    context_len: jax.Array  # [] positions after the condition that the cache holds
    cache: object
    history: jax.Array  # [B, P + M] the context (num_context tokens), then the drawn tokens (PAD where done)
    done: jax.Array  # [B] bool
    lengths: jax.Array  # [B] tokens before END (or the row's limit)
    num_context: jax.Array  # [] how many of the P context slots are real
    keys: jax.Array  # [B] typed PRNG keys of the round
    limits: jax.Array  # [B] int32 per-row token limits
    cond: jax.Array  # [B, C] caption features


def _draw(state, logits_BV, options, end_id, pad_id):
    """sample_loop's draw: token number num_tokens for every row, with key fold_in(key_b, num_tokens)."""
    num_tokens = state.num_tokens
    token_B = sampling.choose_tokens(logits_BV, sampling.fold_rows(state.keys, num_tokens), options, num_tokens, end_id)
    ends_now_B = ~state.done & (token_B == end_id)
    done_B = state.done | ends_now_B
    token_B = jnp.where(done_B, pad_id, token_B)
    history_BH = jax.lax.dynamic_update_slice(state.history, token_B[:, None], (0, state.num_context + num_tokens))
    lengths_B = jnp.where(ends_now_B, num_tokens, state.lengths)
    num_tokens = num_tokens + 1
    return state.replace(num_tokens=num_tokens, history=history_BH, done=done_B | (num_tokens >= state.limits),
                         lengths=lengths_B)


@functools.partial(jax.jit, static_argnames=("cfg", "options"))
def start(variables, cfg, options, cond_BC, context_BP, num_context, keys_B, limits_B):
    """Prefill the condition and the first `num_context` of context_BP's tokens, draw the first token.

    context_BP [B, P]: P fixed (slots past num_context are ignored: causal attention never reads them before a
    later step overwrites their cache slots). keys_B: the round's keys ([B] typed or [B, 2] uint32).
    """
    batch = context_BP.shape[0]
    max_tokens = options.max_tokens
    keys_B = sampling.row_keys(keys_B, batch)
    limits_B = jnp.clip(jnp.asarray(limits_B, jnp.int32), 0, max_tokens)
    cache = gpt.init_cache(cfg, batch)

    def condition_only(cache):  # a first round: one position, as gpt.sample prefills it
        logits_B1V, cache = gpt.prefill(variables, cfg, cond_BC, context_BP[:, :0].astype(jnp.int32), cache)
        return logits_B1V[:, 0], cache

    def with_context(cache):
        logits_BSV, cache = gpt.prefill(variables, cfg, cond_BC, context_BP.astype(jnp.int32), cache)
        return jax.lax.dynamic_index_in_dim(logits_BSV, num_context, axis=1, keepdims=False), cache

    # The branch carries the cache once per round; a first round then costs one position, not P + 1.
    logits_BV, cache = jax.lax.cond(num_context == 0, condition_only, with_context, cache)
    history_BH = jnp.concatenate([context_BP.astype(jnp.int32), jnp.full((batch, max_tokens), cfg.pad_id, jnp.int32)], 1)
    state = StreamState(num_tokens=jnp.int32(0), context_len=jnp.asarray(num_context, jnp.int32), cache=cache,
                        history=history_BH, done=limits_B <= 0, lengths=limits_B,
                        num_context=jnp.asarray(num_context, jnp.int32), keys=keys_B, limits=limits_B, cond=cond_BC)
    state = _draw(state, logits_BV, options, cfg.end_id, cfg.pad_id)
    return state.replace(num_tokens=jnp.where(jnp.all(limits_B <= 0), 0, state.num_tokens))


def finished(state, options):
    return (state.num_tokens >= options.max_tokens) | jnp.all(state.done)


@functools.partial(jax.jit, static_argnames=("cfg", "options"))
def advance(variables, cfg, options, state, steps):
    """At most `steps` (traced) more draws, fewer when every row is done: sample_loop's two loops, paused."""
    max_context, window = cfg.max_context, options.window
    slots = state.history.shape[1] - options.max_tokens
    # sample_loop traces the refill only when its buffer can outgrow a block; with a traced context, whenever
    # the slots allow it (it runs only when the cache is full, exactly where sample_loop's does).
    can_slide = slots + options.max_tokens >= max_context + 2
    target = state.num_tokens + steps

    def going(state):
        return ~finished(state, options) & (state.num_tokens < target)

    def step(state):
        last_B = jax.lax.dynamic_slice_in_dim(state.history, state.num_context + state.num_tokens - 1, 1, axis=1)
        logits_BV, cache = gpt.step(variables, cfg, last_B[:, 0], state.cache, state.context_len + 1)
        return _draw(state.replace(cache=cache, context_len=state.context_len + 1), logits_BV, options, cfg.end_id,
                     cfg.pad_id)

    def slide(state):
        first = state.num_context + state.num_tokens - window
        context_BW = jax.lax.dynamic_slice(state.history, (0, first), (state.history.shape[0], window))
        logits_BWV, cache = gpt.prefill(variables, cfg, state.cond, context_BW, state.cache)
        return _draw(state.replace(cache=cache, context_len=jnp.int32(window)), logits_BWV[:, -1], options, cfg.end_id,
                     cfg.pad_id)

    def window_round(state):
        state = jax.lax.while_loop(lambda s: going(s) & (s.context_len < max_context), step, state)
        if not can_slide:
            return state
        return jax.lax.cond(going(state), slide, lambda s: s, state)

    return jax.lax.while_loop(going, window_round, state)


def drawn(state, options):
    """The round's tokens so far, [B, M] (PAD past each row's count)."""
    return jax.lax.dynamic_slice_in_dim(state.history, state.num_context, options.max_tokens, axis=1)
