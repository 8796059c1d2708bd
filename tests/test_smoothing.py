"""The root smoother: margin, optimality against an independent solver, known answers, jit, gradients."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from t2mjax import smoothing

smooth = jax.jit(smoothing.smooth_root_xz)


def _noisy_curve(num_frames, seed=0):
    rng = np.random.default_rng(seed)
    t = np.arange(num_frames) / 30.0
    return np.stack([1.5 * np.sin(t), 1.2 * t], axis=1) + rng.normal(0.0, 0.03, (num_frames, 2))


def _acceleration_energy(path):
    return float(np.sum(np.diff(np.asarray(path, np.float64), n=2, axis=0) ** 2))


def _exact_optimum(pelvis, margin, iterations=20000, rho=0.25):
    """min sum |second difference|^2 s.t. |s - p| <= margin by plain projected ADMM, float64 numpy.

    Written from the problem statement, not from t2mjax.smoothing (no multigrid, no relaxation)."""
    num_frames = len(pelvis)
    d2 = np.diff(np.eye(num_frames), n=2, axis=0)
    solve = np.linalg.inv(d2.T @ d2 + rho * np.eye(num_frames)) * rho
    z, u = pelvis.copy(), np.zeros_like(pelvis)
    for _ in range(iterations):
        x = solve @ (z - u)
        offset = x + u - pelvis
        norm = np.linalg.norm(offset, axis=1, keepdims=True)
        z = pelvis + offset * np.minimum(1.0, margin / np.maximum(norm, 1e-300))
        u = u + x - z
    return z


def test_within_margin_and_near_optimal():
    pelvis = _noisy_curve(96)
    smoothed = np.asarray(smooth(jnp.asarray(pelvis, jnp.float32)), np.float64)
    distance = np.linalg.norm(smoothed - pelvis, axis=1)
    assert distance.max() <= smoothing.MARGIN + 1e-6
    optimum = _exact_optimum(pelvis, smoothing.MARGIN)
    energy, best = _acceleration_energy(smoothed), _acceleration_energy(optimum)
    assert energy < 1e-3 * _acceleration_energy(pelvis)
    # The published 500-iteration schedule is close to, not at, the optimum (1 % on this path).
    assert best <= energy * (1 + 1e-6) and energy <= 1.05 * best, (energy, best)


def test_wiggle_inside_tube_becomes_straight_line():
    t = np.arange(120, dtype=np.float64)
    pelvis = np.stack([0.04 * np.sin(t * 0.7), 0.04 * t], axis=1)  # 4 cm sway around a straight walk
    smoothed = np.asarray(smooth(jnp.asarray(pelvis, jnp.float32)))
    assert np.abs(np.diff(smoothed, n=2, axis=0)).max() < 2e-4  # m / frame^2: practically a line
    assert np.linalg.norm(smoothed - pelvis, axis=1).max() <= smoothing.MARGIN + 1e-6


def test_batched_equals_per_clip():
    paths = np.stack([_noisy_curve(24, seed) for seed in range(3)]).astype(np.float32)
    batched = np.asarray(smooth(paths))
    for index in range(3):
        single = np.asarray(smooth(paths[index]))
        np.testing.assert_allclose(batched[index], single, atol=1e-5, rtol=0)
    # jit against disable_jit: tests/test_motion.py, through encode_features.


def test_gradient_is_finite_and_nonzero():
    pelvis = jnp.asarray(_noisy_curve(40), jnp.float32)
    grad = jax.jit(jax.grad(lambda p: jnp.sum(smoothing.smooth_root_xz(p) ** 2)))(pelvis)
    assert np.all(np.isfinite(np.asarray(grad)))
    assert np.abs(np.asarray(grad)).max() > 0


def test_schedule_and_edge_cases():
    assert smoothing.level_strides(300) == (16, 8, 4, 2, 1)
    assert smoothing.level_strides(121) == (4, 2, 1)
    assert smoothing.level_strides(3) == (1,)
    short = jnp.asarray([[0.0, 0.0], [0.1, 0.2]])
    np.testing.assert_array_equal(np.asarray(smoothing.smooth_root_xz(short)), np.asarray(short))
    with pytest.raises(ValueError, match="pelvis_xz"):
        smoothing.smooth_root_xz(jnp.zeros((10, 3)))
    with pytest.raises(ValueError, match="margin"):
        smoothing.smooth_root_xz(jnp.zeros((10, 2)), margin=0.0)
