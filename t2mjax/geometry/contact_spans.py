"""Contact spans along the frame axis, found with cumulative ops and associative scans (no loop over frames).

Axis letters: T frames, D values per frame. Masks are [..., T] bool; per-frame values are [..., T, D]; the
frame axis is the last axis of a mask and the second last of values. Everything is jittable and batched over
the leading axes; the span structure comes from the (boolean) masks, so gradients flow through the values only.

A run is a maximal block of consecutive True frames of a mask. For every frame, `find_runs` gives the first
and last frame of the run it lies in, and, for frames outside runs, the end of the run before it and the
start of the run after it (used by the cleanup's blend in and out).
"""

from typing import NamedTuple

import jax.numpy as jnp
from jax import lax


class Runs(NamedTuple):
    """Run structure of a mask [..., T]; every field is [..., T]."""

    inside: jnp.ndarray  # bool: the frame belongs to a run
    is_start: jnp.ndarray  # bool: first frame of a run
    start: jnp.ndarray  # int32: first frame of the frame's run (meaningful where inside)
    end: jnp.ndarray  # int32: last frame of the frame's run (meaningful where inside)
    prev_end: jnp.ndarray  # int32: last frame of the latest run ending at or before t; -1 if none
    next_start: jnp.ndarray  # int32: first frame of the earliest run starting at or after t; T if none


def _shift_later(mask, fill):
    """mask[..., t - 1] at t (fill at t = 0)."""
    pad = jnp.full(mask.shape[:-1] + (1,), fill, mask.dtype)
    return jnp.concatenate([pad, mask[..., :-1]], axis=-1)


def _shift_earlier(mask, fill):
    """mask[..., t + 1] at t (fill at t = T - 1)."""
    pad = jnp.full(mask.shape[:-1] + (1,), fill, mask.dtype)
    return jnp.concatenate([mask[..., 1:], pad], axis=-1)


def velocity_support(contact, valid_len):
    """Frames whose position enters the forward velocity of a contact frame, as (mask, run starts) [..., T] bool.

    contact [..., T] bool, valid_len [...] int (frames from valid_len on are ignored). Velocities are
    fps x (p[t+1] - p[t]) with the last valid frame copying the one before, so a contact frame t involves
    t and t + 1, and a contact on the last valid frame involves the frame before it. Pinning these frames
    is what brings the contact frames' velocities to zero. The frame after a span belongs to that span, and
    whatever follows it starts a run of its own (runs of the mask alone would merge two steps one frame apart).
    """
    valid_len = jnp.broadcast_to(jnp.asarray(valid_len), contact.shape[:-1])[..., None]
    index = jnp.arange(contact.shape[-1])
    valid = index < valid_len
    contact = contact & valid
    last_in_contact = jnp.take_along_axis(contact, jnp.maximum(valid_len - 1, 0), axis=-1)
    after_span = _shift_later(contact, False) & ~contact
    support = (contact | after_span | ((index == valid_len - 2) & last_in_contact)) & valid
    starts = support & (~_shift_later(support, False) | _shift_later(after_span, False))
    return support, starts


def find_runs(mask, starts=None):
    """The Runs of a bool mask [..., T] (cumulative max / min over frame indices).

    starts [..., T] bool (default: where the mask turns on) marks the first frame of every run; a start
    inside a block of True frames splits it.
    """
    mask = jnp.asarray(mask, bool)
    axis = mask.ndim - 1
    frames = mask.shape[-1]
    index = jnp.broadcast_to(jnp.arange(frames, dtype=jnp.int32), mask.shape)
    is_start = mask & ~_shift_later(mask, False) if starts is None else mask & starts
    is_end = mask & (~_shift_earlier(mask, False) | _shift_earlier(is_start, False))
    none_before = jnp.full_like(index, -1)
    none_after = jnp.full_like(index, frames)
    start = lax.cummax(jnp.where(is_start, index, none_before), axis=axis)
    end = lax.cummin(jnp.where(is_end, index, none_after), axis=axis, reverse=True)
    prev_end = lax.cummax(jnp.where(is_end, index, none_before), axis=axis)
    next_start = lax.cummin(jnp.where(is_start, index, none_after), axis=axis, reverse=True)
    return Runs(mask, is_start, start, end, prev_end, next_start)


def gather_frames(values, frame_index):
    """values [..., T, D] at per-frame indices [..., T] (clipped into [0, T - 1]) -> [..., T, D]."""
    frame_index = jnp.clip(frame_index, 0, values.shape[-2] - 1)
    return jnp.take_along_axis(values, frame_index[..., None], axis=-2)


def _segmented_scan(values, resets, combine):
    """Inclusive scan of values [..., T, D] along frames that restarts where resets [..., T] is True."""

    def step(left, right):
        left_reset, left_value = left
        right_reset, right_value = right
        return left_reset | right_reset, jnp.where(right_reset, right_value, combine(left_value, right_value))

    _, scanned = lax.associative_scan(step, (resets[..., None], values), axis=values.ndim - 2)
    return scanned


def run_sum(values, runs):
    """For every frame inside a run, the sum of values [..., T, D] over that run; 0 outside runs.

    A difference of two cumulative sums (cheap to compile); the caller keeps the values small (offsets within
    a run, not absolute positions) so that float32 cancellation stays far below the values' scale.
    """
    inside = runs.inside[..., None]
    cumulative = jnp.cumsum(jnp.where(inside, values, 0.0), axis=-2)
    before_start = gather_frames(cumulative, runs.start - 1)
    before_start = jnp.where((runs.start >= 1)[..., None], before_start, 0.0)
    return jnp.where(inside, gather_frames(cumulative, runs.end) - before_start, 0.0)


def run_max(values, runs):
    """For every frame inside a run, the max of values [..., T, D] over that run; 0 outside runs (a segmented
    associative scan)."""
    inside = runs.inside[..., None]
    masked = jnp.where(inside, values, jnp.finfo(values.dtype).min)
    total = gather_frames(_segmented_scan(masked, runs.is_start, jnp.maximum), runs.end)
    return jnp.where(inside, total, 0.0)


def fade(distance, blend_frames):
    """Blend weight [...] for a frame `distance` frames outside a run: smoothstep from 1 (distance 0) down to
    0 at distance blend_frames + 1 and beyond."""
    x = jnp.clip(1.0 - distance / (blend_frames + 1.0), 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def blend_from_runs(values, runs, blend_frames):
    """Spread per-frame values [..., T, D] (meaningful inside runs) over the frames around the runs.

    Inside a run the value is kept with weight 1. A frame outside takes the value at the end of the run
    before it and at the start of the run after it, weighted by `fade` of its distance to each; where both
    weights sum above 1 they are normalised. Returns (blended [..., T, D], weight [..., T] in [0, 1]).
    """
    frames = values.shape[-2]
    index = jnp.arange(frames, dtype=values.dtype)
    has_prev = runs.prev_end >= 0
    has_next = runs.next_start < frames
    prev_weight = jnp.where(has_prev, fade(index - runs.prev_end, blend_frames), 0.0)
    next_weight = jnp.where(has_next, fade(runs.next_start - index, blend_frames), 0.0)
    total = prev_weight + next_weight
    mixed = (prev_weight[..., None] * gather_frames(values, runs.prev_end)
             + next_weight[..., None] * gather_frames(values, runs.next_start)) / jnp.maximum(total, 1.0)[..., None]
    blended = jnp.where(runs.inside[..., None], values, mixed.astype(values.dtype))
    weight = jnp.where(runs.inside, 1.0, jnp.minimum(total, 1.0)).astype(values.dtype)
    return blended, weight
