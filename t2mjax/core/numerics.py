"""Small numeric helpers shared by the metrics, the losses and the models."""

import jax.numpy as jnp
import optax


def safe_norm(vectors, axis=-1):
    """|v| over `axis`, with a zero (not NaN) gradient at v = 0 (optax.safe_norm with no floor)."""
    return optax.safe_norm(vectors, 0.0, axis=axis)


def smooth_norm(vectors, floor, axis=-1, keepdims=False):
    """sqrt(|v|^2 + floor^2) over `axis`: within `floor` of |v|, its gradient finite and bounded everywhere (v = 0
    included), and never 0, so it can divide."""
    return jnp.sqrt(jnp.sum(vectors * vectors, axis=axis, keepdims=keepdims) + floor * floor)


def masked_mean(values, mask, axis=None):
    """Mean of `values` where `mask` holds, over `axis`; 0 (not NaN) where nothing is selected."""
    mask = jnp.broadcast_to(mask, values.shape).astype(values.dtype)
    total = jnp.sum(values * mask, axis=axis)
    count = jnp.sum(mask, axis=axis)
    return jnp.where(count > 0, total / jnp.maximum(count, 1.0), 0.0)
