"""Gradient-based refinement through the recompose (docs/REFINE.md): keep the body, optimise what places it.

Axis letters: B clips, T frames, F body frames, K waypoints, O objectives.

The recompose (t2mjax.warp.place) is differentiable in the path P, the timing tau (the body frame shown at each
frame) and the facing target. `refine` optimises, with optax's Adam, for a number of steps, smooth offsets of
one batch of clips: a ground offset of the path (m), a log-rate of the body's time (so the timing stays
monotone and holds where it held), a yaw offset added to delta (rad) and, when asked for, a height offset of
the whole body (m; the pelvis and every joint, as the cleanup lowers it). Each is a free per-frame parameter
seen through a Gaussian of `smooth_frames`, so every offset is smooth. The loss is the weighted sum of the
objectives (t2mjax.runtime.objectives), summed over clips: Adam's updates are per element, so a clip's result does not
depend on its batch mates. Each clip keeps the offsets of the step with its lowest loss, so its loss after is
never above its loss before. valid_len is kept: the body holds where it held.
"""

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct

from t2mjax.geometry import angles, motion
from t2mjax import warp
from t2mjax.runtime.objectives import Refined

PARAMETERS = ("path", "timing", "yaw", "height")
DEFAULT_FREE = ("path", "timing", "yaw")  # the pelvis height is opt-in: the body's own height is usually right
DEFAULT_STEPS = 100
MAX_STEPS = 10_000


@dataclasses.dataclass(frozen=True)
class RefineOptions:
    """The static part of a refinement (with the objectives' functions, the jit cache key)."""

    learning_rate: float = 0.01  # Adam's step on the raw offsets: ~1 cm, 1 % of body speed, 0.6 deg per step
    smooth_frames: float = 1.5  # Gaussian sigma (frames) every offset is seen through: a stance is ~10 frames
    free: tuple = DEFAULT_FREE  # which of the recompose's inputs move
    face_sign: float = angles.FACE_SIGN
    fps: float = 30.0

    def __post_init__(self):
        if not self.learning_rate > 0:
            raise ValueError(f"learning_rate: must be > 0, got {self.learning_rate}")
        if not self.smooth_frames > 0:
            raise ValueError(f"smooth_frames: must be > 0, got {self.smooth_frames}")
        unknown = [name for name in self.free if name not in PARAMETERS]
        if unknown or not self.free or len(set(self.free)) != len(self.free):
            raise ValueError(f"free: each of {list(PARAMETERS)} at most once, at least one; got {list(self.free)}")


@struct.dataclass
class Placement:
    """What the recompose of a batch of clips was run on (padded rows; frames from valid_len on held)."""

    body: jax.Array  # [B, F, 369] the body before placement, absolute root layout
    body_end: jax.Array  # [B] float: the body's last real frame (F_b - 1); tau never goes past it
    P: jax.Array  # [B, T, 2]
    head: jax.Array  # [B, T]
    delta: jax.Array  # [B, T]
    tau: jax.Array  # [B, T]
    valid_len: jax.Array  # [B] int32
    waypoints: jax.Array  # [B, K, 3]
    mask: jax.Array  # [B, K]


@struct.dataclass
class Result:
    refined: Refined  # the clips at each one's best step
    before: jax.Array  # [O, B] every objective on the unrefined recompose
    after: jax.Array  # [O, B] and at the best step
    best_step: jax.Array  # [B] int32: the step whose offsets were kept (0: none helped)


def smoothing_matrix(frames, sigma, dtype=jnp.float32):
    """[T, T] rows of a Gaussian of `sigma` frames, each summing to 1 (a constant offset stays constant)."""
    frame = jnp.arange(frames, dtype=dtype)
    weights = jnp.exp(-0.5 * ((frame[:, None] - frame[None, :]) / sigma) ** 2)
    return weights / jnp.sum(weights, axis=1, keepdims=True)


def zero_offsets(placement, free=DEFAULT_FREE):
    """The raw offsets of no change: {name: zeros} for the free parameters."""
    shapes = {"path": placement.P.shape, "timing": placement.tau.shape, "yaw": placement.delta.shape,
              "height": placement.tau.shape}
    return {name: jnp.zeros(shapes[name], placement.P.dtype) for name in free}


def place(placement, offsets, options):
    """The recompose of `placement` moved by the raw `offsets` ({name: [B, T(, 2)]}, zero_offsets' keys) -> Refined.

    With zero offsets this is the unrefined recompose exactly (tau, P and delta come back bit for bit)."""
    frames = placement.P.shape[-2]
    smooth = smoothing_matrix(frames, options.smooth_frames, placement.P.dtype)
    P = placement.P
    if "path" in offsets:
        P = P + jnp.einsum("tu,buc->btc", smooth, offsets["path"])
    tau = placement.tau
    if "timing" in offsets:
        # Each step of body time is scaled by exp(rate): tau stays monotone, and holds where it held. Written as
        # tau + cumsum(step x (exp(rate) - 1)) so that a zero rate gives tau exactly.
        rate = jnp.einsum("tu,bu->bt", smooth, offsets["timing"])
        extra = jnp.diff(tau, axis=-1) * jnp.expm1(rate[:, :-1])
        tau = tau + jnp.concatenate([jnp.zeros_like(tau[:, :1]), jnp.cumsum(extra, axis=-1)], axis=-1)
        tau = jnp.clip(tau, 0.0, placement.body_end[:, None])
    delta = placement.delta
    if "yaw" in offsets:
        delta = delta + jnp.einsum("tu,bu->bt", smooth, offsets["yaw"])
    target = angles.theta_target(placement.head, delta, options.face_sign)
    features = warp.place(placement.body, tau, P, target, placement.valid_len, options.fps)
    if "height" in offsets:
        features = _lifted(features, jnp.einsum("tu,bu->bt", smooth, offsets["height"]), placement.valid_len,
                           options.fps)
    return Refined(features=features, joints=motion.features_to_joints(features), P=P, tau=tau, delta=delta,
                   reference_P=placement.P, reference_tau=placement.tau, reference_delta=placement.delta,
                   valid_len=placement.valid_len, waypoints=placement.waypoints, mask=placement.mask,
                   fps=options.fps)


