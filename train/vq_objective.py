"""T2M-GPT's VQ-VAE training objective (train_vq.py, utils/losses.py; T2M_GPT_SPEC.md 1.3 and 6.1).

Axis letters: B batch, T frames (a multiple of the 4 frames per token), C input width (263, 310, 369).

loss = recon(x_hat, x) + commit * commitment + loss_vel * recon(x_hat[..., P], x[..., P]), recon being
SmoothL1 (beta 1, mean) in the released recipe and P the joint-position dims: 4..66 for 263-d HumanML3D
(the original's `forward_vel` slice, named "vel" but holding root-relative positions), and the local joint
positions [5:95] of the 369 layout, restricted to the active dims, for the 310-d body. The quantizer's
forward and its EMA / code-reset update are t2mjax.vq.forward_train.
"""

import dataclasses
import math

import jax.numpy as jnp
import numpy as np

from t2mjax.geometry import motion
from t2mjax import vq

RECONSTRUCTION_LOSSES = ("l1_smooth", "l1", "l2")
# HumanML3D (J = 22) and KIT (J = 21): dims 4 : 4 + 3 (J - 1) are the root-relative joint positions.
_RIC_POSITIONS = {263: range(4, 4 + 3 * 21), 251: range(4, 4 + 3 * 20)}


def position_dims(input_width, active_dims=None):
    """The input dims of the position term, as a tuple of indices into the VQ input.

    With `active_dims` (ActiveDims.npy: the input's dims are those 369 dims, in that order) the positions
    are the active dims inside [5:95]; otherwise 263 / 251 (HumanML3D / KIT) or the full 369 layout.
    """
    if active_dims is not None:
        active, _ = motion.check_active_dims(active_dims)
        if active.size != input_width:
            raise ValueError(f"active_dims: {active.size} entries, but the VQ input is {input_width} wide")
        span = motion.LOCAL_POSITIONS
        dims = tuple(int(i) for i in np.flatnonzero((active >= span.start) & (active < span.stop)))
        if not dims:
            raise ValueError("active_dims: none of the local joint positions [5:95] is active")
        return dims
    if input_width == motion.NUM_FEATURES:
        return tuple(range(motion.LOCAL_POSITIONS.start, motion.LOCAL_POSITIONS.stop))
    if input_width in _RIC_POSITIONS:
        return tuple(_RIC_POSITIONS[input_width])
    raise ValueError(f"input_width: {input_width} is not 263, 251 or 369; pass active_dims to say which 369 dims "
                     "the input holds")


@dataclasses.dataclass(frozen=True)
class VQObjective:
    """Weights of the loss terms; the defaults are the released recipe (README: --loss-vel 0.5, l1_smooth)."""

    position_dims: tuple
    commit: float = 0.02
    loss_vel: float = 0.5
    recons_loss: str = "l1_smooth"

    def __post_init__(self):
        dims = self.position_dims
        if not isinstance(dims, tuple) or not dims or any(
                isinstance(d, bool) or not isinstance(d, int) or d < 0 for d in dims):
            raise ValueError(f"VQObjective.position_dims: must be a non-empty tuple of ints >= 0, got {dims!r}")
        if len(set(dims)) != len(dims):
            raise ValueError("VQObjective.position_dims: indices must be unique")
        for name in ("commit", "loss_vel"):
            value = getattr(self, name)
            if not isinstance(value, (int, float)) or not math.isfinite(value) or value < 0:
                raise ValueError(f"VQObjective.{name}: must be a finite number >= 0, got {value!r}")
        if self.recons_loss not in RECONSTRUCTION_LOSSES:
            raise ValueError(f"VQObjective.recons_loss: must be one of {RECONSTRUCTION_LOSSES}, "
                             f"got {self.recons_loss!r}")

    def check_width(self, input_width):
        if max(self.position_dims) >= input_width:
            raise ValueError(f"VQObjective.position_dims: index {max(self.position_dims)} is outside the "
                             f"{input_width}-wide input")


def reconstruction(pred, target, kind):
    """Mean elementwise loss: torch's SmoothL1Loss (beta 1), L1Loss or MSELoss."""
    diff = pred - target
    if kind == "l1_smooth":
        absolute = jnp.abs(diff)
        return jnp.mean(jnp.where(absolute < 1.0, 0.5 * diff * diff, absolute - 0.5))
    if kind == "l1":
        return jnp.mean(jnp.abs(diff))
    if kind == "l2":
        return jnp.mean(diff * diff)
    raise ValueError(f"recons_loss: must be one of {RECONSTRUCTION_LOSSES}, got {kind!r}")


def check_motion(x_BTC, cfg):
    if x_BTC.ndim != 3 or x_BTC.shape[-1] != cfg.input_width:
        raise ValueError(f"batch['features']: expected shape [B, T, {cfg.input_width}], got {tuple(x_BTC.shape)}")
    if x_BTC.shape[1] % cfg.frames_per_token or x_BTC.shape[1] < cfg.frames_per_token:
        raise ValueError(f"batch['features']: T = {x_BTC.shape[1]} must be a positive multiple of "
                         f"{cfg.frames_per_token} frames (the reconstruction is 4 x T // 4 frames long)")


def vq_loss(params, vq_stats, cfg, objective, x_BTC, key):
    """(loss, (terms, new vq_stats)) of one training forward; `key` draws the code-reset noise.

    vq_stats is the ema_reset state (codebook, code_sum, code_count), None for the orig quantizer.
    """
    check_motion(x_BTC, cfg)
    objective.check_width(cfg.input_width)
    variables = {"params": params} if vq_stats is None else {"params": params, "vq_stats": vq_stats}
    out, new_variables = vq.forward_train(variables, cfg, x_BTC, key)
    dims = np.asarray(objective.position_dims)
    recon = reconstruction(out.features_BTC, x_BTC, objective.recons_loss)
    positions = reconstruction(out.features_BTC[..., dims], x_BTC[..., dims], objective.recons_loss)
    loss = recon + objective.commit * out.commit_loss + objective.loss_vel * positions
    terms = {"recon": recon, "commit": out.commit_loss, "position": positions, "perplexity": out.perplexity}
    return loss, (terms, new_variables.get("vq_stats"))
