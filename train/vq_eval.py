"""Held-out VQ-VAE metrics: reconstruction MPJPE in cm on decoded joints (global, and root-aligned as MoMask's
reconstruction MPJPE is), the decoded bones' length error, and codebook perplexity.

Axis letters: B batch, T frames, C input width, J joints (30).

MPJPE needs the way back from the VQ's normalised input to joints: a `BodyLayout` (the bundle stats:
Mean/Std of the input width, ActiveDims and ConstFill when the input is the 310 active dims, the root
mode). Both the input and the reconstruction go through denormalise -> expand_active -> to_absolute ->
motion.features_to_joints. For a layout t2mjax cannot decode to joints (263-d HumanML3D) pass no layout:
the metrics then hold the feature-space terms only.
"""

import dataclasses
from typing import Optional

import jax
import jax.numpy as jnp
import numpy as np

from t2mjax.geometry import motion, skeleton
from t2mjax import vq
from t2mjax.nn import vq_quantizer
from train import vq_objective


@dataclasses.dataclass(frozen=True, eq=False)
class BodyLayout:
    """How the VQ input maps to 369 features: numpy stats, closed over by the eval step (not traced)."""

    mean: np.ndarray
    std: np.ndarray
    active_dims: Optional[np.ndarray] = None
    const_fill: Optional[np.ndarray] = None
    root_mode: str = "absolute"

    def __post_init__(self):
        mean, std = np.asarray(self.mean), np.asarray(self.std)
        if mean.ndim != 1 or mean.shape != std.shape:
            raise ValueError(f"BodyLayout.mean, std: expected equal 1-D shapes, got {mean.shape} and {std.shape}")
        if not (np.all(np.isfinite(mean)) and np.all(np.isfinite(std)) and np.all(std > 0)):
            raise ValueError("BodyLayout.mean, std: must be finite, with std > 0")
        width = mean.shape[0]
        if self.active_dims is None:
            if width != motion.NUM_FEATURES:
                raise ValueError(f"BodyLayout.mean: {width} wide without active_dims; a reduced layout needs "
                                 "active_dims and const_fill")
        else:
            active, inactive = motion.check_active_dims(self.active_dims)
            if active.size != width:
                raise ValueError(f"BodyLayout.active_dims: {active.size} entries for {width}-wide stats")
            if self.const_fill is None or np.shape(self.const_fill) != (inactive.size,):
                raise ValueError(f"BodyLayout.const_fill: expected shape ({inactive.size},), got "
                                 f"{None if self.const_fill is None else np.shape(self.const_fill)}")
        motion.RootMode(self.root_mode)

    @classmethod
    def from_stats(cls, stats, root_mode=None):
        """From bones_stats-style arrays {'Mean', 'Std'[, 'ActiveDims', 'ConstFill']}; the root mode, when not
        given, is read off Std as the bundle does (motion.detect_root_mode)."""
        active = stats.get("ActiveDims")
        if root_mode is None:
            root_mode = motion.detect_root_mode(stats["Std"], active)[0].value
        return cls(np.asarray(stats["Mean"]), np.asarray(stats["Std"]), active, stats.get("ConstFill"), root_mode)

    @property
    def width(self):
        return int(np.shape(self.mean)[0])

    def joints(self, x_BTC):
        """Normalised VQ input or output [B, T, C] -> global joints [B, T, J, 3] in metres."""
        features = motion.denormalise(x_BTC, self.mean, self.std)
        if self.active_dims is not None:
            features = motion.expand_active(features, self.active_dims, self.const_fill)
        return motion.features_to_joints(motion.to_absolute(features, self.root_mode))


def mpjpe_cm(pred_joints, true_joints):
    """Mean per-joint position error over every frame and joint, in cm."""
    return 100.0 * jnp.mean(jnp.linalg.norm(pred_joints - true_joints, axis=-1))


def aligned_mpjpe_cm(pred_joints, true_joints):
    """MPJPE in cm after each frame's root joint is moved to the origin on both sides: the field's
    reconstruction MPJPE (MoMask aligns by the pelvis per pose), blind to drift of the integrated root."""
    return mpjpe_cm(pred_joints - pred_joints[..., :1, :], true_joints - true_joints[..., :1, :])


def bone_error_cm(pred_joints, true_joints):
    """Mean |bone length - the true clip's| over frames and bones (child -> parent), in cm."""
    return 100.0 * jnp.mean(jnp.abs(skeleton.bone_lengths(pred_joints) - skeleton.bone_lengths(true_joints)))


def eval_metrics(variables, cfg, objective, x_BTC, layout=None):
    """{recon, position, commit, perplexity, codes_used[, mpjpe_cm, aligned_mpjpe_cm, bone_error_cm]} of a
    held-out batch (no state change)."""
    vq_objective.check_motion(x_BTC, cfg)
    if layout is not None and layout.width != cfg.input_width:
        raise ValueError(f"layout: stats are {layout.width} wide, the VQ input is {cfg.input_width}")
    out = vq.forward(variables, cfg, x_BTC)
    dims = np.asarray(objective.position_dims)
    counts = vq_quantizer.code_counts(out.ids_BN.reshape(-1), cfg.nb_code)
    metrics = {
        "recon": vq_objective.reconstruction(out.features_BTC, x_BTC, objective.recons_loss),
        "position": vq_objective.reconstruction(out.features_BTC[..., dims], x_BTC[..., dims], objective.recons_loss),
        "commit": out.commit_loss,
        "perplexity": vq_quantizer.perplexity(counts, cfg.quantizer),
        "codes_used": jnp.sum(counts > 0).astype(jnp.int32),
    }
    if layout is not None:
        pred, true = layout.joints(out.features_BTC), layout.joints(x_BTC)
        metrics["mpjpe_cm"] = mpjpe_cm(pred, true)
        metrics["aligned_mpjpe_cm"] = aligned_mpjpe_cm(pred, true)
        metrics["bone_error_cm"] = bone_error_cm(pred, true)
    return metrics


def make_eval_step(cfg, objective, layout=None):
    """jit of eval_metrics over (variables, x_BTC); the layout's arrays are constants of the compiled step."""
    return jax.jit(lambda variables, x_BTC: eval_metrics(variables, cfg, objective, x_BTC, layout))
