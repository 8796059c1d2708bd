"""The body GPT against the PyTorch reference written from T2M_GPT_SPEC.md: layout, logits, KV cache."""

import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import torch

from convert.gpt import convert_state_dict
from t2mjax import gpt
from tests.conftest import SHARED
from tests.reference import gpt as reference

CFG = gpt.tiny_config()
SPEC = SHARED / "docs" / "T2M_GPT_SPEC.md"


def build(cfg, seed=0, weight_std=0.02):
    model = reference.randomize_(reference.from_config(cfg), seed, weight_std)
    params, inferred, _ = convert_state_dict(reference.state_dict_numpy(model), cfg.n_head)
    assert inferred == cfg
    return model, params


def reference_logits(model, cond, ids):
    with torch.no_grad():
        return model(torch.from_numpy(np.asarray(ids, np.int64)), torch.from_numpy(cond)).numpy()


@pytest.fixture(scope="module", autouse=True)
def single_torch_thread():
    """The reference's small forwards run far faster on one thread, above all on a shared 2-core machine."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="module")
def tiny():
    return build(CFG, seed=1, weight_std=0.1)


def random_inputs(cfg, batch, length, seed, highest=None):
    rng = np.random.default_rng(seed)
    cond = rng.normal(size=(batch, cfg.clip_dim)).astype(np.float32)
    ids = rng.integers(0, (cfg.pad_id if highest is None else highest) + 1, size=(batch, length))
    return cond, ids.astype(np.int32)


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


def test_logits_match_reference_seed_config():
    cfg = gpt.SEED_CONFIG
    model, params = build(cfg, seed=2)
    cond, ids = random_inputs(cfg, 2, cfg.max_context, seed=3)
    got = np.asarray(gpt.logits(params, cfg, cond, ids))
    np.testing.assert_allclose(got, reference_logits(model, cond, ids), atol=1e-4, rtol=0)


def test_cached_steps_equal_full_forward(tiny):
    _, params = tiny
    cond, ids = random_inputs(CFG, 2, CFG.max_context, seed=4)
    full = np.asarray(gpt.logits(params, CFG, cond, ids))
    step = gpt.step
    cache = gpt.init_cache(CFG, 2)
    stepped = []
    for position in range(CFG.block_size):  # position 0 is the condition, then one token at a time
        token = ids[:, position - 1] if position else np.zeros(2, np.int32)
        logits, cache = step(params, CFG, jnp.asarray(token), cache, position, jnp.asarray(cond))
        stepped.append(np.asarray(logits))
    np.testing.assert_allclose(np.stack(stepped, 1), full, atol=1e-5, rtol=0)

    prefix = 4
    logits, cache = gpt.prefill(params, CFG, jnp.asarray(cond), jnp.asarray(ids[:, :prefix]), gpt.init_cache(CFG, 2))
    np.testing.assert_allclose(np.asarray(logits), full[:, : prefix + 1], atol=1e-5, rtol=0)
    for position in range(prefix + 1, CFG.block_size):
        logits, cache = step(params, CFG, jnp.asarray(ids[:, position - 1]), cache, position, jnp.asarray(cond))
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
    assert gpt.tokens_for_frames(600) == 150
    assert gpt.tokens_for_frames(601) == 151


def test_bad_inputs_raise(tiny):
    _, params = tiny
    cond, ids = random_inputs(CFG, 2, 3, seed=6)
    with pytest.raises(ValueError, match=r"cond: expected shape \[B, clip_dim\] = \[B, 24\]"):
        gpt.logits(params, CFG, cond[:, :10], ids)
    with pytest.raises(ValueError, match="cond: expected shape"):
        gpt.logits(params, CFG, cond[0], ids)
    with pytest.raises(ValueError, match="cond: contains NaN"):
        gpt.logits(params, CFG, np.full_like(cond, np.nan), ids)
    with pytest.raises(ValueError, match=r"ids: values must be in \[0, 17\], got min 0, max 18"):
        gpt.logits(params, CFG, cond, np.where(ids == ids[0, 0], 18, 0))
    with pytest.raises(ValueError, match=r"ids: values must be in \[0, 17\], got min -1"):
        gpt.logits(params, CFG, cond, -np.ones_like(ids))
    with pytest.raises(ValueError, match="ids: 12 tokens do not fit; at most 11"):
        gpt.logits(params, CFG, cond, np.zeros((2, 12), np.int32))
    with pytest.raises(ValueError, match="ids: expected shape"):
        gpt.logits(params, CFG, cond, ids[:1])
    with pytest.raises(ValueError, match="integer dtype"):
        gpt.logits(params, CFG, cond, ids.astype(np.float32))
