"""The trajectory controller: caption + waypoints -> root path, travel heading and yaw offset, one lax.scan.

Axis letters: B batch, T frames, K waypoints (padded, with a mask), D width, H GRU width, S next-waypoint slots.

t2mjax's definition of the published controller (its code is not public): a closed-loop GRU over per-frame
state, the next waypoints, an attention read of the not-yet-visited waypoints and the caption, with a
pure-pursuit prior it corrects. docs/CONTROLLER.md specifies the inputs, the GRU, the heads, the prior, the
integration and the initial state. Angles are psi-convention path angles (t2mjax/geometry/angles.py): head[t] is the
integrated travel heading (continuous, not wrapped), delta[t] = facing - travel (wrapped).
"""

import dataclasses
import math

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from flax import struct
from jaxtyping import Array, Bool, Float

from t2mjax.geometry import angles
from t2mjax.core.attention import attend
from t2mjax.core import shapes
from t2mjax.core.config import DictConfig
from t2mjax.core.numerics import safe_norm

STATE_FEATURES = 5  # x, z, t, cos head, sin head
WAYPOINT_FEATURES = 4  # forward, left, dt, required speed
SLOT_FEATURES = WAYPOINT_FEATURES + 1  # + valid
NUM_OUTPUTS = 3  # speed, turn, delta
MAX_FRAMES = 600  # the model card's longest clip ("Max frames (20-600)"); the engine's T never exceeds it


@dataclasses.dataclass(frozen=True)
class ControllerConfig(DictConfig):
    caption_dim: int = 512
    hidden_dim: int = 512
    caption_embed_dim: int = 256
    state_embed_dim: int = 64
    next_embed_dim: int = 128
    memory_dim: int = 32
    memory_out_dim: int = 128
    head_hidden_dim: int = 256
    num_next: int = 4
    max_frames: int = 300
    max_waypoints: int = 300
    fps: float = 30.0
    position_scale: float = 4.0  # m: positions and offsets are divided by it
    speed_scale: float = 0.05  # m/frame: speed = speed_scale * softplus(o0)
    max_turn_rate: float = 0.25  # rad/frame: turn = max_turn_rate * tanh(o1)
    min_heading_distance: float = 0.05  # m: nearer waypoints do not set the initial heading
    pursuit_prior: bool = True
    pursuit_gain: float = 1.0  # prior turn pre-activation per radian of bearing
    pursuit_radius: float = 0.08  # m: lookahead distance; the prior turn fades out inside it
    pursuit_skip_frames: int = 3  # near waypoints due within this many frames are looked past
    max_path_speed: float = 3.5  # m/s: the fastest path the controller was trained on (faster requests get a warning)
    # With no waypoint after frame 0 the prior's speed is neutral (pre-activation 0) instead of standing, so that a
    # controller trained with free rows (train --free-share) sets the pace from the caption alone.
    free_pace: bool = False

    def __post_init__(self):
        for name in ("caption_dim", "hidden_dim", "caption_embed_dim", "state_embed_dim", "next_embed_dim",
                     "memory_dim", "memory_out_dim", "head_hidden_dim", "num_next", "max_frames", "max_waypoints",
                     "pursuit_skip_frames"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"ControllerConfig.{name}: must be an integer >= 1, got {value!r}")
        for name in ("pursuit_prior", "free_pace"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"ControllerConfig.{name}: must be a bool, got {getattr(self, name)!r}")
        if self.max_frames > MAX_FRAMES:
            raise ValueError(f"ControllerConfig.max_frames: at most {MAX_FRAMES} (the longest clip the system is built "
                             f"for), got {self.max_frames}")
        for name in ("fps", "position_scale", "speed_scale", "max_turn_rate", "pursuit_gain", "pursuit_radius",
                     "max_path_speed"):
            value = getattr(self, name)
            if not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0:
                raise ValueError(f"ControllerConfig.{name}: must be a finite number > 0, got {value!r}")
        if not isinstance(self.min_heading_distance, (int, float)) or not self.min_heading_distance >= 0:
            raise ValueError(f"ControllerConfig.min_heading_distance: must be >= 0, got {self.min_heading_distance!r}")

    @property
    def dynamic_input_dim(self):
        """GRU input rows that change per frame (state, next waypoints, memory read)."""
        return self.state_embed_dim + self.next_embed_dim + self.memory_out_dim

    @property
    def gru_input_dim(self):
        return self.dynamic_input_dim + self.caption_embed_dim




