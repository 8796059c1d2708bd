"""export/draw.py in plain JAX (no export): its Threefry, fold_in, bits and Gumbel noise are jax.random's, bit for bit,
and its draw picks sampling.choose_tokens's token."""

import jax
import numpy as np
import pytest

from t2mjax.export import draw
from t2mjax.nn import sampling


@pytest.mark.parametrize("seed", [0, 7, 2 ** 31 + 5])
def test_raw_key_ops_are_jax_random_s(seed):
    key = jax.random.PRNGKey(seed)
    data = jax.random.key_data(key)
    np.testing.assert_array_equal(draw.fold_in(data, 3), jax.random.fold_in(key, 3))
    typed = jax.random.wrap_key_data(data)
    np.testing.assert_array_equal(draw.random_bits(data, 33), jax.random.bits(typed, (33,), np.uint32))
    np.testing.assert_array_equal(draw.gumbel(data, 40), jax.random.gumbel(typed, (40,)))


def test_draw_is_the_samplers_choice():
    options = sampling.SamplerOptions(temperature=0.8, top_k=5)
    rng = np.random.default_rng(0)
    for trial in range(12):
        logits = (3.0 * rng.standard_normal((2, 20))).astype(np.float32)
        keys = rng.integers(0, 2 ** 32, (2, 2), dtype=np.uint64).astype(np.uint32)
        round_index, num_tokens = trial % 3, trial % 6
        round_keys = sampling.fold_rows(sampling.fold_rows(sampling.row_keys(keys, 2), round_index), num_tokens)
        want = sampling.choose_tokens(logits, round_keys, options, num_tokens, 18)
        got = draw.draw(logits, keys, round_index, num_tokens, 0, options, 18)
        np.testing.assert_array_equal(got, want, err_msg=f"trial {trial}")
    with pytest.raises(ValueError, match="options.top_p: the ONNX draw supports"):
        draw.choose(logits, keys, sampling.SamplerOptions(top_p=0.9), 0, 0, 18)
