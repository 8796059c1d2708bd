"""Gradients through the foot-contact cleanup on a short skating clip: check_grads in float64, finite in float32."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads

from t2mjax.geometry import cleanup, motion
from tests.skate_cases import short_skating_clip

FRAMES = 40


@pytest.fixture(scope="module")
def clip(examples_dir):
    return short_skating_clip(examples_dir, FRAMES)


def _loss(weights, features):
    out, report = cleanup.cleanup(features)
    loss = jnp.sum(weights * out[..., :motion.CONTACTS.start]) / features.shape[-2] + report.max_foot_correction_m
    return loss, report


@pytest.mark.slow
def test_check_grads_float64(clip):
    with jax.enable_x64(True):
        features = jnp.asarray(clip, jnp.float64)
        weights = jnp.asarray(np.random.default_rng(0).normal(size=(FRAMES, motion.CONTACTS.start)))
        loss = jax.jit(lambda f: _loss(weights, f)[0])
        # Small steps: the cleanup is piecewise smooth (speed thresholds, reach clamps, running maxima).
        check_grads(loss, (features,), order=1, modes=["rev"], eps=1e-7, atol=1e-4, rtol=1e-4)


@pytest.mark.slow
def test_gradients_finite_in_float32_on_degenerate_inputs(clip):
    features = np.stack([clip] * 4).astype(np.float32)
    features[1, :, motion.CONTACTS] = 0.0  # no contacts
    features[2, :, motion.CONTACTS] = 1.0  # every frame in contact: capped, out of reach
    features[3, :, motion.ROT6D] = np.tile([1.0, 0.0, 0.0, 0.0, 1.0, 0.0], 30)  # rest rotations on a moving body
    weights = jnp.asarray(np.random.default_rng(1).normal(size=(FRAMES, motion.CONTACTS.start)), jnp.float32)
    def total(f):
        losses, report = jax.vmap(functools.partial(_loss, weights))(f)
        return jnp.sum(losses), report

    (_, report), gradient = jax.jit(jax.value_and_grad(total, has_aux=True))(jnp.asarray(features))
    assert int(report.frames_corrected[0]) > 10 and float(report.max_foot_correction_m[0]) > 0.02  # pins work
    assert bool(report.no_contacts[1]) and bool(report.all_frames_in_contact[2])
    assert bool(jnp.all(jnp.isfinite(gradient)))
    assert all(float(jnp.max(jnp.abs(g))) > 0 for g in gradient)
