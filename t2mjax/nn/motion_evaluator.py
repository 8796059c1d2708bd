"""The body evaluator: a 1-D conv motion encoder over fixed-length windows with a content and a style head.

Axis letters: B windows, W frames of a window, D input features, E embedding.

The protocol of action-conditioned generation (Action2Motion, MDM): a classifier trained on ground truth
judges generated motion by its accuracy and by distances in its feature space (FID, diversity,
multimodality; t2mjax/evaluation/body_fidelity.py). It must judge the body, not the path: each window is
canonicalised (frame 0 at the origin, heading 0), the root channels (369 dims 0:5) are dropped and the joint
velocities are taken relative to the pelvis's ground velocity. The rest (local positions, rotations, relative
velocities, contacts) is normalised by the training set's mean and std, kept in the "stats" collection.
"""

import dataclasses

import flax.linen as nn
import jax
import jax.numpy as jnp

from t2mjax.geometry import motion
from t2mjax.core import shapes
from t2mjax.core.config import DictConfig

ROOT_DIMS = 5  # 369 dims 0:5: smoothed root x, y, z and heading (cos, sin)
VELOCITY = slice(275, 365)  # per joint global linear velocity (docs: ../shared/docs/MOTION_FORMAT.md)
INPUT_DIM = 369 - ROOT_DIMS


@dataclasses.dataclass(frozen=True)
class EvaluatorConfig(DictConfig):
    contents: tuple = ()
    styles: tuple = ()
    window: int = 64  # frames (2.1 s at 30 fps)
    width: int = 128
    embed_dim: int = 128
    kernel: int = 5
    fps: float = 30.0

    def __post_init__(self):
        for name in ("contents", "styles"):
            labels = tuple(getattr(self, name))
            if len(labels) < 2 or len(set(labels)) != len(labels) or not all(isinstance(x, str) for x in labels):
                raise ValueError(f"EvaluatorConfig.{name}: need at least 2 distinct label strings, got {labels!r}")
            object.__setattr__(self, name, labels)  # JSON gives lists; the config stays hashable
        for name in ("window", "width", "embed_dim", "kernel"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"EvaluatorConfig.{name}: must be an integer >= 1, got {value!r}")
        if self.window < 8:
            raise ValueError(f"EvaluatorConfig.window: at least 8 frames (two stride-2 layers), got {self.window}")


def body_features(windows_BW369):
    """[B, W, INPUT_DIM]: each window canonicalised, the root dims dropped, velocities relative to the pelvis's
    ground velocity (so that travel speed and direction do not enter)."""
    canonical, _, _ = motion.canonicalize(windows_BW369)
    velocity = canonical[..., VELOCITY].reshape(*canonical.shape[:-1], 30, 3)
    pelvis_ground = velocity[..., :1, :] * jnp.array([1.0, 0.0, 1.0], canonical.dtype)
    relative = (velocity - pelvis_ground).reshape(*canonical.shape[:-1], 90)
    return jnp.concatenate([canonical[..., ROOT_DIMS:VELOCITY.start], relative, canonical[..., VELOCITY.stop:]], -1)


class MotionEncoder(nn.Module):
    cfg: EvaluatorConfig

    @nn.compact
    def __call__(self, features_BWD):
        """(embedding [B, E], content logits [B, contents], style logits [B, styles]) of normalised features."""
        cfg = self.cfg
        x = features_BWD
        for stride in (1, 2, 2):
            x = nn.relu(nn.Conv(cfg.width, (cfg.kernel,), strides=(stride,), padding="SAME")(x))
        embedding = nn.Dense(cfg.embed_dim, name="embed")(jnp.mean(x, axis=-2))
        hidden = nn.relu(embedding)
        return (embedding, nn.Dense(len(cfg.contents), name="content")(hidden),
                nn.Dense(len(cfg.styles), name="style")(hidden))


def init(key, cfg):
    params = MotionEncoder(cfg).init(key, jnp.zeros((1, cfg.window, INPUT_DIM), jnp.float32))["params"]
    return {"params": params, "stats": {"mean": jnp.zeros(INPUT_DIM, jnp.float32),
                                        "std": jnp.ones(INPUT_DIM, jnp.float32)}}


def abstract(cfg):
    return shapes.init_shapes(init, cfg)


def apply(variables, cfg, windows_BW369):
    """(embedding, content logits, style logits) of raw 369-d windows [B, W, 369]."""
    features = (body_features(windows_BW369) - variables["stats"]["mean"]) / variables["stats"]["std"]
    return MotionEncoder(cfg).apply({"params": variables["params"]}, features)