def _uniform(bound):
    return lambda key, shape, dtype=jnp.float32: jax.random.uniform(key, shape, dtype, -bound, bound)


class GRUCell(nn.Module):
    """torch.nn.GRUCell's math; kernels are [in, 3H] with column blocks (r, z, n) (torch's weight_ih.T)."""

    input_dim: int
    hidden_dim: int

    def setup(self):
        init = _uniform(1.0 / math.sqrt(self.hidden_dim))  # torch's default
        self.input_kernel = self.param("input_kernel", init, (self.input_dim, 3 * self.hidden_dim))
        self.hidden_kernel = self.param("hidden_kernel", init, (self.hidden_dim, 3 * self.hidden_dim))
        self.input_bias = self.param("input_bias", init, (3 * self.hidden_dim,))
        self.hidden_bias = self.param("hidden_bias", init, (3 * self.hidden_dim,))

    def input_gates(self, x, rows):
        """x [..., len(rows)] times the kernel rows `rows` (a slice): a partial x W_ih, no bias."""
        return x @ self.input_kernel[rows]

    def __call__(self, gates_x, h):
        """gates_x [B, 3H] = x W_ih (without b_ih); h [B, H] -> h' [B, H]."""
        gates_x = gates_x + self.input_bias
        gates_h = h @ self.hidden_kernel + self.hidden_bias
        x_r, x_z, x_n = jnp.split(gates_x, 3, axis=-1)
        h_r, h_z, h_n = jnp.split(gates_h, 3, axis=-1)
        reset = jax.nn.sigmoid(x_r + h_r)
        update = jax.nn.sigmoid(x_z + h_z)
        candidate = jnp.tanh(x_n + reset * h_n)
        return (1.0 - update) * candidate + update * h


class WaypointMemory(nn.Module):
    """One-head attention from the GRU state over the not-yet-visited waypoints."""

    memory_dim: int
    out_dim: int

    def setup(self):
        self.embed = nn.Dense(self.memory_dim)
        self.query = nn.Dense(self.memory_dim)
        self.key = nn.Dense(self.memory_dim)
        self.value = nn.Dense(self.memory_dim)
        self.out = nn.Dense(self.out_dim)

    def __call__(self, h_BH, relative_BKF, open_BK):
        embedded_BKM = jnp.tanh(self.embed(relative_BKF))
        query_B11M = self.query(h_BH)[:, None, None, :]
        keys_BK1M, values_BK1M = self.key(embedded_BKM)[:, :, None, :], self.value(embedded_BKM)[:, :, None, :]
        read_BM = attend(query_B11M, keys_BK1M, values_BK1M, mask=open_BK[:, None, None, :])[:, 0, 0]
        read_BM = jnp.where(jnp.any(open_BK, axis=-1, keepdims=True), read_BM, 0.0)  # nothing open: a zero read
        return self.out(read_BM)


