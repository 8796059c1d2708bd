"""T2M-GPT's two VQ quantizers as pure functions: nearest code, perplexity, and the EMA / code-reset update.

Axis letters: N flattened latent vectors (batch x tokens, in batch-major order), K codes (nb_code),
D code width (code_dim).

`ema_reset` (the released quantizer) keeps its codebook outside the gradient: the training state is a dict
{'codebook' [K, D], 'code_sum' [K, D], 'code_count' [K]} (the 'vq_stats' collection while training; an
inference tree holds only 'codebook', which is all a torch checkpoint stores). `orig` has a trained
embedding table and no state. T2M_GPT_SPEC.md section 1.3 is the source for every formula here.
"""

import math

import jax
import jax.numpy as jnp

QUANTIZERS = ("ema_reset", "orig")

# The distance matmul decides discrete ids: keep it in full fp32 on accelerators that would use TF32.
_HIGHEST = jax.lax.Precision.HIGHEST


def nearest_code(latents_ND, codebook_KD, quantizer):
    """Index of the nearest code per vector [N] (ties go to the lower index, as torch's min/argmin).

    The two torch quantizers sum the three distance terms in different orders; each is kept so that rounding,
    and with it the rare near-tie, matches the module it mirrors.
    """
    x_sq_N1 = jnp.sum(latents_ND**2, axis=-1, keepdims=True)
    c_sq_K = jnp.sum(codebook_KD**2, axis=-1)
    cross_NK = jnp.matmul(latents_ND, codebook_KD.T, precision=_HIGHEST)
    if quantizer == "ema_reset":
        distance_NK = x_sq_N1 - 2 * cross_NK + c_sq_K[None, :]
    elif quantizer == "orig":
        distance_NK = x_sq_N1 + c_sq_K[None, :] - 2 * cross_NK
    else:
        raise ValueError(f"quantizer: must be one of {QUANTIZERS}, got {quantizer!r}")
    return jnp.argmin(distance_NK, axis=-1).astype(jnp.int32)


def lookup(codebook_KD, ids):
    """Code vectors for ids of any shape; out-of-range ids give NaN rows (visible) rather than a clamped code."""
    return jnp.take(codebook_KD, ids, axis=0, mode="fill", fill_value=jnp.nan)


def code_counts(ids_N, nb_code):
    """How often each code was chosen [K] (float32, exact integers)."""
    return jnp.zeros((nb_code,), jnp.float32).at[ids_N].add(1.0)


def perplexity(counts_K, quantizer):
    """exp(entropy) of the batch's code histogram; the epsilon inside the log differs between the two torch classes."""
    prob_K = counts_K / jnp.sum(counts_K)
    eps = 1e-7 if quantizer == "ema_reset" else 1e-10
    return jnp.exp(-jnp.sum(prob_K * jnp.log(prob_K + eps)))


def commitment_loss(latents_ND, quantized_ND, quantizer):
    """The quantizer's loss term.

    ema_reset: MSE(z, sg(z_q)); the codebook learns by EMA, not by gradient.
    orig: mean((z_q - sg(z))^2) + beta * mean((sg(z_q) - z)^2) with beta = 1, as VQVAE_251 hard-codes it.
    """
    stop = jax.lax.stop_gradient
    if quantizer == "ema_reset":
        return jnp.mean((latents_ND - stop(quantized_ND)) ** 2)
    return jnp.mean((quantized_ND - stop(latents_ND)) ** 2) + 1.0 * jnp.mean((stop(quantized_ND) - latents_ND) ** 2)


def straight_through(latents, quantized):
    """Forward value of `quantized`, gradient of the identity into `latents`."""
    return latents + jax.lax.stop_gradient(quantized - latents)


def tiled_rows(latents_ND, nb_code, key):
    """K candidate codes from the batch: its first K vectors, or, with fewer than K, the batch tiled
    ceil(K/N) times plus N(0, (0.01/sqrt(D))^2) noise (torch's `_tile`). N is static, so is the branch."""
    count, width = latents_ND.shape
    if count >= nb_code:
        return latents_ND[:nb_code]
    repeats = -(-nb_code // count)
    tiled = jnp.tile(latents_ND, (repeats, 1))
    noise = jax.random.normal(key, tiled.shape, latents_ND.dtype) * (0.01 / math.sqrt(width))
    return (tiled + noise)[:nb_code]


def ema_init(latents_ND, nb_code, key):
    """The state torch builds on its first training forward: codebook from the batch, sums = codebook, counts = 1."""
    codebook_KD = tiled_rows(jax.lax.stop_gradient(latents_ND), nb_code, key)
    return {
        "codebook": codebook_KD,
        "code_sum": codebook_KD,
        "code_count": jnp.ones((nb_code,), latents_ND.dtype),
    }


def ema_update(stats, latents_ND, ids_N, mu, key):
    """One EMA step with code reset (QuantizeEMAReset.update_codebook), returning the new state.

    Codes whose decayed count falls below 1 are replaced by batch vectors (`tiled_rows`, the only use of
    `key`); their sum and count are not reset, as in the original. `where` instead of torch's
    usage*mean + (1-usage)*rand keeps a NaN from 0/0 in a long-dead code's mean out of the codebook, the only
    case where the two differ.
    """
    latents_ND = jax.lax.stop_gradient(latents_ND)
    nb_code = stats["codebook"].shape[0]
    onehot_NK = jax.nn.one_hot(ids_N, nb_code, dtype=latents_ND.dtype)
    batch_sum_KD = jnp.matmul(onehot_NK.T, latents_ND, precision=_HIGHEST)
    batch_count_K = jnp.sum(onehot_NK, axis=0)
    code_sum = mu * stats["code_sum"] + (1.0 - mu) * batch_sum_KD
    code_count = mu * stats["code_count"] + (1.0 - mu) * batch_count_K
    used_K1 = (code_count >= 1.0)[:, None]
    codebook = jnp.where(used_K1, code_sum / code_count[:, None], tiled_rows(latents_ND, nb_code, key))
    return {"codebook": codebook, "code_sum": code_sum, "code_count": code_count}
