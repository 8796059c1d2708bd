"""The body GPT objective and training step against a PyTorch reference of the same loss (tests/reference/)."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import torch

from convert import gpt as convert_gpt
from t2mjax.testing.configs import tiny_gpt
from tests.reference import gpt as reference_gpt
from tests.reference import gpt_objective as reference
from train import gpt_objective, optim, steps

pytestmark = pytest.mark.torch

CFG = tiny_gpt()  # block 12: 11 input tokens after the condition
LOSS_ATOL, GRAD_ATOL = 1e-5, 1e-4  # the bounds
# The published objective on raw rows: pkeep 0.5 and the dataset's 1/3 head/tail drop.
STANDARD = gpt_objective.GPTObjective(edge_drop_prob=1 / 3)
WINDOWED = gpt_objective.GPTObjective(pkeep=-1, windowed=True, window=4, fresh_start_prob=0.25, caption_drop_prob=0.5)


def _reference_model(seed=0):
    return reference_gpt.randomize_(reference_gpt.from_config(CFG), seed)


def _jax_params(model):
    return convert_gpt.convert_state_dict(reference_gpt.state_dict_numpy(model), n_head=CFG.n_head)[0]["params"]


def _grad_tree(model):
    """The torch gradients in the JAX tree layout, through the converter (buffers passed through unchanged)."""
    state = model.state_dict()
    named = dict(model.named_parameters())
    values = {k: (named[k].grad if k in named and named[k].grad is not None else v).detach().numpy()
              for k, v in state.items()}
    return convert_gpt.convert_state_dict(values, n_head=CFG.n_head)[0]["params"]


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


def _random_rows(lengths, width, seed):
    rng = np.random.default_rng(seed)
    return [rng.integers(0, CFG.num_vq, width) for _ in lengths]


def _torch_loss(model, batch, plan):
    plan = {k: np.asarray(v) for k, v in plan.items()}
    return reference.gpt_loss(model, torch.from_numpy(np.array(batch["cond"])), np.asarray(batch["ids"]), plan,
                              CFG.num_vq, CFG.block_size)


CASES = {
    # lengths 11 (tokens + END fill the block), 10, 3 and 0 (only END is predicted)
    "standard": (STANDARD, [11, 10, 3, 0], None, 11, 0),
    # rows longer than the block, cut anywhere; two are crops of longer motions (no END after them)
    "windowed": (WINDOWED, [30, 17, 5, 2, 30, 30], [True, True, True, True, False, False], 30, 3),
}


@pytest.mark.slow
@pytest.mark.parametrize("case", sorted(CASES))
def test_loss_and_gradients_match_torch_given_the_same_plan(case):
    objective, lengths, has_end, width, key_seed = CASES[case]
    batch = _batch(_random_rows(lengths, width, seed=1), lengths, has_end=has_end)
    plan = gpt_objective.draw_plan(jax.random.key(key_seed), batch, CFG, objective)
    if case == "standard":
        assert set(np.asarray(plan["offset"]).tolist()) == {0, 1} or np.any(np.asarray(plan["length"]) < lengths)
    else:
        assert np.asarray(plan["context"]).max() > 0 and np.asarray(plan["drop_caption"]).any()
    assert 0 < np.asarray(plan["keep"]).mean() < 1

    model = _reference_model()
    params = _jax_params(model)
    (loss, metrics), grads = jax.jit(jax.value_and_grad(gpt_objective.plan_loss, has_aux=True), static_argnums=1)(
        params, CFG, batch, plan)
    torch_loss, hits, positions = _torch_loss(model, batch, plan)
    torch_loss.backward()
    np.testing.assert_allclose(float(loss), float(torch_loss.detach()), atol=LOSS_ATOL, rtol=0)
    assert int(metrics["positions"]) == positions
    np.testing.assert_allclose(float(metrics["token_accuracy"]), hits / positions, atol=1e-7)
    jax.tree_util.tree_map(lambda a, b: np.testing.assert_allclose(a, b, atol=GRAD_ATOL, rtol=0), grads,
                           _grad_tree(model))
    assert max(float(jnp.max(jnp.abs(g))) for g in jax.tree_util.tree_leaves(grads)) > 1e-2


@pytest.mark.slow
def test_jitted_step_is_plan_loss_then_torch_adamw():
    lengths = [11, 10, 3, 0]
    batch = _batch(_random_rows(lengths, 11, seed=2), lengths)
    tcfg = steps.GPTTrainConfig(STANDARD, dataclasses.replace(optim.GPT_OPTIM, grad_clip=0.5))
    model = _reference_model(seed=3)
    state = steps.init_gpt_state(jax.random.key(0), CFG, tcfg, params=_jax_params(model))
    key = jax.random.key(7)
    new_state, metrics = steps.make_gpt_train_step(CFG, tcfg)(state, batch, key)

    torch_loss, _, _ = _torch_loss(model, batch, gpt_objective.draw_plan(key, batch, CFG, STANDARD))
    ocfg = tcfg.optim
    optimizer = torch.optim.AdamW(model.parameters(), lr=ocfg.lr, betas=(ocfg.b1, ocfg.b2),
                                  weight_decay=ocfg.weight_decay)
    torch_loss.backward()
    norm = torch.nn.utils.clip_grad_norm_(model.parameters(), ocfg.grad_clip)
    optimizer.step()
    np.testing.assert_allclose(float(metrics["loss"]), float(torch_loss.detach()), atol=LOSS_ATOL, rtol=0)
    np.testing.assert_allclose(float(metrics["grad_norm"]), float(norm), rtol=1e-4)
    assert float(norm) > ocfg.grad_clip and int(new_state["step"]) == 1
    jax.tree_util.tree_map(lambda a, b: np.testing.assert_allclose(a, b, atol=1e-6, rtol=0),
                           new_state["params"], _jax_params(model))


def test_bad_batches_and_objectives_fail_naming_the_field():
    with pytest.raises(ValueError, match="GPTObjective.pkeep"):
        gpt_objective.GPTObjective(pkeep=1.5)
    with pytest.raises(ValueError, match="GPTObjective.window: 11 must be < block_size - 1 = 11"):
        steps.make_gpt_train_step(CFG, steps.GPTTrainConfig(gpt_objective.GPTObjective(windowed=True, window=11)))
    batch = _batch(_random_rows([3, 3], 5, seed=0), [3, 3])
    with pytest.raises(ValueError, match=r"batch\['cond'\]: expected \[B, clip_dim\] = \[2, 24\]"):
        gpt_objective.draw_plan(jax.random.key(0), dict(batch, cond=jnp.zeros((2, 7))), CFG, STANDARD)
    with pytest.raises(ValueError, match="batch: missing \\['length'\\]"):
        gpt_objective.draw_plan(jax.random.key(0), {"ids": batch["ids"], "cond": batch["cond"]}, CFG, STANDARD)
