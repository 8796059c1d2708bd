"""The controller: GRU cell against torch, scan against a Python loop, padding, initial state, gradients."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import torch

from t2mjax import controller as ctrl
from t2mjax.testing.configs import tiny_controller

pytestmark = pytest.mark.torch

CFG = tiny_controller()
rollout_jit = jax.jit(ctrl.rollout, static_argnames=("cfg", "num_steps"))


def run(params, caption, waypoints, mask, T, num_steps=None, **starts):
    """(P, head, delta) cut to T frames, from one jitted scan of num_steps (default max_frames) steps."""
    out = rollout_jit(params, CFG, caption, waypoints, mask, T, num_steps=num_steps, **starts)
    return out.P[:, :T], out.head[:, :T], out.delta[:, :T]


def _inputs(cfg, batch=3, K=6, T=40, seed=0):
    rng = np.random.default_rng(seed)
    caption = rng.normal(size=(batch, cfg.caption_dim)).astype(np.float32)
    waypoints = np.zeros((batch, K, 3), np.float32)
    mask = np.zeros((batch, K), bool)
    for b in range(batch):
        count = [K, 3, 1][b % 3]
        frames = np.concatenate([[0], np.sort(rng.choice(np.arange(1, T), count - 1, replace=False))])
        waypoints[b, :count, 0] = frames
        waypoints[b, :count, 1:] = rng.normal(size=(count, 2)) * 2.0
        mask[b, :count] = True
    return caption, waypoints, mask


@pytest.fixture(scope="module")
def params():
    return ctrl.init(jax.random.PRNGKey(1), CFG)


def test_default_config_is_about_two_million_parameters():
    shapes = ctrl.abstract(ctrl.ControllerConfig())
    assert 1.8e6 <= ctrl.num_parameters(shapes) <= 2.2e6


def test_config_validation_and_round_trip():
    cfg = ctrl.ControllerConfig(hidden_dim=64)
    assert ctrl.ControllerConfig.from_dict(cfg.to_dict()) == cfg
    with pytest.raises(ValueError, match="hidden_dim"):
        ctrl.ControllerConfig(hidden_dim=0)
    with pytest.raises(ValueError, match="speed_scale"):
        ctrl.ControllerConfig(speed_scale=float("nan"))
    with pytest.raises(ValueError, match="unknown fields"):
        ctrl.ControllerConfig.from_dict({"hidden": 3})


def test_gru_cell_matches_torch():
    torch.manual_seed(0)
    reference = torch.nn.GRUCell(7, 5)
    x, h = torch.randn(4, 7), torch.randn(4, 5)
    expected = reference(x, h).detach().numpy()
    state = {k: v.detach().numpy() for k, v in reference.state_dict().items()}
    gru_params = {"params": {"input_kernel": state["weight_ih"].T, "hidden_kernel": state["weight_hh"].T,
                             "input_bias": state["bias_ih"], "hidden_bias": state["bias_hh"]}}
    cell = ctrl.GRUCell(7, 5)
    gates = cell.apply(gru_params, jnp.asarray(x.numpy()), slice(0, 7), method=ctrl.GRUCell.input_gates)
    got = cell.apply(gru_params, gates, jnp.asarray(h.numpy()))
    np.testing.assert_allclose(np.asarray(got), expected, atol=1e-6, rtol=1e-6)


@pytest.mark.slow
def test_scan_equals_python_loop_over_the_step_function(params):
    caption, waypoints, mask = _inputs(CFG)
    T = 40
    out = ctrl.rollout(params, CFG, caption, waypoints, mask, T, num_steps=T)
    waypoints_sorted, mask_sorted, step = ctrl.make_step_fn(params, CFG, caption, waypoints, mask)
    position, head = ctrl.initial_state(CFG, waypoints_sorted, mask_sorted)
    carry = (jnp.zeros((3, CFG.hidden_dim)), position, head)
    looped = []
    for frame in range(T):
        carry, emitted = step(carry, frame, T)
        looped.append(emitted)
    for index, name in enumerate(("P", "head", "delta", "speed", "turn")):
        expected = np.stack([np.asarray(e[index]) for e in looped], axis=1)
        np.testing.assert_allclose(np.asarray(getattr(out, name)), expected, atol=1e-5, rtol=1e-5, err_msg=name)


@pytest.mark.slow
def test_jit_equals_no_jit(params):
    caption, waypoints, mask = _inputs(CFG, T=6)
    jitted = run(params, caption, waypoints, mask, 6, num_steps=6)
    with jax.disable_jit():
        eager = run(params, caption, waypoints, mask, 6, num_steps=6)
    for a, b in zip(jitted, eager):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), atol=1e-5, rtol=1e-5)


@pytest.mark.slow  # counts compilations
def test_shorter_T_and_fewer_waypoints_reuse_the_compiled_scan(params):
    caption, waypoints, mask = _inputs(CFG, T=30)
    P_full, head_full, delta_full = run(params, caption, waypoints, mask, 30)
    before = rollout_jit._cache_size()
    P, head, delta = run(params, caption, waypoints, mask, 64)
    fewer = mask.copy()
    fewer[0, 3:] = False
    run(params, caption, waypoints, fewer, 50)
    assert rollout_jit._cache_size() == before
    assert P_full.shape == (3, 30, 2) and P.shape == (3, 64, 2)
    # Frames before T do not depend on T: the first 30 frames agree.
    np.testing.assert_allclose(np.asarray(P[:, :30]), np.asarray(P_full), atol=1e-6)
    np.testing.assert_allclose(np.asarray(head[:, :30]), np.asarray(head_full), atol=1e-6)


@pytest.mark.slow
def test_frames_at_and_after_T_hold_the_state(params):
    caption, waypoints, mask = _inputs(CFG, T=20)
    out = ctrl.rollout(params, CFG, caption, waypoints, mask, 20, num_steps=40)
    held = np.asarray(out.P[:, 20:])
    np.testing.assert_array_equal(held, np.broadcast_to(held[:, :1], held.shape))


@pytest.mark.slow
def test_stop_skips_the_frames_after_it_and_changes_nothing_before(params):
    caption, waypoints, mask = _inputs(CFG, T=20)
    full = ctrl.rollout(params, CFG, caption, waypoints, mask, 20, num_steps=40)
    stopped = jax.jit(lambda p, c, w, m: ctrl.rollout(p, CFG, c, w, m, 20, num_steps=40, stop=jnp.int32(24)))(
        params, caption, waypoints, mask)
    for name in ("P", "head", "delta", "speed", "turn"):
        np.testing.assert_allclose(np.asarray(getattr(stopped, name)[:, :24]), np.asarray(getattr(full, name)[:, :24]),
                                   atol=1e-6, err_msg=name)
    for name in ("P", "head"):  # held past T either way
        np.testing.assert_allclose(np.asarray(getattr(stopped, name)[:, 24:]), np.asarray(getattr(full, name)[:, 24:]),
                                   atol=1e-6)
    for name in ("delta", "speed", "turn"):  # not computed past stop
        assert np.all(np.asarray(getattr(stopped, name)[:, 24:]) == 0.0)
        assert np.any(np.asarray(getattr(full, name)[:, 24:]) != 0.0)


@pytest.mark.slow
def test_padding_and_row_order_do_not_change_the_result(params):
    caption, waypoints, mask = _inputs(CFG, K=6, T=30)
    P, head, delta = run(params, caption, waypoints, mask, 30)
    order = np.random.default_rng(3).permutation(6)
    padded_w = np.concatenate([waypoints[:, order], np.full((3, 4, 3), 7.0, np.float32)], axis=1)
    padded_m = np.concatenate([mask[:, order], np.zeros((3, 4), bool)], axis=1)
    P2, head2, delta2 = run(params, caption, padded_w, padded_m, 30)
    np.testing.assert_allclose(np.asarray(P2), np.asarray(P), atol=1e-5)
    np.testing.assert_allclose(np.asarray(delta2), np.asarray(delta), atol=1e-5)


@pytest.mark.slow
def test_initial_state(params):
    caption = np.zeros((3, CFG.caption_dim), np.float32)
    waypoints = np.array([[[0, 1.0, 2.0], [10, 1.0, 5.0]],  # starts at the frame-0 waypoint, faces +Z
                          [[10, -3.0, 0.0], [0, 0.0, 0.0]],  # no frame 0 -> origin, faces -X
                          [[5, 0.0, 0.0], [0, 0.0, 0.0]]], np.float32)  # no usable target -> heading 0
    mask = np.array([[True, True], [True, False], [False, False]])
    P, head, _ = run(params, caption, waypoints, mask, 20)
    np.testing.assert_allclose(np.asarray(P[:, 0]), [[1.0, 2.0], [0.0, 0.0], [0.0, 0.0]], atol=1e-6)
    np.testing.assert_allclose(np.asarray(head[:, 0]), [np.pi / 2, np.pi, 0.0], atol=1e-6)
    start = np.array([[1.0, 2.0], [4.0, 4.0], [-1.0, 0.5]], np.float32)
    P, head, _ = run(params, caption, waypoints, mask, 20, start_B2=start, start_heading_B=np.ones(3, np.float32))
    np.testing.assert_allclose(np.asarray(P[:, 0]), start, atol=1e-6)
    np.testing.assert_allclose(np.asarray(head[:, 0]), np.ones(3), atol=1e-6)


@pytest.mark.slow
def test_gradients_are_finite_also_without_waypoints(params):
    caption, waypoints, mask = _inputs(CFG, T=16)
    mask[1] = False

    def loss(p, w):
        out = ctrl.rollout(p, CFG, caption, w, mask, 16, num_steps=16)
        return jnp.sum(out.P ** 2) + jnp.sum(out.delta ** 2)

    grads = jax.grad(loss, argnums=(0, 1))(params, jnp.asarray(waypoints))
    leaves = jax.tree_util.tree_leaves(grads)
    assert all(np.all(np.isfinite(np.asarray(g))) for g in leaves)
    assert any(np.any(np.asarray(g) != 0) for g in jax.tree_util.tree_leaves(grads[0]))