def _y_dims():
    """[369] bool masks of the y coordinates: (root y and every local position's y, every velocity's y)."""
    dims = np.arange(motion.NUM_FEATURES)
    local_y = (dims >= motion.LOCAL_POSITIONS.start) & (dims < motion.LOCAL_POSITIONS.stop) & \
        ((dims - motion.LOCAL_POSITIONS.start) % 3 == 1)
    velocity_y = (dims >= motion.VELOCITIES.start) & (dims < motion.VELOCITIES.stop) & \
        ((dims - motion.VELOCITIES.start) % 3 == 1)
    return local_y | (dims == motion.ROOT.start + 1), velocity_y


_Y_DIMS = _y_dims()


def _lifted(features_BT_, lift_BT, valid_B, fps):
    """The body raised by lift (m) on each frame: root y and every joint's y, velocities by the same rule as
    warp.place (forward differences inside the valid part, the last valid step copied after it)."""
    frames = lift_BT.shape[-1]
    frame_T = jnp.arange(frames)
    lift_BT = jnp.take_along_axis(lift_BT, jnp.minimum(frame_T[None, :], valid_B[:, None] - 1), axis=-1)  # held
    step_BT = jnp.concatenate([jnp.diff(lift_BT, axis=-1), jnp.zeros_like(lift_BT[:, :1])], axis=-1) * fps
    last_step_B1 = jnp.clip(valid_B - 2, 0, frames - 1)[:, None]
    step_BT = jnp.where(frame_T[None, :] < valid_B[:, None] - 1, step_BT, jnp.take_along_axis(step_BT, last_step_B1, -1))
    step_BT = jnp.where((valid_B >= 2)[:, None], step_BT, 0.0)
    position_y, velocity_y = _Y_DIMS
    return (features_BT_ + jnp.where(position_y, lift_BT[..., None], 0.0)
            + jnp.where(velocity_y, step_BT[..., None], 0.0))


def objective_values(placement, offsets, functions, options):
    """Every objective [O, B] of the placement moved by `offsets`, and the Refined it was measured on."""
    refined = place(placement, offsets, options)
    return jnp.stack([jnp.broadcast_to(function(refined), placement.valid_len.shape) for function in functions]), refined


def clip_losses(placement, offsets, weights_O, functions, options):
    """Weighted sum [B] of the objectives per clip."""
    values_OB, _ = objective_values(placement, offsets, functions, options)
    return jnp.sum(weights_O[:, None] * values_OB, axis=0)


@functools.partial(jax.jit, static_argnames=("functions", "options"))
def _refine(placement, weights_O, steps, functions, options):
    optimiser = optax.adam(options.learning_rate)
    offsets = zero_offsets(placement, options.free)

    def total(offsets):
        losses_B = clip_losses(placement, offsets, weights_O, functions, options)
        return jnp.sum(losses_B), losses_B

    def step(index, carry):
        offsets, state, best, best_loss_B, best_step_B = carry
        (_, losses_B), grads = jax.value_and_grad(total, has_aux=True)(offsets)
        better_B = losses_B < best_loss_B
        best = jax.tree_util.tree_map(
            lambda kept, now: jnp.where(better_B.reshape((-1,) + (1,) * (now.ndim - 1)), now, kept), best, offsets)
        updates, state = optimiser.update(grads, state, offsets)
        return (optax.apply_updates(offsets, updates), state, best, jnp.where(better_B, losses_B, best_loss_B),
                jnp.where(better_B, index, best_step_B))

    batch = placement.valid_len.shape
    carry = (offsets, optimiser.init(offsets), offsets, jnp.full(batch, jnp.inf, placement.P.dtype),
             jnp.zeros(batch, jnp.int32))
    # A traced step count: every number of steps shares one compilation.
    _, _, best, _, best_step_B = jax.lax.fori_loop(0, steps + 1, step, carry)
    before_OB, _ = objective_values(placement, offsets, functions, options)
    after_OB, refined = objective_values(placement, best, functions, options)
    return Result(refined=refined, before=before_OB, after=after_OB, best_step=best_step_B)


def refine(placement, objectives, steps=DEFAULT_STEPS, options=RefineOptions()):
    """Refine a batch of clips: `steps` Adam steps on the weighted objectives (a sequence of
    t2mjax.runtime.objectives.Objective). Returns a Result; objective i of `objectives` is row i of before/after.

    Step 0 measures the unrefined clip, so `steps` updates are tried; jitted once per shapes, functions and
    options (not per step count or weights)."""
    objectives = tuple(objectives)
    if not objectives:
        raise ValueError("objectives: need at least one")
    if not isinstance(steps, int) or isinstance(steps, bool) or not 0 <= steps <= MAX_STEPS:
        raise ValueError(f"steps: must be an int in [0, {MAX_STEPS}], got {steps!r}")
    if placement.P.shape[-2] < 2:
        raise ValueError(f"placement.P: need at least 2 frames (a shorter clip is padded to its frame bucket with "
                         f"valid_len = 1, as the engine does), got shape {placement.P.shape}")
    weights_O = jnp.asarray([objective.weight for objective in objectives], placement.P.dtype)
    functions = tuple(objective.function for objective in objectives)
    return _refine(placement, weights_O, jnp.int32(steps), functions, options)
