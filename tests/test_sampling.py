"""The sampling loop: with fake step functions (pure loop logic), then with the GPT against the reference."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.stats
import torch

from t2mjax import gpt
from t2mjax.nn.sampling import SamplerOptions, choose_tokens, row_keys, sample_loop
from t2mjax.testing.configs import tiny_gpt
from tests.gpt_helpers import build, reference_logits

pytestmark = pytest.mark.torch

pytestmark = pytest.mark.usefixtures("single_torch_thread")

ALPHA = 1e-3  # significance level of the distribution tests; seeds are fixed, so results are reproducible

# ---------------------------------------------------------------------------------------------------------
# Fake model: 7 codes (0..6), END = 7, PAD = 8.

CODES, END, PAD = 7, 7, 8


def one_hot_logits(top_B, scale=10.0):
    return scale * jax.nn.one_hot(top_B, CODES + 1)


def run_fake(step_fn, first_logits, options, batch, refill_fn=None, max_context=100, context=None, cache=0):
    context = jnp.zeros((batch, 0), jnp.int32) if context is None else context
    refill_fn = refill_fn or (lambda context_BW, cache: (jnp.zeros((batch, CODES + 1)), cache))
    run = jax.jit(functools.partial(
        sample_loop, step_fn, refill_fn, options=options, max_context=max_context, end_id=END, pad_id=PAD
    ))
    return run(first_logits, cache, jax.random.key(0), context_BP=context)


def test_rows_stop_at_their_own_end_and_are_padded():
    # Position p proposes code p % 7, except that row r proposes END at position end_at[r].
    end_at = jnp.array([2, 5, 99])

    def step_fn(token_B, cache, position):
        top_B = jnp.where(position == end_at, END, position % CODES)
        return one_hot_logits(top_B), cache + 1

    options = SamplerOptions(max_tokens=10, greedy=True)
    output, calls = run_fake(step_fn, one_hot_logits(jnp.zeros(3, jnp.int32)), options, batch=3)
    expected = np.array([
        [0, 1] + [PAD] * 8,
        [0, 1, 2, 3, 4] + [PAD] * 5,
        [0, 1, 2, 3, 4, 5, 6, 0, 1, 2],
    ])
    np.testing.assert_array_equal(output.ids, expected)
    np.testing.assert_array_equal(output.lengths, [2, 5, 10])
    assert int(output.steps) == 10
    assert int(calls) == 9  # no model call after the last token


def test_loop_exits_early_when_every_row_ended():
    end_at = jnp.array([2, 5, 3])

    def step_fn(token_B, cache, position):
        return one_hot_logits(jnp.where(position == end_at, END, position % CODES)), cache + 1

    output, calls = run_fake(step_fn, one_hot_logits(jnp.zeros(3, jnp.int32)), SamplerOptions(max_tokens=40, greedy=True), 3)
    assert int(output.steps) == 6  # token 5 was row 1's END; then all rows are done
    assert int(calls) == 5
    np.testing.assert_array_equal(output.lengths, [2, 5, 3])
    assert np.all(np.asarray(output.ids)[:, 5:] == PAD)


def test_min_tokens_forbids_end_until_the_length():
    def step_fn(token_B, cache, position):
        logits = one_hot_logits(jnp.full(token_B.shape, END)) + one_hot_logits(jnp.full(token_B.shape, 3), 5.0)
        return logits, cache

    first = one_hot_logits(jnp.full((2,), END)) + one_hot_logits(jnp.full((2,), 3), 5.0)
    output, _ = run_fake(step_fn, first, SamplerOptions(max_tokens=8, min_tokens=4, greedy=True), batch=2)
    np.testing.assert_array_equal(output.lengths, [4, 4])
    np.testing.assert_array_equal(output.ids, [[3, 3, 3, 3] + [PAD] * 4] * 2)


def test_row_limits_stop_rows_early_without_changing_their_tokens():
    # Row 1 proposes END at position 3; limits cut rows 0 and 2 at 2 and 5 tokens. The loop runs 5 steps,
    # not max_tokens, and every row's tokens before its stop are those of the unlimited run.
    end_at = jnp.array([99, 3, 99])

    def step_fn(token_B, cache, position):
        return one_hot_logits(jnp.where(position == end_at, END, position % CODES)), cache + 1

    first = one_hot_logits(jnp.zeros(3, jnp.int32))
    options = SamplerOptions(max_tokens=12, greedy=True)
    free, _ = run_fake(step_fn, first, options, batch=3)
    run = jax.jit(functools.partial(sample_loop, step_fn, lambda c, cache: (jnp.zeros((3, CODES + 1)), cache),
                                    options=options, max_context=100, end_id=END, pad_id=PAD))
    limited, calls = run(first, 0, jax.random.key(0), context_BP=jnp.zeros((3, 0), jnp.int32),
                         limits_B=jnp.array([2, 9, 5]))
    np.testing.assert_array_equal(limited.lengths, [2, 3, 5])
    assert int(limited.steps) == 5 and int(calls) == 4
    for row, length in enumerate([2, 3, 5]):
        np.testing.assert_array_equal(limited.ids[row, :length], free.ids[row, :length])
        assert np.all(np.asarray(limited.ids[row, length:]) == PAD)


@pytest.mark.slow
def test_gpt_sample_limits_match_the_unlimited_prefix(smooth):
    _, params = smooth
    cond = conditions(CFG, 3, seed=4)
    options = SamplerOptions(max_tokens=CFG.max_context, min_tokens=CFG.max_context, window=5)
    full = gpt.sample(params, CFG, cond, jax.random.key(2), options)
    cut = gpt.sample(params, CFG, cond, jax.random.key(2), options, limits_B=np.array([1, 4, 7]))
    np.testing.assert_array_equal(cut.lengths, [1, 4, 7])
    for row, length in enumerate([1, 4, 7]):
        np.testing.assert_array_equal(cut.ids[row, :length], full.ids[row, :length])


def test_sliding_window_refill_schedule_and_context():
    # Step fake: the next code is (token + 1) % 7. Refill fake: it must get the last W tokens, and it
    # continues the count from the first of them, so a wrong context breaks the sequence.
    window, max_context, max_tokens = 2, 6, 12

    def step_fn(token_B, cache, position):
        log = cache["log"].at[cache["calls"]].set(position)
        return one_hot_logits((token_B + 1) % CODES), {"log": log, "calls": cache["calls"] + 1, "seen": cache["seen"]}

    def refill_fn(context_BW, cache):
        log = cache["log"].at[cache["calls"]].set(-1)
        new = {"log": log, "calls": cache["calls"] + 1, "seen": context_BW}
        return one_hot_logits((context_BW[:, 0] + window) % CODES), new

    cache = {"log": jnp.zeros(max_tokens, jnp.int32) - 9, "calls": jnp.int32(0), "seen": jnp.zeros((1, window), jnp.int32)}
    options = SamplerOptions(max_tokens=max_tokens, greedy=True, window=window)
    output, cache = run_fake(step_fn, one_hot_logits(jnp.zeros(1, jnp.int32)), options, 1, refill_fn, max_context, cache=cache)
    np.testing.assert_array_equal(output.ids[0], np.arange(max_tokens) % CODES)
    # Positions 1..6 fill the block (condition + 6 tokens); token 6 then does not fit: refill (-1) with
    # tokens 5 and 6 at positions 1..2, and stepping resumes at position 3.
    np.testing.assert_array_equal(cache["log"][:11], [1, 2, 3, 4, 5, 6, -1, 3, 4, 5, 6])
    np.testing.assert_array_equal(cache["seen"], [[5, 6]])


@pytest.mark.slow
def test_jit_matches_disable_jit():
    def step_fn(token_B, cache, position):
        return jnp.sin(token_B[:, None] * 1.3 + position + jnp.arange(CODES + 1)) * 3.0, cache

    first = jnp.zeros((4, CODES + 1))
    options = SamplerOptions(max_tokens=9, window=3)
    args = dict(options=options, max_context=5, end_id=END, pad_id=PAD, context_BP=jnp.zeros((4, 0), jnp.int32))
    refill_fn = lambda context_BW, cache: (jnp.cos(context_BW.sum(1, keepdims=True) + jnp.arange(CODES + 1)), cache)
    jitted, _ = jax.jit(functools.partial(sample_loop, step_fn, refill_fn, **args))(first, 0, jax.random.key(3))
    with jax.disable_jit():
        eager, _ = sample_loop(step_fn, refill_fn, first, 0, jax.random.key(3), **args)
    for got, want in zip(jitted, eager):
        np.testing.assert_array_equal(got, want)


def chi_square_pvalue(samples, probs):
    counts = np.bincount(np.asarray(samples).ravel(), minlength=len(probs))
    assert counts.sum() == np.asarray(samples).size
    probs = np.asarray(probs, np.float64)
    probs = probs / probs.sum()
    expected = probs * counts.sum()
    assert expected.min() >= 5, "too few draws per class for a chi-square test"
    return scipy.stats.chisquare(counts, expected).pvalue


@pytest.mark.slow
def test_temperature_top_k_top_p_distributions():
    logits_V = jnp.array([2.0, 1.5, 1.0, 0.2, -0.5, -1.0, 0.0, 0.5])
    logits_BV = jnp.tile(logits_V, (6000, 1))
    keys = row_keys(jax.random.key(11), len(logits_BV))
    draw = lambda **kw: np.asarray(choose_tokens(logits_BV, keys, SamplerOptions(**kw), 0, END))

    tempered = np.asarray(jax.nn.softmax(logits_V / 0.7))
    assert chi_square_pvalue(draw(temperature=0.7), tempered) > ALPHA
    assert chi_square_pvalue(draw(), tempered) < ALPHA  # the test can tell the temperatures apart

    top3 = draw(top_k=3)
    assert set(np.unique(top3)) == {0, 1, 2}
    assert chi_square_pvalue(top3, np.asarray(jax.nn.softmax(logits_V[:3]))[[0, 1, 2]]) > ALPHA

    probs = np.asarray(jax.nn.softmax(logits_V))
    order = np.argsort(-probs)
    cutoff = int(np.searchsorted(np.cumsum(probs[order]), 0.6)) + 1  # fewest classes reaching 0.6
    assert set(np.unique(draw(top_p=0.6))) == set(order[:cutoff].tolist())

    np.testing.assert_array_equal(draw(greedy=True), 0)


# ---------------------------------------------------------------------------------------------------------
# The GPT (tiny widths) against the reference's uncached sample() and full forward.

CFG = tiny_gpt()
LONG_CFG = tiny_gpt(block_size=51)  # tiny widths, the published block: 50 tokens after the condition


@pytest.fixture(scope="module")
def sharp():
    """Large weights: peaked logits, so greedy argmax margins are far above float rounding."""
    return build(CFG, seed=7, weight_std=0.3)


@pytest.fixture(scope="module")
def smooth():
    """Moderate weights: a spread-out first-step distribution for the statistical test."""
    return build(CFG, seed=8, weight_std=0.05)


@pytest.fixture(scope="module")
def long_model():
    return build(LONG_CFG, seed=9, weight_std=0.3)


def conditions(cfg, batch, seed):
    return np.random.default_rng(seed).normal(size=(batch, cfg.clip_dim)).astype(np.float32)


@pytest.mark.slow
def test_greedy_reproduces_reference_sample(sharp):
    model, params = sharp
    cond = conditions(CFG, 12, seed=0)
    options = SamplerOptions(max_tokens=CFG.max_context, greedy=True, window=5)
    output = gpt.sample(params, CFG, cond, jax.random.key(0), options)
    lengths = set()
    for row in range(len(cond)):
        try:
            want = model.sample(torch.from_numpy(cond[row : row + 1]))[0].numpy()
        except ValueError:  # END first: the original has no tokens to return
            want = np.zeros(0, np.int64)
        length = int(output.lengths[row])
        lengths.add(length)
        np.testing.assert_array_equal(np.asarray(output.ids[row, :length]), want)
        assert np.all(np.asarray(output.ids[row, length:]) == CFG.pad_id)
    assert len(lengths) > 1, "all rows had the same length: the per-row END test is vacuous"


@pytest.mark.slow
def test_fixed_key_is_deterministic(smooth):
    _, params = smooth
    cond = conditions(CFG, 6, seed=1)
    options = SamplerOptions(max_tokens=CFG.max_context, window=5)
    first = gpt.sample(params, CFG, cond, jax.random.key(5), options)
    again = gpt.sample(params, CFG, cond, jax.random.key(5), options)
    other = gpt.sample(params, CFG, cond, jax.random.key(6), options)
    np.testing.assert_array_equal(first.ids, again.ids)
    np.testing.assert_array_equal(first.lengths, again.lengths)
    assert not np.array_equal(first.ids, other.ids)


@pytest.mark.slow
def test_first_step_distribution_matches_softmax(smooth):
    model, params = smooth
    cond = conditions(CFG, 1, seed=2)
    probs = torch.softmax(torch.from_numpy(reference_logits_first(model, cond)).double(), -1).numpy()
    options = SamplerOptions(max_tokens=1, window=5)

    # Over many keys, one row each...
    keys = jax.random.split(jax.random.key(21), 3000)
    per_key = jax.vmap(lambda key: gpt.sample(params, CFG, cond, key, options).ids[0, 0])(keys)
    ids = np.asarray(per_key)
    firsts = np.where(ids == CFG.pad_id, CFG.end_id, ids)  # a first END is stored as PAD, length 0
    assert chi_square_pvalue(firsts, probs) > ALPHA
    assert chi_square_pvalue(firsts, np.full_like(probs, 1 / len(probs))) < ALPHA  # power: not uniform
    # ...and over many rows under one key (rows must be independent draws).
    output = gpt.sample(params, CFG, np.repeat(cond, 3000, 0), jax.random.key(22), options)
    rows = np.where(np.asarray(output.lengths) == 0, CFG.end_id, np.asarray(output.ids[:, 0]))
    assert chi_square_pvalue(rows, probs) > ALPHA


def reference_logits_first(model, cond):
    with torch.no_grad():
        return model([], torch.from_numpy(cond))[0, -1].numpy()


def window_start(index, cfg, window):
    """Where the context of the token at history index `index` starts (0 in the first block).

    The first block holds max_context tokens; token max_context is predicted from the full block and
    then forces a refill with the last `window` tokens; each later window grows to full the same way.
    """
    if index <= cfg.max_context:
        return 0
    period = cfg.max_context - window + 1
    return (index - cfg.max_context - 1) // period * period + cfg.max_context + 1 - window


def check_windows(model, cfg, cond_row, history, first_new, window):
    """Each new token equals the code argmax of a fresh reference forward over its window's context.

    Attention is causal, so one forward over a window's longest context gives the prediction for every
    token of that window: the token at history index i is predicted at position i - start.
    """
    by_start = {}
    for index in range(first_new, len(history)):
        by_start.setdefault(window_start(index, cfg, window), []).append(index)
    assert len(by_start) > 1 or len(history) <= cfg.max_context + 1
    for start, indices in by_start.items():
        context = history[start : indices[-1]]
        assert len(context) <= cfg.max_context
        logits = reference_logits(model, cond_row[None], context[None]) if len(context) else reference_logits_first(model, cond_row[None])[None, None]
        predicted = np.argmax(logits[0, np.asarray(indices) - start, : cfg.num_vq], axis=-1)
        np.testing.assert_array_equal(predicted, history[indices], err_msg=f"window starting at {start}")


@pytest.mark.slow
def test_600_frames_is_one_call_of_150_tokens_and_windows_match_fresh_forwards(long_model):
    model, params = long_model
    tokens = 600 // 4  # 600 frames at 4 frames per token
    cond = conditions(LONG_CFG, 2, seed=3)
    options = SamplerOptions(max_tokens=tokens, min_tokens=tokens, greedy=True, window=25)
    output = gpt.sample(params, LONG_CFG, cond, jax.random.key(0), options)
    assert output.ids.shape == (2, 150)
    np.testing.assert_array_equal(output.lengths, [150, 150])
    assert np.all(np.asarray(output.ids) < LONG_CFG.num_vq)
    for row in range(2):
        check_windows(model, LONG_CFG, cond[row], np.asarray(output.ids[row]), 0, 25)


@pytest.mark.slow
def test_cap_and_reinfer_continues_the_kept_tokens_under_a_new_caption(long_model):
    model, params = long_model
    cond_new = conditions(LONG_CFG, 2, seed=4)
    prefix = np.random.default_rng(5).integers(0, LONG_CFG.num_vq, size=(2, 40)).astype(np.int32)
    keep = 10
    options = SamplerOptions(max_tokens=60, min_tokens=60, greedy=True, window=25)
    output = gpt.continue_sample(params, LONG_CFG, cond_new, prefix, keep, jax.random.key(0), options)
    assert output.ids.shape == (2, 60)
    for row in range(2):
        history = np.concatenate([prefix[row, -keep:], np.asarray(output.ids[row])])
        check_windows(model, LONG_CFG, cond_new[row], history, keep, 25)


def test_sampler_options_are_checked(sharp):
    _, params = sharp
    cond = conditions(CFG, 2, seed=6)
    with pytest.raises(ValueError, match=r"options.window: 11 must be < max_context = 11"):
        gpt.sample(params, CFG, cond, jax.random.key(0), SamplerOptions(window=11))
    with pytest.raises(ValueError, match="options.window: 25"):
        gpt.sample(params, CFG, cond, jax.random.key(0), SamplerOptions(window=25))  # the published default needs block 51
    with pytest.raises(ValueError, match="min_tokens"):
        SamplerOptions(max_tokens=5, min_tokens=6)
    with pytest.raises(ValueError, match="temperature"):
        SamplerOptions(temperature=0.0)
    with pytest.raises(ValueError, match="top_k"):
        SamplerOptions(top_k=0)
    with pytest.raises(ValueError, match="top_p"):
        SamplerOptions(top_p=1.5)
