"""The smoother's x-update kept as a band (issue 32 item 5: a build's cost grew faster than its frames).

The dense rho (G + rho I)^-1 cost O(N^3) to build and O(N^2) per ADMM iteration; the band costs O(N) for both.
Here: the band equals the dense inverse (solved independently with numpy) wherever it is stored, what it drops
is negligible, and the padded build hands the encoder arrays linear in the frame count.
"""

import math

import numpy as np
import pytest

from t2mjax.geometry import smoothing


def _dense_x_update(num_frames):
    """rho (D2^T D2 + rho I)^-1 by a linear solve, D2 the second differences (docs/SMOOTHING.md step 3)."""
    d2 = np.diff(np.eye(num_frames), n=2, axis=0)
    gram = d2.T @ d2
    step = 0.25 * math.sqrt(gram.diagonal().max())
    return np.linalg.solve(gram + step * np.eye(num_frames), step * np.eye(num_frames))


def _band_as_dense(band):
    num_frames, width = band.shape
    half = (width - 1) // 2
    dense = np.zeros((num_frames, num_frames))
    for row in range(num_frames):
        for k in range(width):
            column = row + k - half
            if 0 <= column < num_frames:
                dense[row, column] = band[row, k]
    return dense


@pytest.mark.parametrize("num_frames", [3, 5, 40, 65, 129, 130, 400, 1200])
def test_band_equals_the_dense_x_update(num_frames):
    dense = _dense_x_update(num_frames)
    rebuilt = _band_as_dense(smoothing._x_update_band(num_frames))
    # What the band drops changes an iterate by under 1e-9 of its size: far below float32 rounding.
    assert np.abs(rebuilt - dense).sum(axis=1).max() < 1e-9
    inside = rebuilt != 0
    np.testing.assert_allclose(rebuilt[inside], dense[inside], rtol=0, atol=1e-14)


def test_band_product_equals_the_dense_product():
    rng = np.random.default_rng(0)
    values = rng.normal(size=(2, 700, 2))
    band = smoothing._x_update_band(700)
    expected = np.einsum("ij,bjc->bic", _dense_x_update(700), values)
    got = np.asarray(smoothing._band_matmul(band, values))
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-5)  # float32 products of O(1) values


def test_padded_bands_grow_linearly_with_frames():
    lengths = np.array([20_000, 20_500])
    strides, bands = smoothing.padded_level_matrices(lengths, 24_576)
    assert [b.shape for b in bands] == [(2, len(range(0, 24_576, s)), smoothing.X_UPDATE_BAND) for s in strides]
    finest = bands[-1]
    assert not finest[0, 20_000:].any() and finest[1, 20_499].any() and not finest[1, 20_500:].any()
