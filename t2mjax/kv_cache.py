"""Fixed-size key/value cache for causal decoding of the body GPT.

Axes: L layers (base blocks then head blocks; one array each), B batch, H heads, S cache slots (= block_size, one per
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
    """One [B, H, S, E] array per layer, not one stacked [L, ...] array: XLA:CPU then updates each layer's
    slot in place, where a write into the stacked array copied the whole cache once per layer and step
    (at batch 256, 430 MB per write: a third of the sampler's time)."""

    key: tuple  # L arrays [B, H, S, E]
    value: tuple  # L arrays [B, H, S, E]


def init_cache(num_blocks, batch, n_head, block_size, head_dim, dtype=jnp.float32):
    """An all-zero cache: num_blocks key and value arrays of [batch, n_head, block_size, head_dim]."""
    shape = (batch, n_head, block_size, head_dim)
    zeros = lambda: tuple(jnp.zeros(shape, dtype) for _ in range(num_blocks))  # noqa: E731
    return KVCache(zeros(), zeros())


def write_layer(cache, layer, start, key_BHQE, value_BHQE):
    """The cache with layer `layer`'s slots [start, start + Q) overwritten (start may be traced)."""
    index = (0, 0, start, 0)

    def write(arrays, new_BHQE):
        updated = jax.lax.dynamic_update_slice(arrays[layer], new_BHQE.astype(arrays[layer].dtype), index)
        return arrays[:layer] + (updated,) + arrays[layer + 1:]

    return KVCache(write(cache.key, key_BHQE), write(cache.value, value_BHQE))


def chunk_mask(start, num_queries, num_slots):
    """[Q, S] boolean: query at absolute position start + q may read slot s iff s <= start + q."""
    query_positions = start + jnp.arange(num_queries)
    return jnp.arange(num_slots)[None, :] <= query_positions[:, None]
