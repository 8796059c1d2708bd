"""Fixed-size key/value cache for causal decoding of the body GPT.

Axis letters: B batch, S cache slots (= block_size, one per absolute position), H heads, E head width,
Q query positions of the chunk being decoded. One array per layer (base blocks, then head blocks).

Slots are addressed by absolute position. A chunk of Q positions starting at `start` is written at slots
[start, start + Q) and attends to every slot at or before its own position; later slots are masked, so stale
entries left by an earlier, longer context (the sliding window's re-prefill) never leak into an answer.
"""

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class KVCache:
    # One [B, S, H, E] array per layer, not a stacked [L, ...] array: XLA:CPU then writes a layer's slot in
    # place, where a write into the stacked array copied the whole cache (bench/RESULTS.md).
    key: tuple
    value: tuple


def init_cache(num_layers, batch, num_slots, heads, head_dim, dtype=jnp.float32):
    """An all-zero cache of num_layers key and value arrays [batch, num_slots, heads, head_dim]."""
    zeros = lambda: tuple(jnp.zeros((batch, num_slots, heads, head_dim), dtype) for _ in range(num_layers))  # noqa: E731
    return KVCache(zeros(), zeros())


def write_layer(cache, layer, start, key_BQHE, value_BQHE):
    """The cache with layer `layer`'s slots [start, start + Q) overwritten (start may be traced)."""

    def write(arrays, new_BQHE):
        updated = jax.lax.dynamic_update_slice(arrays[layer], new_BQHE.astype(arrays[layer].dtype), (0, start, 0, 0))
        return arrays[:layer] + (updated,) + arrays[layer + 1:]

    return KVCache(write(cache.key, key_BQHE), write(cache.value, value_BQHE))


def chunk_mask(start, num_queries, num_slots):
    """[Q, S] boolean: the query at absolute position start + q may read slot s iff s <= start + q."""
    return jnp.arange(num_slots)[None, :] <= (start + jnp.arange(num_queries))[:, None]
