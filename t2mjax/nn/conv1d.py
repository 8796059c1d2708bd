"""A 1-D convolution as one matmul whose backward writes x^T out before the weight gradient (the VQ-VAE's layers).

The convolution is one matmul over its k shifted (strided, dilated) inputs side by side. XLA:CPU runs a weight
gradient x^T dy, a contraction over the rows, at about two thirds of its forward rate, and the same product on a
materialised x^T at the forward rate (bench/dense_grad.py). Together they train the released VQ-VAE faster than
XLA's own convolution does (bench/results/train_steps.md). Conv1D keeps `nn.Conv`'s parameter names and shapes
and equals it within float rounding. (The GPT's dense layers gained nothing from the same matmul in the whole
step, so they stay nn.Dense.)
"""

import flax.linen as nn
import jax
import jax.numpy as jnp


@jax.custom_vjp
def matmul(x_MK, w_KN):
    """x_MK @ w_KN, with the weight gradient taken from a copied x^T."""
    return x_MK @ w_KN


def _matmul_forward(x_MK, w_KN):
    return x_MK @ w_KN, (x_MK, w_KN)


def _matmul_backward(residuals, dy_MN):
    x_MK, w_KN = residuals
    # The barrier keeps XLA from folding the transpose back into the dot's dimension numbers.
    return dy_MN @ w_KN.T, jax.lax.optimization_barrier(x_MK.T) @ dy_MN


matmul.defvjp(_matmul_forward, _matmul_backward)


class Conv1D(nn.Module):
    """torch's Conv1d on [B, T, C]: `kernel` [k, C, F] (flax `nn.Conv`'s layout) and `bias` [F]; zero padding."""

    features: int
    kernel_size: int
    stride: int = 1
    padding: int = 0
    dilation: int = 1
    kernel_init: nn.initializers.Initializer = nn.initializers.lecun_normal()
    bias_init: nn.initializers.Initializer = nn.initializers.zeros_init()

    @nn.compact
    def __call__(self, x_BTC):
        batch, frames, channels = x_BTC.shape
        k = self.kernel_size
        kernel_KCF = self.param("kernel", self.kernel_init, (k, channels, self.features), jnp.float32)
        bias_F = self.param("bias", self.bias_init, (self.features,), jnp.float32)
        dtype = jnp.result_type(x_BTC, kernel_KCF)
        padded_BTC = jnp.pad(x_BTC.astype(dtype), ((0, 0), (self.padding, self.padding), (0, 0)))
        out_frames = (frames + 2 * self.padding - self.dilation * (k - 1) - 1) // self.stride + 1
        if out_frames < 1:  # too few frames for one window: an empty output, as nn.Conv gives (torch raises)
            return jnp.zeros((batch, 0, self.features), dtype)
        taps = [padded_BTC[:, j * self.dilation: j * self.dilation + self.stride * (out_frames - 1) + 1: self.stride]
                for j in range(k)]
        columns_BTX = jnp.concatenate(taps, axis=-1)  # tap j's channels at j * C .. j * C + C
        y = matmul(columns_BTX.reshape(-1, k * channels), kernel_KCF.reshape(k * channels, self.features).astype(dtype))
        return y.reshape(batch, out_frames, self.features) + bias_F.astype(dtype)
