"""Data-parallel training over 2 processes joined with jax.distributed (CPU collectives on the loopback)
gives the 1-device loss curves (train/parallel.py)."""

import jax
import numpy as np
import pytest

from tests import parallel_curve

# Slow tier: parallel training in processes.
pytestmark = pytest.mark.slow

STEPS = 20
ATOL = 1e-5  # the bound on the loss curves


def test_two_processes_give_the_one_device_curves():
    started = parallel_curve.start_processes(2, STEPS)  # runs while this process computes the baseline
    assert len(jax.devices()) == 1
    baseline = parallel_curve.curves(STEPS)
    results = parallel_curve.collect(started)
    for result in results:
        assert result["devices"] == 2 and result["processes"] == 2 and result["replicated"]
        for name in ("vq", "gpt"):
            assert len(result[name]) == STEPS and np.ptp(baseline[name]) > 1e-3
            np.testing.assert_allclose(result[name], baseline[name], atol=ATOL, rtol=0)
    assert results[0]["vq"] == results[1]["vq"] and results[0]["gpt"] == results[1]["gpt"]  # one global computation
