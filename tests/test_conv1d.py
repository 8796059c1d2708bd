"""nn/conv1d.py: its matmul and Conv1D against numpy float64 formulas and flax's own nn.Conv."""

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads

from t2mjax.nn import conv1d


def _shapes(tree):
    return jax.tree.map(lambda a: (a.shape, a.dtype), tree)


def test_matmul_and_its_gradients_match_the_formulas():
    rng = np.random.default_rng(0)
    x, w, dy = (rng.normal(size=s).astype(np.float32) for s in ((15, 7), (7, 4), (15, 4)))
    y = conv1d.matmul(x, w)
    dx, dw = jax.grad(lambda x, w: jnp.sum(conv1d.matmul(x, w) * dy), argnums=(0, 1))(x, w)
    x64, w64, dy64 = (a.astype(np.float64) for a in (x, w, dy))
    np.testing.assert_allclose(y, x64 @ w64, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(dx, dy64 @ w64.T, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(dw, x64.T @ dy64, rtol=1e-5, atol=1e-4)


def test_the_parameter_tree_is_nn_conv_s():
    x = jnp.zeros((2, 9, 6))
    assert _shapes(jax.eval_shape(conv1d.Conv1D(5, 4, stride=2, padding=1).init, jax.random.key(0), x)) == \
        _shapes(jax.eval_shape(nn.Conv(5, (4,), (2,), [(1, 1)]).init, jax.random.key(0), x))


def _conv_formula(x_BTC, kernel_KCF, bias_F, stride, padding, dilation):
    """torch Conv1d by its definition: out[t] = b + sum_j sum_c x_padded[t * stride + j * dilation, c] w[j, c]."""
    k = kernel_KCF.shape[0]
    padded = np.pad(x_BTC, ((0, 0), (padding, padding), (0, 0)))
    out_frames = (x_BTC.shape[1] + 2 * padding - dilation * (k - 1) - 1) // stride + 1
    out = np.zeros((x_BTC.shape[0], max(out_frames, 0), kernel_KCF.shape[2])) + bias_F
    for t in range(max(out_frames, 0)):
        for j in range(k):
            out[:, t] += padded[:, t * stride + j * dilation] @ kernel_KCF[j]
    return out


@pytest.mark.parametrize("kernel, stride, padding, dilation, frames",
                         [(3, 1, 1, 1, 8), (3, 1, 3, 3, 8), (4, 2, 1, 1, 9), (1, 1, 0, 1, 5), (3, 1, 1, 1, 1),
                          (4, 2, 1, 1, 1)])
def test_conv1d_matches_the_definition_and_flax_conv(kernel, stride, padding, dilation, frames):
    rng = np.random.default_rng(kernel * 100 + frames)
    x = rng.normal(size=(2, frames, 6)).astype(np.float32)
    w = rng.normal(size=(kernel, 6, 5)).astype(np.float32)
    b = rng.normal(size=5).astype(np.float32)
    variables = {"params": {"kernel": w, "bias": b}}
    ours = conv1d.Conv1D(5, kernel, stride=stride, padding=padding, dilation=dilation)
    flax_s = nn.Conv(5, (kernel,), (stride,), [(padding, padding)], kernel_dilation=(dilation,))
    expected = _conv_formula(x.astype(np.float64), w.astype(np.float64), b, stride, padding, dilation)
    assert ours.apply(variables, x).shape == expected.shape
    np.testing.assert_allclose(ours.apply(variables, x), expected, rtol=1e-5, atol=1e-5)
    if expected.shape[1] == 0:
        return
    dy = rng.normal(size=expected.shape).astype(np.float32)

    def gradients(layer):
        return jax.grad(lambda v, x: jnp.sum(layer.apply(v, x) * dy), argnums=(0, 1))(variables, x)

    for got, want in zip(jax.tree.leaves(gradients(ours)), jax.tree.leaves(gradients(flax_s))):
        np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-5)


def test_check_grads_in_float64():
    with jax.enable_x64(True):
        rng = np.random.default_rng(1)
        x, w = rng.normal(size=(6, 5)), rng.normal(size=(5, 3))
        check_grads(conv1d.matmul, (x, w), order=1, modes=["rev"], atol=1e-7, rtol=1e-7)
        layer = conv1d.Conv1D(3, 3, padding=2, dilation=2)
        variables = {"params": {"kernel": rng.normal(size=(3, 4, 3)), "bias": rng.normal(size=3)}}
        check_grads(lambda v, x: layer.apply(v, x), (variables, rng.normal(size=(2, 7, 4))), order=1, modes=["rev"],
                    atol=1e-7, rtol=1e-7)
