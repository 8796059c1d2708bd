"""The jitted foot-contact cleanup against the same code run op by op (jax.disable_jit)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from t2mjax.geometry import cleanup, motion
from tests.skate_cases import short_skating_clip


@pytest.mark.slow
def test_jit_matches_eager(examples_dir):
    features = jnp.asarray(short_skating_clip(examples_dir, 32))
    jitted, jitted_report = jax.jit(cleanup.cleanup)(features)
    with jax.disable_jit():
        eager, eager_report = cleanup.cleanup(features)
    assert int(jitted_report.frames_corrected) > 5  # the pins are at work
    positions = slice(0, motion.VELOCITIES.start)
    np.testing.assert_allclose(jitted[:, positions], eager[:, positions], atol=1e-5, rtol=0)
    # Velocities are 30 x position differences: 30 x the positions' round-off.
    np.testing.assert_allclose(jitted[:, motion.VELOCITIES], eager[:, motion.VELOCITIES], atol=1e-3, rtol=0)
    for jitted_field, eager_field in zip(jitted_report, eager_report):
        np.testing.assert_allclose(jitted_field, eager_field, atol=1e-5)
