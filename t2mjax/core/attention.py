"""Scaled dot-product attention: the one implementation the CLIP tower, the body GPT and the controller share.

Axis letters: B batch, Q query positions, S key/value positions, H heads, E head width.
"""

import jax
from jaxtyping import Array, Float

def attend(query_BQHE: Float[Array, "B Q H E"], key_BSHE: Float[Array, "B S H E"],
           value_BSHE: Float[Array, "B S H E"], mask=None, is_causal=False) -> Float[Array, "B Q H E"]:
    """softmax(q k^T / sqrt(E)) v per head; `mask` (True = may attend) broadcasts to [B, H, Q, S].

    A query row whose mask is all False gets uniform weights (a finite mean of the values), never NaN; callers
    for whom such a row means "nothing to read" zero it themselves.
    """
    return jax.nn.dot_product_attention(query_BQHE, key_BSHE, value_BSHE, mask=mask, is_causal=is_causal)

