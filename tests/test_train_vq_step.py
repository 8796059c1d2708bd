"""The VQ-VAE objective and training step against a PyTorch reference of the same recipe (tests/reference/)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import torch

from convert.vq import convert_state_dict
from t2mjax.geometry import motion
from tests.reference import vq_objective as reference
from tests.reference.vq import ReferenceVQVAE
from train import optim, steps, vq_objective

pytestmark = pytest.mark.torch

TINY = dict(input_width=310, nb_code=32, code_dim=16, width=24, depth=2)
LOSS_ATOL, GRAD_ATOL = 1e-5, 1e-4  # the bounds
# Exercises every part of the schedule in three updates: two warm-up updates, then a milestone after one.
OPTIM = optim.OptimConfig(lr=1e-3, b1=0.9, b2=0.99, weight_decay=0.01, warm_up_iter=3, milestones=(1,), gamma=0.5,
                          grad_clip=0.004)


def _active_dims(seed=0):
    rng = np.random.default_rng(seed)
    return np.sort(rng.choice(motion.NUM_FEATURES, 310, replace=False))


def _tree_from_torch(named, like_state):
    """A torch {name: tensor} of parameter-shaped values (grads, weights) as the JAX params tree."""
    state = {k: (named[k] if k in named else v).detach().numpy() for k, v in like_state.items()}
    return convert_state_dict(state)[0]["params"]


@pytest.fixture(scope="module")
def pair():
    torch.manual_seed(0)
    ref = ReferenceVQVAE(**TINY)
    variables, cfg = convert_state_dict({k: v.numpy() for k, v in ref.state_dict().items()})
    tcfg = steps.VQTrainConfig(vq_objective.VQObjective(vq_objective.position_dims(310, _active_dims())), OPTIM)
    rng = np.random.default_rng(1)
    # 4 x 48 frames = 48 latents > nb_code: the first-batch codebook and the resets are the batch's first rows
    # (no noise), and the other rows keep a distance to their code (the commitment term is not zero).
    batches = [rng.standard_normal((4, 48, 310)).astype(np.float32) for _ in range(3)]
    return ref, variables, cfg, tcfg, batches


def test_position_dims_follow_the_layouts():
    assert vq_objective.position_dims(263) == tuple(range(4, 67))  # HumanML3D: 21 joints x 3 after the root's 4
    assert vq_objective.position_dims(369) == tuple(range(5, 95))
    active = _active_dims()
    dims = vq_objective.position_dims(310, active)
    assert [int(active[i]) for i in dims] == [d for d in active if 5 <= d < 95]
    with pytest.raises(ValueError, match="active_dims: 300 entries, but the VQ input is 310"):
        vq_objective.position_dims(310, active[:300])
    with pytest.raises(ValueError, match="input_width: 310 is not 263"):
        vq_objective.position_dims(310)
    with pytest.raises(ValueError, match="VQObjective.recons_loss"):
        vq_objective.VQObjective((1,), recons_loss="huber")
    with pytest.raises(ValueError, match="OptimConfig.milestones: must be ascending"):
        optim.OptimConfig(lr=1e-3, b1=0.9, b2=0.99, weight_decay=0.0, milestones=(5, 2))


@pytest.mark.slow
def test_one_step_loss_and_gradients_match_torch(pair):
    ref, variables, cfg, tcfg, batches = pair
    x = batches[0]
    state = steps.init_vq_state(jax.random.key(0), cfg, tcfg, first_motion_BTC=x, variables=variables)
    loss_and_grads = jax.jit(jax.value_and_grad(vq_objective.vq_loss, has_aux=True), static_argnums=(2, 3))
    (loss, (terms, stats)), grads = loss_and_grads(state["params"], state["vq_stats"], cfg, tcfg.objective,
                                                   jnp.asarray(x), jax.random.key(1))

    torch_model = ReferenceVQVAE(**TINY)
    torch_model.load_state_dict(ref.state_dict(), strict=True)
    torch_loss, torch_terms = reference.vq_loss(torch_model, torch.from_numpy(x), tcfg.objective.position_dims)
    torch_loss.backward()
    torch_grads = {name: p.grad for name, p in torch_model.named_parameters()}

    np.testing.assert_allclose(float(loss), float(torch_loss.detach()), atol=LOSS_ATOL, rtol=0)
    for name in ("recon", "commit", "position", "perplexity"):
        np.testing.assert_allclose(float(terms[name]), float(torch_terms[name].detach()), atol=LOSS_ATOL, rtol=1e-5)
    assert float(terms["commit"]) > 0  
    jax.tree_util.tree_map(lambda a, b: np.testing.assert_allclose(a, b, atol=GRAD_ATOL, rtol=0),
                           grads, _tree_from_torch(torch_grads, torch_model.state_dict()))
    assert max(float(jnp.max(jnp.abs(g))) for g in jax.tree_util.tree_leaves(grads)) > 1e-3  # not all ~0
    quantizer = torch_model.vqvae.quantizer
    for name, value in (("codebook", quantizer.codebook), ("code_sum", quantizer.code_sum),
                        ("code_count", quantizer.code_count)):
        np.testing.assert_allclose(np.asarray(stats[name]), value.detach().numpy(), atol=1e-5, rtol=0)


@pytest.mark.slow
def test_three_jitted_steps_match_torch_adamw_with_warm_up_decay_and_clipping(pair):
    ref, variables, cfg, tcfg, batches = pair
    state = steps.init_vq_state(jax.random.key(0), cfg, tcfg, first_motion_BTC=batches[0], variables=variables)
    train_step = steps.make_vq_train_step(cfg, tcfg)

    torch_model = ReferenceVQVAE(**TINY)
    torch_model.load_state_dict(ref.state_dict(), strict=True)
    ocfg = tcfg.optim
    optimizer = reference.adamw(torch_model, ocfg.lr, (ocfg.b1, ocfg.b2), ocfg.weight_decay)
    rates = reference.scripted_learning_rates(3, ocfg.lr, ocfg.warm_up_iter, ocfg.milestones, ocfg.gamma)
    for index, x in enumerate(batches):
        loader_batch = {"features": x, "clip": np.arange(4), "caption": np.array(["a walk"] * 4)}  # vq_loader's keys
        state, metrics = train_step(state, loader_batch, jax.random.key(10 + index))
        torch_loss, _ = reference.vq_loss(torch_model, torch.from_numpy(x), tcfg.objective.position_dims)
        grads = reference.update(torch_model, optimizer, torch_loss, rates[index], grad_clip=ocfg.grad_clip)
        np.testing.assert_allclose(float(metrics["loss"]), float(torch_loss.detach()), atol=LOSS_ATOL, rtol=0)
        np.testing.assert_allclose(float(metrics["lr"]), rates[index], rtol=1e-6)
        norm = float(torch.sqrt(sum((g**2).sum() for g in grads.values())))
        np.testing.assert_allclose(float(metrics["grad_norm"]), norm, rtol=1e-4)
        assert norm > ocfg.grad_clip  # so the clipping acts
    assert int(state["step"]) == 3
    jax.tree_util.tree_map(lambda a, b: np.testing.assert_allclose(a, b, atol=2e-5, rtol=0),
                           state["params"], _tree_from_torch(dict(torch_model.named_parameters()),
                                                             torch_model.state_dict()))
    np.testing.assert_allclose(np.asarray(state["vq_stats"]["codebook"]),
                               torch_model.vqvae.quantizer.codebook.numpy(), atol=1e-5, rtol=0)


@pytest.mark.parametrize("warm_up_iter, milestones, gamma", [(5, (3, 5), 0.5), (0, (2,), 0.05), (1, (), 0.1)])
def test_schedule_is_the_torch_loops(warm_up_iter, milestones, gamma):
    ocfg = optim.OptimConfig(lr=2e-4, b1=0.9, b2=0.99, weight_decay=0.0, warm_up_iter=warm_up_iter,
                             milestones=milestones, gamma=gamma)
    rates = reference.scripted_learning_rates(14, ocfg.lr, warm_up_iter, milestones, gamma)
    np.testing.assert_allclose(np.asarray(jax.vmap(lambda n: optim.learning_rate(ocfg, n))(jnp.arange(14))),
                               rates, rtol=1e-6)


def test_bad_batches_fail_naming_the_field(pair):
    _, variables, cfg, tcfg, batches = pair
    state = steps.init_vq_state(jax.random.key(0), cfg, tcfg, first_motion_BTC=batches[0], variables=variables)
    train_step = steps.make_vq_train_step(cfg, tcfg)
    with pytest.raises(ValueError, match=r"batch\['features'\]: T = 30 must be a positive multiple of 4"):
        train_step(state, {"features": jnp.zeros((4, 30, 310))}, jax.random.key(0))
    with pytest.raises(ValueError, match=r"batch\['features'\]: expected shape \[B, T, 310\]"):
        train_step(state, {"features": jnp.zeros((4, 32, 263))}, jax.random.key(0))
