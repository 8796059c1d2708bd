"""The sampler's draw as a graph ONNX can hold: sampling.choose_tokens with jax.random.categorical's Gumbel-max
on raw uint32 key data, with Threefry-2x32 written out in uint32 adds, shifts and xors (jax2onnx turns typed-key
ops into ONNX's own RandomUniform and has no rule for jax's threefry primitive) and without a bitcast
(onnxruntime has no BitCast at opset 23), so the tokens are the engine's own draws.

Axis letters: B batch, V vocabulary (codes + END + PAD).
"""

import jax
import jax.numpy as jnp
import numpy as np

from t2mjax.nn import sampling

MANTISSA = 23  # float32
ROTATIONS = ((13, 15, 26, 6), (17, 29, 16, 24))  # Threefry-2x32's rotation constants, alternating per 4 rounds
PARITY = 0x1BD11BDA  # the key schedule's third word: k0 ^ k1 ^ PARITY


def threefry2x32(key_2, x0, x1):
    """Threefry-2x32 with 20 rounds (Salmon et al. 2011): the hash of counter words (x0, x1) under key (k0, k1)."""
    k0, k1 = key_2[0], key_2[1]
    schedule = (k0, k1, k0 ^ k1 ^ jnp.uint32(PARITY))
    x0, x1 = x0 + schedule[0], x1 + schedule[1]
    for group in range(5):
        for rotation in ROTATIONS[group % 2]:
            x0 = x0 + x1
            x1 = (x1 << jnp.uint32(rotation)) | (x1 >> jnp.uint32(32 - rotation))
            x1 = x0 ^ x1
        x0 = x0 + schedule[(group + 1) % 3]
        x1 = x1 + schedule[(group + 2) % 3] + jnp.uint32(group + 1)
    return x0, x1


def fold_in(key_2, data):
    """jax.random.fold_in on raw key data: the hash of the counter (0, data)."""
    y0, y1 = threefry2x32(key_2, jnp.zeros((1,), jnp.uint32), jnp.asarray(data, jnp.uint32).reshape(1))
    return jnp.concatenate([y0, y1])


def random_bits(key_2, size):
    """jax.random.bits(key, (size,), uint32) on raw key data (jax's partitionable threefry: one hash per index)."""
    y0, y1 = threefry2x32(key_2, jnp.zeros((size,), jnp.uint32), jnp.arange(size, dtype=jnp.uint32))
    return y0 ^ y1


def gumbel(key_2, size):
    """jax.random.gumbel(key, (size,), float32) (its default "low" mode) for raw key data [2], bit for bit: the
    uniform's mantissa bits become a float by a multiply, equal to jax's bitcast of (bits >> 9 | 1.0) minus 1."""
    tiny = jnp.float32(np.finfo(np.float32).tiny)
    bits = random_bits(key_2, size)
    floats = (bits >> (32 - MANTISSA)).astype(jnp.float32) * jnp.float32(2.0 ** -MANTISSA)
    uniform = jnp.maximum(tiny, floats * (jnp.float32(1.0) - tiny) + tiny)
    return -jnp.log(-jnp.log(uniform))


def fold_rows(keys_B2, data):
    """sampling.fold_rows on raw key data [B, 2]."""
    return jax.vmap(lambda key: fold_in(key, data))(keys_B2)


def choose(logits_BV, keys_B2, options, num_tokens, min_tokens, end_id):
    """sampling.choose_tokens (raw keys [B, 2]) with the END rule's min_tokens traced (one graph for every bucket)."""
    if options.top_p is not None:
        raise ValueError("options.top_p: the ONNX draw supports greedy, temperature and top_k sampling only")
    logits_BV = sampling.end_masked(logits_BV, num_tokens < min_tokens, end_id)
    if options.greedy:
        return jnp.argmax(logits_BV, axis=-1).astype(jnp.int32)
    logits_BV = sampling.narrowed(logits_BV, options)  # top_p is refused above
    noise_BV = jax.vmap(lambda key: gumbel(key, logits_BV.shape[-1]))(keys_B2)
    return jnp.argmax(logits_BV + noise_BV, axis=-1).astype(jnp.int32)


def draw(logits_BV, keys_B2, round_index, num_tokens, min_tokens, options, end_id):
    """Token number num_tokens of round round_index for rows with key data keys_B2 [B, 2] (Request.keys)."""
    keys_B2 = fold_rows(fold_rows(keys_B2.astype(jnp.uint32), round_index), num_tokens)
    return choose(logits_BV, keys_B2, options, num_tokens, min_tokens, end_id)
