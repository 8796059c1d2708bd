"""nn/decoder_reach on a decoder small enough to follow by hand: one upsampling block, one residual block."""

import numpy as np
import pytest

from t2mjax import vq
from t2mjax.nn import decoder_reach


def _by_hand(f):
    """Frame f of conv(k3) -> residual(d1) -> upsample x2 -> conv -> conv -> conv, walked back: each k = 3 conv
    with padding 1 widens the span by one on each side, the residual block by its dilation, the upsample halves."""
    lo, hi = f - 3, f + 3
    lo, hi = lo // 2, hi // 2
    return lo - 2, hi + 2


def test_a_small_decoders_span_is_the_hand_walk():
    cfg = vq.VQConfig(down_t=1, depth=1)
    assert decoder_reach.decoder_layers(cfg) == (("conv", 3, 1, 1), ("residual", 1), ("upsample", 2),
                                                 ("conv", 3, 1, 1), ("conv", 3, 1, 1), ("conv", 3, 1, 1))
    first_F, last_F = decoder_reach.token_span(cfg, 12)
    expected = np.array([_by_hand(f) for f in range(12)])
    np.testing.assert_array_equal(first_F, expected[:, 0])
    np.testing.assert_array_equal(last_F, expected[:, 1])
    # even frames reach 4 tokens back ((f - 3) // 2 - 2 against f // 2), odd frames 4 ahead
    assert decoder_reach.reach(cfg) == (4, 4)
    assert decoder_reach.final_frames(last_F, 4) == int(np.sum(last_F < 4))


def test_an_unknown_layer_kind_is_named():
    with pytest.raises(ValueError, match="layer: unknown kind 'pool'"):
        decoder_reach._inputs_of(("pool", 2), 0, 1)