class Controller(nn.Module):
    cfg: ControllerConfig

    def setup(self):
        cfg = self.cfg
        self.caption_proj = nn.Dense(cfg.caption_embed_dim)
        self.state_proj = nn.Dense(cfg.state_embed_dim)
        self.next_proj = nn.Dense(cfg.next_embed_dim)
        self.memory = WaypointMemory(cfg.memory_dim, cfg.memory_out_dim)
        self.gru = GRUCell(cfg.gru_input_dim, cfg.hidden_dim)
        self.head_hidden = nn.Dense(cfg.head_hidden_dim)
        self.head_out = nn.Dense(NUM_OUTPUTS, kernel_init=nn.initializers.normal(1e-3))

    def __call__(self, caption_BC, waypoints_BK3, mask_BK):
        """Used by init only: one step from the origin at frame 0."""
        batch = caption_BC.shape[0]
        h = jnp.zeros((batch, self.cfg.hidden_dim))
        zeros = jnp.zeros((batch,))
        return self.step(self.caption_gates(caption_BC), self.dynamic_kernel(), h, jnp.zeros((batch, 2)), zeros, 0,
                         waypoints_BK3, mask_BK)

    def caption_gates(self, caption_BC):
        """The caption's share of the GRU input gates [B, 3H]: constant over the clip."""
        rows = slice(self.cfg.dynamic_input_dim, self.cfg.gru_input_dim)
        return self.gru.input_gates(self.caption_proj(caption_BC), rows)

    def dynamic_kernel(self):
        """The GRU input kernel's rows for the per-frame inputs [dynamic_input_dim, 3H].

        Sliced once before the scan and passed to `step`: sliced inside it, XLA:CPU copied the 2 MB slice on
        every frame (the slice sits in a lax.cond branch, out of reach of loop-invariant code motion).
        """
        return self.gru.input_kernel[: self.cfg.dynamic_input_dim]

    def step(self, caption_gates_B3H, dynamic_kernel, h_BH, position_B2, head_B, frame, waypoints_BK3, mask_BK):
        """One frame: (caption gates, dynamic_kernel(), GRU state, P[t], head[t], t, sorted waypoints, mask)
        -> h', speed, turn, delta.

        Waypoints must be sorted by frame with the valid rows first (`sort_waypoints`).
        """
        cfg = self.cfg
        frame = jnp.asarray(frame, jnp.float32)
        state = jnp.concatenate([
            position_B2 / cfg.position_scale,
            jnp.broadcast_to(frame / cfg.max_frames, head_B.shape)[:, None],
            jnp.cos(head_B)[:, None], jnp.sin(head_B)[:, None],
        ], axis=-1)
        relative_BKF = relative_features(cfg, waypoints_BK3, position_B2, head_B, frame)
        open_BK = mask_BK & (waypoints_BK3[..., 0] > frame)
        slots_BSF = next_slots(relative_BKF, open_BK, mask_BK, cfg.num_next)
        read = self.memory(h_BH, relative_BKF, open_BK)
        dynamic = jnp.concatenate([self.state_proj(state), self.next_proj(slots_BSF.reshape(h_BH.shape[0], -1)),
                                   read], axis=-1)
        gates = dynamic @ dynamic_kernel + caption_gates_B3H
        h_new = self.gru(gates, h_BH)
        out = self.head_out(jnp.tanh(self.head_hidden(h_new)))
        prior_speed, prior_turn = pursuit_prior(cfg, relative_BKF, open_BK)
        if cfg.free_pace:  # a free rollout: the GRU's o0 alone sets the speed (softplus(0) * speed_scale to start)
            free_B = ~jnp.any(mask_BK & (waypoints_BK3[..., 0] > 0), axis=-1)
            prior_speed = jnp.where(free_B, 0.0, prior_speed)
        speed = cfg.speed_scale * jax.nn.softplus(out[:, 0] + prior_speed)
        turn = cfg.max_turn_rate * jnp.tanh(out[:, 1] + prior_turn)
        delta = angles.wrap_angle(out[:, 2])
        return h_new, speed, turn, delta


def relative_features(cfg, waypoints_BK3, position_B2, head_B, frame):
    """[B, K, 4]: (forward, left) offset in the travel frame / position_scale, dt (s), required speed / speed_scale."""
    offset = waypoints_BK3[..., 1:3] - position_B2[:, None, :]
    cos, sin = jnp.cos(head_B)[:, None], jnp.sin(head_B)[:, None]
    forward = offset[..., 0] * cos + offset[..., 1] * sin
    left = -offset[..., 0] * sin + offset[..., 1] * cos
    dt_frames = waypoints_BK3[..., 0] - frame
    distance = safe_norm(offset)
    required = distance / jnp.maximum(dt_frames, 1.0) / cfg.speed_scale
    return jnp.stack([forward / cfg.position_scale, left / cfg.position_scale, dt_frames / cfg.fps, required], -1)


STAND_SPEED = 1e-3  # in units of speed_scale: the prior's speed with no waypoint left
PURSUIT_MIN_COS = 0.1  # the prior slows to cos(bearing) of the required speed while turning, down to this


def _inverse_softplus(y):
    return y + jnp.log(-jnp.expm1(-y))  # log(exp(y) - 1), stable for large y


