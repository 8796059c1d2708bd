"""The body-aware controller losses on known answers, and check_grads through a training step that uses them."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
from jax.test_util import check_grads
import pytest

from t2mjax.geometry import angles, metrics, motion
from t2mjax.testing import synthetic
from t2mjax.testing.configs import tiny_controller
from train import body_losses, waypoints
from train import controller as train_ctrl
from train.controller_config import TrainConfig

FPS = 30.0


def _body(frames=40, start=0):
    return jnp.asarray(synthetic.synthetic_motion()[start:start + frames], jnp.float32)[None]


def _own(body):
    P = motion.root(body)[..., (0, 2)]
    head = angles.travel_heading(P)
    return P, head, angles.facing_delta(motion.heading_angle(body), head)


def _warp_rate_reference(body_P, ctrl_P, eps_time=1e-3):
    """(dtau/dt - 1)^2 over the frames within the body's travel, in numpy from the A-warp's definition."""
    def arc(points):
        steps = np.linalg.norm(np.diff(points, axis=0), axis=-1)
        return np.concatenate([[0.0], np.cumsum(steps)]) + eps_time * np.arange(len(points))

    s_b, s_c = arc(body_P), arc(ctrl_P)
    tau = np.interp(s_c, s_b, np.arange(len(s_b)))
    valid = max(int(np.sum(s_c <= s_b[-1])), 1)
    return np.mean((np.diff(tau)[:valid - 1] - 1.0) ** 2)


@pytest.mark.slow
def test_the_body_on_its_own_path_costs_nothing_but_its_own_skate():
    body = _body()
    P, head, delta = _own(body)
    terms = jax.jit(functools.partial(body_losses.body_terms, fps=FPS, moving_speed=0.3))(P, head, delta, body)
    own_skate = metrics.foot_skate(motion.features_to_joints(body), motion.contacts(body), FPS)
    np.testing.assert_allclose(terms["warp_rate"], 0.0, atol=1e-6)
    np.testing.assert_allclose(terms["facing_gap"], 0.0, atol=1e-6)
    np.testing.assert_allclose(terms["body_skate"], own_skate[0], rtol=0.02, atol=2e-3)


@pytest.mark.slow
def test_a_path_twice_as_fast_and_a_turned_facing():
    body = _body()
    P, head, delta = _own(body)
    fast = P[:, :1] + 2.0 * (P - P[:, :1])
    terms = body_losses.body_terms(fast, head, delta, body, FPS, 0.3)
    expected = _warp_rate_reference(np.asarray(P[0], np.float64), np.asarray(fast[0], np.float64))
    assert expected > 0.5  # the rate is near 2
    np.testing.assert_allclose(terms["warp_rate"], expected, rtol=1e-3)
    turned = body_losses.body_terms(P, head, delta + 0.05, body, FPS, 0.3)  # tau = t: a gap of 0.05 rad
    np.testing.assert_allclose(turned["facing_gap"], 0.5 * 0.05 ** 2 / body_losses.HUBER_ANGLE, rtol=1e-3)


@pytest.mark.slow  # trains
def test_check_grads_through_a_training_step_with_the_body_terms():
    T = 10
    ccfg = tiny_controller(caption_dim=8, max_frames=16, max_waypoints=T)
    tcfg = TrainConfig(batch_size=2, window=T, weight_warp_rate=1.0, weight_body_skate=1.0, weight_facing_gap=1.0)
    rng = np.random.default_rng(0)
    body = np.concatenate([np.asarray(_body(T, 0)), np.asarray(_body(T, 30))])
    path = np.asarray(motion.root(body)[..., (0, 2)]) - np.asarray(motion.root(body)[:, :1, (0, 2)])
    wps, mask, _ = waypoints.sample_batch(rng, path, [0, 0, 1, 0, 0], T)
    with jax.enable_x64(True):
        params = train_ctrl.initial_state(ccfg, tcfg, 0)["params"]
        params = jax.tree_util.tree_map(lambda x: jnp.asarray(x, jnp.float64), params)
        facing = np.unwrap(np.pi / 2 - np.asarray(motion.heading_angle(body)), axis=-1)
        batch = {"caption": jnp.asarray(rng.normal(size=(2, 8))), "waypoints": jnp.asarray(wps, jnp.float64),
                 "mask": jnp.asarray(mask), "path": jnp.asarray(path, jnp.float64),
                 "facing": jnp.asarray(facing, jnp.float64), "body": jnp.asarray(body, jnp.float64)}

        @jax.jit  # check_grads calls it several times: compiled once instead of run op by op
        def loss(params):
            return train_ctrl.loss_fn(params, batch, ccfg, tcfg)[0]

        value, terms = jax.jit(functools.partial(train_ctrl.loss_fn, ccfg=ccfg, tcfg=tcfg))(params, batch)
        assert value.dtype == jnp.float64 and all(np.isfinite(float(v)) for v in terms.values())
        assert float(terms["body_skate"]) > 0 and float(terms["warp_rate"]) > 0
        check_grads(loss, (params,), order=1, modes=["rev"], eps=1e-6, atol=1e-4, rtol=1e-4)
