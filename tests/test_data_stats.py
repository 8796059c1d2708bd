"""Normalisation stats: clip-by-clip moments against numpy over all frames, the active-dims rule, errors."""

import numpy as np
import pytest

from t2mjax.geometry import motion
from t2mjax.data import stats


def _clips(rng, widths=369):
    return [rng.normal(loc=rng.normal(size=widths) * 5, scale=rng.uniform(0.1, 2.0, widths), size=(frames, widths))
            .astype(np.float32) for frames in (3, 50, 17, 200)]


def test_moments_match_numpy_over_all_frames():
    clips = _clips(np.random.default_rng(0), widths=12)
    frames, mean, variance = stats.moments(clips)
    everything = np.concatenate(clips).astype(np.float64)
    assert frames == len(everything)
    np.testing.assert_allclose(mean, everything.mean(0), atol=1e-12, rtol=1e-12)
    np.testing.assert_allclose(variance, everything.var(0), atol=1e-12, rtol=1e-10)


def test_bones_stats_layout_and_rule():
    rng = np.random.default_rng(1)
    clips = _clips(rng)
    for clip in clips:
        clip[:, 0] = 0.25 + 1e-5 * rng.normal(size=len(clip))  # root x all but still: active regardless
        clip[:, 100:160] *= 1e-3  # 60 quiet rotation dims: active, only velocities go
        clip[:, 300:320] *= 1e-2  # 20 quiet velocity dims: inactive, with the 39 next quietest velocities
    values, frames = stats.bones_stats(clips)
    everything = np.concatenate(clips).astype(np.float64)
    std = everything.std(0)
    active = values["ActiveDims"]
    assert active.dtype == np.int64 and active.shape == (310,) and np.all(np.diff(active) > 0)
    inactive = np.setdiff1d(np.arange(369), active)
    assert 0 in active and 2 in active and inactive.shape == (59,)
    velocities = np.arange(275, 365)
    expected_inactive = np.sort(velocities[np.argsort(std[velocities], kind="stable")[:59]])  # the quietest 59
    np.testing.assert_array_equal(inactive, expected_inactive)
    assert set(range(300, 320)) <= set(inactive.tolist()) and not set(range(100, 160)) & set(inactive.tolist())
    np.testing.assert_allclose(values["Mean"], everything.mean(0)[active], rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(values["Std"], std[active], rtol=1e-5)
    np.testing.assert_allclose(values["ConstFill"], everything.mean(0)[inactive], rtol=1e-5, atol=1e-7)
    assert frames == len(everything)


def test_a_constant_dim_goes_inactive_before_the_velocities():
    clips = _clips(np.random.default_rng(4))
    for clip in clips:
        clip[:, 1] = 0.95  # a pelvis that never changes height (a synthetic walker)
    values, _ = stats.bones_stats(clips)
    inactive = np.setdiff1d(np.arange(369), values["ActiveDims"])
    assert 1 in inactive and set(inactive.tolist()) - {1} <= set(range(275, 365)) and inactive.size == 59
    np.testing.assert_allclose(values["ConstFill"][0], 0.95, rtol=1e-6)  # exact: nothing lost


def test_constant_root_x_cannot_be_a_divisor():
    clips = _clips(np.random.default_rng(2))
    with pytest.raises(ValueError, match="only .* dims vary"):
        stats.bones_stats([np.where(np.arange(369) == 0, 1.0, clip) for clip in clips])


def test_too_few_varying_dims_and_wrong_width():
    clips = [np.concatenate([np.random.default_rng(3).normal(size=(40, 300)), np.ones((40, 69))], axis=1)]
    with pytest.raises(ValueError, match="only 300 dims vary"):
        stats.bones_stats(clips)
    with pytest.raises(ValueError, match="bones_stats needs 369-d"):
        stats.bones_stats([np.zeros((5, 263))])
    with pytest.raises(ValueError, match="no frames"):
        stats.moments([])
    with pytest.raises(ValueError, match="do not vary"):
        stats.plain_stats([np.ones((5, 4))])
    assert motion.NUM_FEATURES - stats.NUM_ACTIVE == 59