def pursuit_prior(cfg, relative_BKF, open_BK):
    """(prior_speed [B], prior_turn [B]) pre-activations: pure pursuit of a lookahead waypoint (module docstring)."""
    if not cfg.pursuit_prior:
        zero = jnp.zeros(open_BK.shape[:1])
        return zero, zero
    distance_BK = cfg.position_scale * safe_norm(relative_BKF[..., :2])
    due_frames = relative_BKF[..., 2] * cfg.fps  # integer frames: compared with a half-frame margin
    far = open_BK & ((distance_BK >= cfg.pursuit_radius) | (due_frames > cfg.pursuit_skip_frames + 0.5))
    # Rows are in frame order: the first open waypoint that is beyond the radius or not due within
    # pursuit_skip_frames, else the last open one.
    last_open = jnp.sum(jnp.cumsum(open_BK, axis=-1) < jnp.sum(open_BK, axis=-1, keepdims=True), axis=-1)
    index = jnp.where(jnp.any(far, axis=-1), jnp.argmax(far, axis=-1), jnp.minimum(last_open, open_BK.shape[1] - 1))
    target = jnp.take_along_axis(relative_BKF, index[:, None, None], axis=1)[:, 0]
    distance = jnp.take_along_axis(distance_BK, index[:, None], axis=1)[:, 0]
    valid = jnp.any(open_BK, axis=-1)
    forward, left = target[:, 0], target[:, 1]
    # atan2(0, 0) has a NaN gradient: no target gets a harmless direction.
    bearing = jnp.arctan2(jnp.where(valid, left, 0.0), jnp.where(valid, forward, 1.0))
    slow_down = jnp.maximum(jnp.cos(bearing), PURSUIT_MIN_COS)
    required = jnp.where(valid, jnp.clip(target[:, 3] * slow_down, STAND_SPEED, 50.0), STAND_SPEED)
    fade = jnp.minimum(1.0, distance / cfg.pursuit_radius)
    return _inverse_softplus(required), jnp.where(valid, cfg.pursuit_gain * bearing * fade, 0.0)


def next_slots(relative_BKF, open_BK, mask_BK, num_next):
    """[B, S, 5]: the first `num_next` open waypoints (rows sorted by frame), plus a valid flag; zeros past the end."""
    first = jnp.sum(mask_BK & ~open_BK, axis=-1)  # sorted, valid first: the open rows start here
    count = jnp.sum(mask_BK, axis=-1)
    index = first[:, None] + jnp.arange(num_next)[None, :]
    valid = index < count[:, None]
    index = jnp.minimum(index, relative_BKF.shape[1] - 1)
    picked = jnp.take_along_axis(relative_BKF, index[..., None], axis=1)
    slots = jnp.concatenate([picked, jnp.ones_like(picked[..., :1])], axis=-1)
    return jnp.where(valid[..., None], slots, 0.0)


def sort_waypoints(waypoints_BK3, mask_BK):
    """Rows in frame order with the valid ones first; padded rows zeroed."""
    key = jnp.where(mask_BK, waypoints_BK3[..., 0], jnp.inf)
    order = jnp.argsort(key, axis=-1, stable=True)
    waypoints = jnp.take_along_axis(waypoints_BK3, order[..., None], axis=1)
    mask = jnp.take_along_axis(mask_BK, order, axis=1)
    return jnp.where(mask[..., None], waypoints, 0.0), mask


def initial_state(cfg, waypoints_BK3, mask_BK, start_B2=None, start_heading_B=None):
    """P[0] [B, 2] and head[0] [B] from sorted waypoints (module docstring)."""
    at_zero = mask_BK & (waypoints_BK3[..., 0] == 0)
    has_zero = jnp.any(at_zero, axis=-1)
    zero_target = jnp.take_along_axis(waypoints_BK3[..., 1:3], jnp.argmax(at_zero, axis=-1)[:, None, None], 1)[:, 0]
    fallback = jnp.zeros_like(zero_target) if start_B2 is None else jnp.asarray(start_B2, jnp.float32)
    start = jnp.where(has_zero[:, None], zero_target, fallback)
    offset = waypoints_BK3[..., 1:3] - start[:, None, :]
    distance = jnp.sqrt(jnp.sum(offset * offset, axis=-1))
    usable = mask_BK & (waypoints_BK3[..., 0] > 0) & (distance >= cfg.min_heading_distance)
    target = jnp.take_along_axis(offset, jnp.argmax(usable, axis=-1)[:, None, None], 1)[:, 0]
    target = jnp.where(jnp.any(usable, axis=-1)[:, None], target, jnp.array([1.0, 0.0]))
    derived = angles.path_angle(target[:, 0], target[:, 1])
    if start_heading_B is None:
        return start, derived
    given = jnp.asarray(start_heading_B, jnp.float32)
    return start, jnp.where(jnp.isnan(given), derived, given)


