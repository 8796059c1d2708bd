"""Data-parallel training over 4 forced host devices gives the 1-device loss curves (train/parallel.py)."""

import jax
import numpy as np
import pytest

from tests import parallel_curve

# Slow tier: parallel training.
pytestmark = pytest.mark.slow

STEPS = 20
ATOL = 1e-5  # the bound on the loss curves


def test_four_host_devices_give_the_one_device_curves():
    started = parallel_curve.start_forced_devices(4, STEPS)  # runs while this process computes the baseline
    assert len(jax.devices()) == 1
    baseline = parallel_curve.curves(STEPS)
    (four,) = parallel_curve.collect(started)
    assert four["devices"] == 4 and four["processes"] == 1 and four["replicated"]
    for name in ("vq", "gpt"):
        assert len(four[name]) == STEPS and np.ptp(baseline[name]) > 1e-3  # the curves move
        np.testing.assert_allclose(four[name], baseline[name], atol=ATOL, rtol=0)
