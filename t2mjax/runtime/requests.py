"""The engine's edge: every rule a generation request must satisfy, then its padding into bucketed arrays.

Axis letters: B batch (padded), K waypoints (the waypoint bucket), C caption feature width.
Nothing inside the jitted passes checks its inputs again; this module is where a bad request gets an error
naming the field and the rule.
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from t2mjax.core import buckets
from t2mjax.geometry.constraints import ConstraintList


def check_key(key, field="key"):
    """One PRNG key as uint32 [2] (jax.random.PRNGKey(seed) or jax.random.key(seed))."""
    expected = f"{field}: expected one PRNG key (jax.random.PRNGKey(seed) or jax.random.key(seed))"
    if hasattr(key, "dtype") and jax.dtypes.issubdtype(key.dtype, jax.dtypes.prng_key):
        key = jax.random.key_data(key)
    try:
        key = jnp.asarray(key)
    except (TypeError, ValueError):  # a str, None, a ragged list: nothing jax can hold
        raise ValueError(f"{expected}, got {type(key).__name__} {key!r:.60}") from None
    if key.shape != (2,) or key.dtype != jnp.uint32:
        raise ValueError(f"{expected}, got shape {key.shape} dtype {key.dtype}")
    return key


def check_batch_size(size, field="min_batch"):
    """A padded batch size: an integer in [1, buckets.MAX_BATCH] (a larger one would allocate without end)."""
    if isinstance(size, bool) or not isinstance(size, (int, np.integer)) or not 1 <= size <= buckets.MAX_BATCH:
        raise ValueError(f"{field}: must be an integer in [1, {buckets.MAX_BATCH}], got {size!r}")
    return int(size)


def row_keys(key, batch, padded):
    """Each row's key, uint32 [padded, 2]. `key` is one key (row b gets fold_in(key, b): a row's draws depend on
    its position) or a list of `batch` keys (a row's draws depend on its own key only)."""
    if isinstance(key, (list, tuple)):
        if len(key) != batch:
            raise ValueError(f"key: got {len(key)} keys for {batch} rows (give one key, or one per row)")
        rows = [np.asarray(check_key(k, f"key[{index}]")) for index, k in enumerate(key)]
        return np.stack(rows + [rows[0]] * (padded - batch)).astype(np.uint32)
    key = jax.random.wrap_key_data(check_key(key))
    folded = jax.vmap(jax.random.fold_in, in_axes=(None, 0))(key, jnp.arange(padded))
    return np.asarray(jax.random.key_data(folded), np.uint32)


def check_caption(caption, field="caption"):
    """A non-empty string or a caption feature array (its width is checked where the encoder is known)."""
    if isinstance(caption, str):
        if not caption.strip():
            raise ValueError(f"{field}: must not be empty")
    elif not hasattr(caption, "shape") and not isinstance(caption, (list, tuple)):
        raise ValueError(f"{field}: expected a caption string or a feature array, got {type(caption).__name__}")
    return caption


def check_captions(captions, field="captions"):
    """A non-empty list of captions (check_caption)."""
    if isinstance(captions, str):
        raise ValueError(f"{field}: expected a list of captions, got a single str (wrap it in a list)")
    captions = list(captions)
    if not captions:
        raise ValueError(f"{field}: the list is empty; at least one caption is required")
    if len(captions) > buckets.MAX_BATCH:
        raise ValueError(f"{field}: {len(captions)} captions is more than the {buckets.MAX_BATCH} one call takes; "
                         f"split the list")
    return [check_caption(caption, f"{field}[{index}]") for index, caption in enumerate(captions)]


def check_lengths(T, batch, max_frames):
    """Per-row clip lengths: one T for every row or a list of B, each an integer in [1, max_frames]."""
    lengths = list(T) if isinstance(T, (list, tuple, np.ndarray)) else [T] * batch
    if len(lengths) != batch:
        raise ValueError(f"T: got {len(lengths)} clip lengths for {batch} captions")
    for index, length in enumerate(lengths):
        if isinstance(length, bool) or not isinstance(length, (int, np.integer)) or not 1 <= length <= max_frames:
            where = "T" if len(set(map(repr, lengths))) == 1 else f"T[{index}]"
            raise ValueError(f"{where}: must be an integer in [1, max_frames] = [1, {max_frames}], got {length!r}")
    return [int(length) for length in lengths]


def check_constraints(constraints, max_waypoints, field="constraints"):
    if not isinstance(constraints, ConstraintList):
        raise ValueError(f"{field}: expected a ConstraintList, got {type(constraints).__name__}")
    if len(constraints) > max_waypoints:
        raise ValueError(f"{field}: {len(constraints)} waypoints is more than max_waypoints = {max_waypoints}")
    return constraints


@dataclasses.dataclass(frozen=True)
class PaddedBatch:
    """A validated batch as host arrays, padded to its buckets (rows past `batch` are padding)."""

    batch: int
    frames: int  # the frame bucket
    caption: np.ndarray  # [B, C] float32
    waypoints: np.ndarray  # [B, K, 3] float32, sorted by frame
    mask: np.ndarray  # [B, K] bool
    T: np.ndarray  # [B] int32
    keys: np.ndarray  # [B, 2] uint32


def pad_batch(features_BC, constraint_lists, lengths, key, num_devices, max_frames, max_waypoints, frame_offset=0,
              min_batch=1):
    """Pad validated rows to (batch, frame, waypoint) buckets. Waypoints of row b are checked against its T
    (`frame_offset` is subtracted from their frames: a continuation numbers its segment from 0). The batch pads to
    the bucket of max(rows, min_batch): a fixed min_batch makes every call of a job list one shape."""
    batch = len(lengths)
    padded = buckets.batch_bucket(max(batch, min_batch), num_devices)
    count = buckets.waypoint_bucket(max(1, max(len(c) for c in constraint_lists)), max_waypoints)
    waypoints = np.zeros((padded, count, 3), np.float32)
    mask = np.zeros((padded, count), bool)
    for index, (constraints, length) in enumerate(zip(constraint_lists, lengths)):
        try:
            waypoints[index], mask[index] = constraints.to_arrays(length + frame_offset, count)
        except ValueError as error:
            raise ValueError(f"constraint_lists[{index}]: {error}") from None
    waypoints[:, :, 0] -= np.where(mask, frame_offset, 0)
    caption = np.zeros((padded, features_BC.shape[1]), np.float32)
    caption[:batch] = features_BC
    T = np.full((padded,), lengths[0], np.int32)
    T[:batch] = lengths
    return PaddedBatch(batch=batch, frames=buckets.frame_bucket(max(lengths), max_frames), caption=caption,
                       waypoints=waypoints, mask=mask, T=T, keys=row_keys(key, batch, padded))


def speed_notes(constraints, max_speed, fps, start=None, frame_offset=0):
    """Warnings for waypoints the path cannot reach at the speeds the controller was trained on.

    The path starts at the frame-0 waypoint, else at `start` (default the origin) at frame `frame_offset`; each
    waypoint needs the straight-line speed from the one before it. A request beyond `max_speed` (m/s) is kept,
    not refused: the controller tries, and misses by how much the note says."""
    rows = sorted((item.frame, item.value) for item in constraints)
    previous = (frame_offset, tuple(start) if start is not None else (0.0, 0.0))
    if rows and rows[0][0] == frame_offset:
        previous = rows.pop(0)
    notes = []
    for frame, value in rows:
        distance = float(np.hypot(value[0] - previous[1][0], value[1] - previous[1][1]))
        speed = distance * fps / max(frame - previous[0], 1)
        if speed > max_speed:
            notes.append(f"warning: the waypoint at frame {frame} is {distance:.3g} m from the one before (frame "
                         f"{previous[0]}):"
                         f" {speed:.3g} m/s, beyond the {max_speed:g} m/s the controller was trained on; the path "
                         f"will likely miss it")
        previous = (frame, value)
    return notes