def init(key, cfg):
    """Fresh variables {'params': ...}."""
    caption = jnp.zeros((1, cfg.caption_dim))
    waypoints, mask = jnp.zeros((1, 1, 3)), jnp.zeros((1, 1), bool)
    return Controller(cfg).init(key, caption, waypoints, mask)


def abstract(cfg):
    """ShapeDtypeStructs of `init`'s tree: what converters and loaders validate against."""
    return shapes.init_shapes(init, cfg)


def num_parameters(params):
    return sum(int(np.prod(leaf.shape)) for leaf in jax.tree_util.tree_leaves(params))


def make_step_fn(params, cfg, caption_BC, waypoints_BK3, mask_BK):
    """(sorted waypoints, mask, caption gates, step) for stepping one frame at a time; rollout scans it."""
    model = Controller(cfg)
    waypoints, mask = sort_waypoints(jnp.asarray(waypoints_BK3, jnp.float32), jnp.asarray(mask_BK, bool))
    caption_gates = model.apply(params, jnp.asarray(caption_BC, jnp.float32), method=Controller.caption_gates)
    dynamic_kernel = model.apply(params, method=Controller.dynamic_kernel)

    def step(carry, frame, T):
        """carry (h, P[t], head[t]) -> new carry, (P[t], head[t], delta[t], speed[t], turn[t]); held for t >= T."""
        h, position, head = carry
        h_new, speed, turn, delta = model.apply(params, caption_gates, dynamic_kernel, h, position, head, frame,
                                                waypoints, mask, method=Controller.step)
        new_head = head + turn
        new_position = position + speed[:, None] * angles.path_direction(new_head)
        active = frame < T
        new_carry = jax.tree_util.tree_map(lambda new, old: jnp.where(active, new, old),
                                           (h_new, new_position, new_head), carry)
        return new_carry, (position, head, delta, speed, turn)

    return waypoints, mask, step


@struct.dataclass
class Rollout:
    """A rollout's per-frame outputs, [B, num_steps] each (P [B, num_steps, 2])."""

    P: jax.Array  # root path (x, z)
    head: jax.Array  # integrated travel heading (psi)
    delta: jax.Array  # yaw offset: facing - travel
    speed: jax.Array  # m/frame
    turn: jax.Array  # rad/frame


def rollout(variables, cfg, caption_BC: Float[Array, "B C"], waypoints_BK3: Float[Array, "B K 3"],
            mask_BK: Bool[Array, "B K"], T, num_steps=None, start_B2=None, start_heading_B=None, stop=None) -> Rollout:
    """The closed-loop rollout as one lax.scan of num_steps (default cfg.max_frames) steps.

    T (may be traced, <= num_steps) is the clip length: frames >= T hold the state at T. start_B2 /
    start_heading_B (optional) set P[0] and head[0] (a continuation's restart; a frame-0 waypoint wins for P[0];
    a NaN heading in a row keeps the one derived from its waypoints).
    stop (optional, traced, >= T, not batched): frames from `stop` on are not computed at all (P and head hold,
    delta, speed and turn are 0); a frame-dependent lax.cond, so a rollout padded to a frame bucket costs only
    the steps it needs. Waypoint frames must be integers in [0, T - 1], one target per frame (the request layer
    checks this: t2mjax/runtime/requests.py).
    """
    num_steps = cfg.max_frames if num_steps is None else num_steps
    waypoints, mask, step = make_step_fn(variables, cfg, caption_BC, waypoints_BK3, mask_BK)
    position, head = initial_state(cfg, waypoints, mask, start_B2, start_heading_B)
    # The carry takes the parameters' dtype (float32; float64 in gradient checks) so the scan's types agree.
    dtype = jnp.result_type(*jax.tree_util.tree_leaves(variables))
    h = jnp.zeros((waypoints.shape[0], cfg.hidden_dim), dtype)
    position, head = position.astype(dtype), head.astype(dtype)

    def scan_step(carry, frame):
        if stop is None:
            return step(carry, frame, T)

        def held(carry):
            zeros = jnp.zeros_like(carry[2])
            return carry, (carry[1], carry[2], zeros, zeros, zeros)

        return jax.lax.cond(frame < stop, lambda c: step(c, frame, T), held, carry)

    _, outputs = jax.lax.scan(scan_step, (h, position, head), jnp.arange(num_steps))
    return Rollout(*(jnp.moveaxis(x, 0, 1) for x in outputs))
