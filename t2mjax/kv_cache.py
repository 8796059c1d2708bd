"""Fixed-size key/value cache for causal decoding of the body GPT.

Axes: L layers (base blocks then head blocks), B batch, H heads, S cache slots (= block_size, one per
absolute position), Q query positions of the chunk being decoded, E head width.

Slots are addressed by absolute position. A chunk of Q positions starting at `start` is written at
slots [start, start + Q) and attends to every slot at or before its own position; slots after it are
masked, so stale entries left behind by an earlier, longer context (sliding window re-prefill) can never
leak into an answer.
"""

from typing import NamedTuple

import jax
import jax.numpy as jnp


class KVCache(NamedTuple):
    key: jax.Array  # [L, B, H, S, E]
    value: jax.Array  # [L, B, H, S, E]


def init_cache(num_blocks, batch, n_head, block_size, head_dim, dtype=jnp.float32):
    """An all-zero cache of [num_blocks, batch, n_head, block_size, head_dim] keys and values."""
    shape = (num_blocks, batch, n_head, block_size, head_dim)
    return KVCache(jnp.zeros(shape, dtype), jnp.zeros(shape, dtype))


def write_layer(cache, layer, start, key_BHQE, value_BHQE):
    """The cache with layer `layer`'s slots [start, start + Q) overwritten (start may be traced)."""
    index = (layer, 0, 0, start, 0)
    return KVCache(
        jax.lax.dynamic_update_slice(cache.key, key_BHQE[None].astype(cache.key.dtype), index),
        jax.lax.dynamic_update_slice(cache.value, value_BHQE[None].astype(cache.value.dtype), index),
    )


def chunk_mask(start, num_queries, num_slots):
    """[Q, S] boolean: query at absolute position start + q may read slot s iff s <= start + q."""
    query_positions = start + jnp.arange(num_queries)
    return jnp.arange(num_slots)[None, :] <= query_positions[:, None]
