"""The metrics refinement added to t2mjax.geometry.metrics, on known answers: root_jerk, path_deviation, timing_deviation."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from t2mjax.geometry import metrics, skeleton

FPS = 30.0


def _pelvis_on(x_of_t, frames):
    """Joints [T, J, 3], every joint at the origin except the pelvis, whose x follows x_of_t(seconds)."""
    joints = np.zeros((frames, skeleton.NUM_JOINTS, 3))
    joints[:, skeleton.PELVIS, 0] = x_of_t(np.arange(frames) / FPS)
    return jnp.asarray(joints)


def test_root_jerk_of_a_cubic_is_six_times_its_coefficient():
    joints = _pelvis_on(lambda t: 0.5 * t**3, 40)  # x''' = 3 m/s^3 everywhere
    np.testing.assert_allclose(metrics.root_jerk(joints, FPS), 3.0, rtol=1e-3)  # float32: x 27000 of a third difference
    np.testing.assert_allclose(metrics.root_jerk(_pelvis_on(lambda t: 2.0 + 0.7 * t - t**2, 40), FPS), 0.0,
                               atol=1e-2)  # a parabola has none (float32 round-off x 27000)


@pytest.mark.slow
def test_root_jerk_counts_only_windows_inside_valid_len_and_is_zero_for_short_clips():
    joints = np.array(_pelvis_on(lambda t: 0.5 * t**3, 40))
    joints[20:, skeleton.PELVIS, 0] = 99.0  # past valid_len: garbage that must not count
    np.testing.assert_allclose(metrics.root_jerk(jnp.asarray(joints), FPS, valid_len=jnp.array(20)), 3.0, rtol=1e-3)
    assert float(metrics.root_jerk(jnp.asarray(joints[:3]), FPS)) == 0.0
    gradient = jax.grad(lambda j: metrics.root_jerk(j, FPS))(jnp.zeros((10, skeleton.NUM_JOINTS, 3)))
    assert bool(jnp.all(jnp.isfinite(gradient)))  # a still pelvis: finite, not NaN


@pytest.mark.slow
def test_path_and_timing_deviation():
    path = jnp.asarray(np.random.default_rng(0).normal(size=(2, 30, 2)))
    moved = path + jnp.array([0.3, 0.4])  # 0.5 m everywhere
    np.testing.assert_allclose(metrics.path_deviation(moved, path), [0.5, 0.5], rtol=1e-6)
    shifted = path.at[:, 10:].add(7.0)  # only after frame 10, outside valid_len = 10
    np.testing.assert_allclose(metrics.path_deviation(shifted, path, valid_len=jnp.array([10, 10])), 0.0, atol=1e-7)
    tau = jnp.arange(30.0)
    np.testing.assert_allclose(metrics.timing_deviation(tau + jnp.where(tau < 5, 2.0, 0.0), tau, valid_len=10), 1.0,
                               rtol=1e-6)
    np.testing.assert_allclose(metrics.timing_deviation(tau - 0.25, tau), 0.25, rtol=1e-6)
