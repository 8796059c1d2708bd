"""What the refinement minimises (t2mjax.runtime.refine, docs/REFINE.md): weighted, differentiable terms of a refined clip.

Axis letters: B clips, T frames, J joints (30), K waypoints, F body frames.

An Objective is a name, a function of a `Refined` batch returning one value per clip [B], a weight and a unit.
The built-in terms are t2mjax.geometry.metrics functions measured from the refined joints and the refined recompose
inputs; a user term is any jnp function of the same view (examples/refine_custom_objective.py). Functions must
be hashable (module-level functions, or the same object on every call): the refinement compiles once per set of
functions and shapes, and the weights are traced, so changing a weight compiles nothing.
"""

import dataclasses
import math
from typing import Callable

import jax
import jax.numpy as jnp
from flax import struct

from t2mjax.geometry import metrics, motion


@struct.dataclass
class Refined:
    """A batch of clips as the refinement currently places them, beside what they were placed from."""

    features: jax.Array  # [B, T, 369] the recompose of the refined inputs (frames from valid_len on held)
    joints: jax.Array  # [B, T, J, 3]
    P: jax.Array  # [B, T, 2] the refined path
    tau: jax.Array  # [B, T] the refined timing (body frame shown at each frame)
    delta: jax.Array  # [B, T] the refined yaw offset
    reference_P: jax.Array  # [B, T, 2] the path before refinement
    reference_tau: jax.Array  # [B, T]
    reference_delta: jax.Array  # [B, T]
    valid_len: jax.Array  # [B] int32
    waypoints: jax.Array  # [B, K, 3] (frame, x, z), padded
    mask: jax.Array  # [B, K] bool
    fps: float = struct.field(pytree_node=False, default=30.0)

    @property
    def valid_frames(self):
        """[B, T] bool: the frames before valid_len (the held frames after them do not move)."""
        return jnp.arange(self.P.shape[-2])[None, :] < self.valid_len[:, None]


@dataclasses.dataclass(frozen=True)
class Objective:
    name: str
    function: Callable  # Refined -> [B]
    weight: float = 1.0
    unit: str = ""

    def __post_init__(self):
        if not isinstance(self.name, str) or not self.name.isidentifier():
            raise ValueError(f"objective name: must be an identifier (it keys the report), got {self.name!r}")
        if not callable(self.function):
            raise ValueError(f"objective {self.name}: function must be callable, got {type(self.function).__name__}")
        if not (isinstance(self.weight, (int, float)) and self.weight >= 0 and math.isfinite(self.weight)):
            raise ValueError(f"objective {self.name}: weight must be a finite number >= 0, got {self.weight!r}")


def waypoint_error(refined):
    """metrics.waypoint_error of the delivered root path at the waypoint frames (m)."""
    root_xz = motion.root(refined.features)[..., (0, 2)]
    return metrics.waypoint_error(root_xz, refined.waypoints, refined.mask)


def foot_skate(refined):
    """metrics.foot_skate_from_height: toe speed while the toe is below 5 cm, from the joints (m/s)."""
    return metrics.foot_skate_from_height(refined.joints, refined.fps, valid_len=refined.valid_len)


def root_jerk(refined):
    """metrics.root_jerk of the pelvis joint (m/s^3)."""
    return metrics.root_jerk(refined.joints, refined.fps, valid_len=refined.valid_len)


def path_change(refined):
    """metrics.path_deviation from the unrefined path (m)."""
    return metrics.path_deviation(refined.P, refined.reference_P, refined.valid_len)


def timing_change(refined):
    """metrics.timing_deviation from the unrefined timing (body frames)."""
    return metrics.timing_deviation(refined.tau, refined.reference_tau, refined.valid_len)


def heading_jitter(refined):
    """metrics.jitter of the delivered heading (degrees per frame): the yaw offset must not wiggle the facing
    (a wiggle lowers skate a little and looks wrong)."""
    return metrics.jitter(motion.heading_angle(refined.features), valid_len=refined.valid_len)


def yaw_change(refined):
    """metrics.heading_error between the refined and the unrefined yaw offset (degrees)."""
    return metrics.heading_error(refined.delta, refined.reference_delta, valid_len=refined.valid_len)


# Weights: what each costs in loss: 1 cm of waypoint error 0.1, 1 cm of path change 0.05, a third of a body frame
# 0.07, 1 degree of yaw 0.05, and 0.1 m/s of skate 0.3 (what refinement is for). Jerk keeps the path offset from
# shaking the pelvis (a generated walk has ~90 m/s^3, 30 m/s^3 costs 0.09), jitter the yaw offset from wiggling
# the facing (without it, the engine's jitter went from 0.39 to 1.66 deg/frame on the benchmark).
DEFAULT = (
    Objective("waypoint_error", waypoint_error, 10.0, "m"),
    Objective("foot_skate", foot_skate, 3.0, "m/s"),
    Objective("root_jerk", root_jerk, 3e-3, "m/s^3"),
    Objective("path_change", path_change, 5.0, "m"),
    Objective("timing_change", timing_change, 0.2, "frames"),
    Objective("yaw_change", yaw_change, 0.05, "deg"),
    Objective("heading_jitter", heading_jitter, 0.5, "deg/frame"),
)


def by_name(names_or_objectives):
    """Objectives from a list of Objective and/or built-in names (those of DEFAULT, with their weights)."""
    builtins = {objective.name: objective for objective in DEFAULT}
    chosen = []
    for index, item in enumerate(names_or_objectives):
        if isinstance(item, Objective):
            chosen.append(item)
        elif isinstance(item, str) and item in builtins:
            chosen.append(builtins[item])
        else:
            raise ValueError(f"objectives[{index}]: expected an Objective or one of {sorted(builtins)}, got {item!r}")
    names = [objective.name for objective in chosen]
    if not chosen or len(set(names)) != len(names):
        raise ValueError(f"objectives: need at least one, each name once; got {names}")
    return tuple(chosen)


def with_weights(objectives, weights):
    """The objectives with some weights replaced: weights {name: weight}; every name must be one of them."""
    objectives = tuple(objectives)
    unknown = sorted(set(weights) - {objective.name for objective in objectives})
    if unknown:
        raise ValueError(f"weights: {unknown} are not objectives here ({[o.name for o in objectives]})")
    return tuple(dataclasses.replace(o, weight=float(weights.get(o.name, o.weight))) for o in objectives)
