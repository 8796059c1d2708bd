"""The body GPT against the PyTorch reference written from T2M_GPT_SPEC.md: layout, logits, KV cache."""

import re

import jax.numpy as jnp
import numpy as np
import pytest
import torch

from t2mjax import gpt
from t2mjax.testing.configs import tiny_gpt
from tests.conftest import SHARED
from tests.gpt_helpers import build, random_inputs, reference_logits
from tests.reference import gpt as reference

pytestmark = pytest.mark.torch

pytestmark = pytest.mark.usefixtures("single_torch_thread")
CFG = tiny_gpt()
SPEC = SHARED / "docs" / "T2M_GPT_SPEC.md"


@pytest.fixture(scope="module")
def tiny():
    return build(CFG, seed=1, weight_std=0.1)


def spec_listing():
    """(key, shape) pairs of the spec's Appendix A, in order."""
    text = SPEC.read_text().split("## Appendix A", 1)[1]
    pairs = re.findall(r"^(trans_\S+)\s+\(([\d, ]+)\)\s*$", text, flags=re.M)
    return [(key, tuple(int(n) for n in shape.replace(" ", "").split(",") if n)) for key, shape in pairs]


def test_reference_state_dict_is_the_spec_listing():
    listing = spec_listing()
    model = reference.from_config(gpt.SEED_CONFIG)
    got = [(key, tuple(value.shape)) for key, value in model.state_dict().items()]
    assert len(listing) == 144
    assert got == listing


def test_sinusoid_check_value_and_reference_table():
    table = gpt.sinusoid_table(51, 512)
    np.testing.assert_allclose(table[1, :4], [0.84147096, 0.54030234, 0.82185620, 0.56969506], atol=1e-7, rtol=0)
    torch_table = reference.PositionEmbedding(51, 512).embed[:, 0].numpy()
    np.testing.assert_allclose(table, torch_table, atol=1e-5, rtol=0)


@pytest.mark.parametrize("length", [0, 1, 5, CFG.max_context])
def test_logits_match_reference_tiny(tiny, length):
    model, params = tiny
    cond, ids = random_inputs(CFG, 3, length, seed=length)  # END and PAD appear as inputs too
    want = reference_logits(model, cond, ids) if length else reference_logits_empty(model, cond)
    got = np.asarray(gpt.logits(params, CFG, cond, ids))
    assert got.shape == (3, length + 1, CFG.num_vq + 1)
    np.testing.assert_allclose(got, want, atol=1e-4, rtol=0)


def reference_logits_empty(model, cond):
    with torch.no_grad():
        return model([], torch.from_numpy(cond)).numpy()


@pytest.mark.slow
def test_logits_match_reference_seed_config():
    cfg = gpt.SEED_CONFIG
    model, params = build(cfg, seed=2)
    cond, ids = random_inputs(cfg, 2, cfg.max_context, seed=3)
    got = np.asarray(gpt.logits(params, cfg, cond, ids))
    np.testing.assert_allclose(got, reference_logits(model, cond, ids), atol=1e-4, rtol=0)


@pytest.mark.slow
def test_cached_steps_equal_full_forward(tiny):
    _, params = tiny
    cond, ids = random_inputs(CFG, 2, CFG.max_context, seed=4)
    full = np.asarray(gpt.logits(params, CFG, cond, ids))
    # Position 0 (the condition) by a prefill of no tokens, then one token at a time.
    logits, cache = gpt.prefill(params, CFG, jnp.asarray(cond), jnp.zeros((2, 0), jnp.int32), gpt.init_cache(CFG, 2))
    stepped = [np.asarray(logits[:, 0])]
    for position in range(1, CFG.block_size):
        logits, cache = gpt.step(params, CFG, jnp.asarray(ids[:, position - 1]), cache, position)
        stepped.append(np.asarray(logits))
    np.testing.assert_allclose(np.stack(stepped, 1), full, atol=1e-5, rtol=0)

    prefix = 4
    logits, cache = gpt.prefill(params, CFG, jnp.asarray(cond), jnp.asarray(ids[:, :prefix]), gpt.init_cache(CFG, 2))
    np.testing.assert_allclose(np.asarray(logits), full[:, : prefix + 1], atol=1e-5, rtol=0)
    for position in range(prefix + 1, CFG.block_size):
        logits, cache = gpt.step(params, CFG, jnp.asarray(ids[:, position - 1]), cache, position)
        np.testing.assert_allclose(np.asarray(logits), full[:, position], atol=1e-5, rtol=0)


def test_config_round_trip_and_validation():
    assert gpt.GPTConfig.from_dict(CFG.to_dict()) == CFG
    assert (CFG.end_id, CFG.pad_id, CFG.num_blocks, CFG.max_context) == (16, 17, 4, 11)
    with pytest.raises(ValueError, match="n_head"):
        gpt.GPTConfig(embed_dim=30, n_head=4)
    with pytest.raises(ValueError, match="num_layers"):
        gpt.GPTConfig(num_layers=0)
    with pytest.raises(ValueError, match="unknown fields"):
        gpt.GPTConfig.from_dict({**CFG.to_dict(), "heads": 3})
