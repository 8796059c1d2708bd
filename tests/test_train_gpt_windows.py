"""The body GPT's sequences and window plans, and what windowed training teaches the sliding-window sampler."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from t2mjax import gpt
from t2mjax.nn import sampling
from t2mjax.data import transforms
from t2mjax.testing.configs import tiny_gpt
from tests.numpy_init import random_variables
from tests.reference import gpt_objective as reference
from train import gpt_objective, optim, steps

pytestmark = pytest.mark.torch

CFG = tiny_gpt()  # block 12: 11 input tokens after the condition
STANDARD = gpt_objective.GPTObjective(edge_drop_prob=1 / 3)  # the published rule, applied to raw rows
WINDOWED = gpt_objective.GPTObjective(pkeep=-1, windowed=True, window=4, fresh_start_prob=0.25, caption_drop_prob=0.5)


def _plan_np(key, batch, objective, training=True):
    plan = gpt_objective.draw_plan(jax.random.key(key), batch, CFG, objective, training)
    return {k: np.asarray(v) for k, v in plan.items()}


def _batch(rows, lengths, seed=0, has_end=None):
    rng = np.random.default_rng(seed)
    tokens = np.zeros((len(rows), max(len(r) for r in rows)), np.int32)
    for index, row in enumerate(rows):
        tokens[index, :len(row)] = row
    batch = {"ids": jnp.asarray(tokens), "length": jnp.asarray(lengths, jnp.int32),
             "cond": jnp.asarray(rng.standard_normal((len(rows), CFG.clip_dim)).astype(np.float32))}
    if has_end is not None:
        batch["has_end"] = jnp.asarray(has_end)
    return batch


@pytest.mark.slow
def test_sequences_are_the_dataset_rows():
    rng = np.random.default_rng(4)
    lengths = rng.integers(0, 40, 64)
    batch = _batch(list(rng.integers(0, CFG.num_vq, (len(lengths), 40))), lengths, has_end=rng.random(64) < 0.7)
    for objective, key in ((STANDARD, 0), (WINDOWED, 1)):
        plan = _plan_np(key, batch, objective)
        target, weight = gpt_objective.build_sequences(batch["ids"], plan["length"], plan["offset"],
                                                       plan["context"], plan["has_end"], CFG)
        for b in range(len(lengths)):
            has_end = bool(plan["has_end"][b])
            expected = reference.target_sequence(np.asarray(batch["ids"])[b], plan["length"][b], plan["offset"][b],
                                                 CFG.num_vq, CFG.block_size, has_end)
            np.testing.assert_array_equal(np.asarray(target)[b], expected)
            stop = min(plan["length"][b] - plan["offset"][b] + int(has_end), CFG.block_size)
            np.testing.assert_array_equal(np.flatnonzero(np.asarray(weight)[b]), np.arange(plan["context"][b], stop))


def test_data_layer_rows_are_the_targets_as_they_are():
    """t2mjax.data's TokenRow rows (END and PAD already written, has_end False for crops) feed the objective:
    the published plan's targets are the rows themselves, and the loss skips PAD and a crop's last slot."""
    row = transforms.TokenRow({"a": np.arange(30) % CFG.num_vq, "b": np.arange(5)}, CFG.block_size, CFG.end_id,
                              CFG.pad_id)
    rng = np.random.default_rng(0)
    elements = [row.random_map({"clip_id": clip, "clip": 0, "segments": np.array([[0, 4 * n]]), "captions": ("x",)},
                               rng) for clip, n in (("a", 30), ("b", 5)) for _ in range(4)]
    batch = {"ids": jnp.asarray(np.stack([e["ids"] for e in elements])),
             "length": jnp.asarray([e["length"] for e in elements]),
             "has_end": jnp.asarray([e["has_end"] for e in elements]), "cond": jnp.zeros((len(elements), CFG.clip_dim))}
    assert not all(e["has_end"] for e in elements)
    plan = _plan_np(0, batch, gpt_objective.GPTObjective(), training=False)
    target, weight = gpt_objective.build_sequences(batch["ids"], plan["length"], plan["offset"], plan["context"],
                                                   plan["has_end"], CFG)
    np.testing.assert_array_equal(np.asarray(target), np.asarray(batch["ids"]))
    np.testing.assert_array_equal(np.asarray(weight), np.asarray(batch["ids"]) != CFG.pad_id)


@pytest.mark.slow
def test_plans_follow_the_published_and_windowed_rules():
    lengths = np.full(4000, 40)
    batch = _batch([np.arange(40) % CFG.num_vq] * len(lengths), lengths)
    plan = _plan_np(0, batch, STANDARD)
    head, tail = plan["offset"] == 1, plan["length"] == 39
    assert not np.any(head & tail) and np.all(plan["context"] == 0)
    np.testing.assert_allclose([head.mean(), tail.mean()], [1 / 6, 1 / 6], atol=0.02)  # 1/3 drop, half each end
    np.testing.assert_allclose(plan["keep"].mean(), 0.5, atol=0.01)
    assert np.all(plan["random"] < CFG.num_vq) and not plan["drop_caption"].any()

    plan = _plan_np(1, batch, WINDOWED)
    fresh = (plan["offset"] == 0) & (plan["context"] == 0)
    np.testing.assert_allclose(fresh.mean(), 0.25, atol=0.02)
    assert plan["context"].max() == WINDOWED.window and plan["context"][~fresh].min() == 1
    assert np.all(plan["offset"] + plan["context"] < plan["length"]) and plan["offset"].max() >= 35
    np.testing.assert_allclose(plan["drop_caption"].mean(), 0.5, atol=0.03)
    # pkeep = -1: one pkeep ~ U(0, 1) per batch, the same for all its rows, another for the next batch
    assert abs(plan["keep"][:2000].mean() - plan["keep"][2000:].mean()) < 0.02
    rates = [_plan_np(k, batch, WINDOWED)["keep"].mean() for k in range(2, 8)]
    assert np.ptp(rates) > 0.2

    held_out = _plan_np(2, batch, STANDARD, training=False)
    assert held_out["keep"].all() and not held_out["offset"].any() and np.all(held_out["length"] == 40)


@pytest.mark.slow  # trains
def test_windowed_training_teaches_what_the_sliding_sampler_asks():
    """A cycle of 7 codes in rows of 200 (far longer than the 11-token block): trained on windows, the model
    continues the cycle through the sampler's refills (each re-prefill starts the context mid-cycle at position 1).
    No fresh starts: a zero caption cannot tell which phase a row starts in."""
    period, rows = 7, 8
    phases = np.arange(rows) % period
    tokens = np.stack([(np.arange(200) + phase) % period for phase in phases]).astype(np.int32)
    batch = {"ids": jnp.asarray(tokens), "length": jnp.full((rows,), 200, jnp.int32),
             "cond": jnp.zeros((rows, CFG.clip_dim), jnp.float32)}
    objective = gpt_objective.GPTObjective(pkeep=1.0, windowed=True, window=4, fresh_start_prob=0.0)
    tcfg = steps.GPTTrainConfig(objective, optim.OptimConfig(lr=3e-3, b1=0.9, b2=0.99, weight_decay=0.0))
    state = steps.init_gpt_state(jax.random.key(0), CFG, tcfg, random_variables(gpt.abstract(CFG), std=0.02)["params"])
    train_step = steps.make_gpt_train_step(CFG, tcfg)
    for index in range(150):
        state, metrics = train_step(state, batch, jax.random.key(index))
    held_out = steps.make_gpt_eval_step(CFG, tcfg)(state, batch, jax.random.key(10**6))
    assert float(held_out["token_accuracy"]) > 0.95

    options = sampling.SamplerOptions(max_tokens=30, min_tokens=30, greedy=True, window=4)
    prefix = jnp.asarray(tokens[:, :4])
    out = gpt.continue_sample({"params": state["params"]}, CFG, batch["cond"], prefix, 4, jax.random.key(0), options)
    expected = (np.arange(4, 34)[None, :] + phases[:, None]) % period
    assert np.mean(np.asarray(out.ids) == expected) > 0.95  # 30 tokens: four refills of the window
