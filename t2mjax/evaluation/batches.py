"""Cases -> padded bucket arrays, so that every jitted call of a bucket has the same shapes.

Axis letters: B rows (cases, padded), F frames (the frame bucket), K waypoint rows (K = F: a case constrains
at most every frame).

Cases are grouped by t2mjax.core.buckets.frame_bucket of their length; a bucket's cases run in chunks of the same
padded row count (a power of two up to batch_size), so no case of a bucket compiles anything new.
"""

import dataclasses

import numpy as np

from t2mjax.core import buckets


@dataclasses.dataclass(frozen=True)
class Chunk:
    frames: int  # F, the frame bucket
    rows: int  # B, the padded row count
    cases: tuple  # indices into the case list, at most `rows`


@dataclasses.dataclass(frozen=True)
class ChunkArrays:
    body: np.ndarray  # [B, F, 369] float32: each case's window of its clip, the last frame held past its end
    frames: np.ndarray  # [B] int32: each case's T
    canonical: np.ndarray  # [B] bool
    waypoints: np.ndarray  # [B, K, 3] float32 rows (frame, x, z), sorted by frame
    mask: np.ndarray  # [B, K] bool


def plan_chunks(cases, bucket_limit, batch_size):
    """The chunks of `cases`: grouped by frame bucket (below bucket_limit, then bucket_limit), in case order."""
    if isinstance(batch_size, bool) or not isinstance(batch_size, (int, np.integer)) or batch_size < 1:
        raise ValueError(f"batch_size: must be an integer >= 1, got {batch_size!r}")
    longest = max(case.frames for case in cases)
    if bucket_limit < longest:
        raise ValueError(f"bucket_limit: {bucket_limit} is below the longest case ({longest} frames)")
    groups = {}
    for index, case in enumerate(cases):
        groups.setdefault(buckets.frame_bucket(case.frames, bucket_limit), []).append(index)
    chunks = []
    for frames, members in sorted(groups.items()):
        rows = min(buckets.batch_bucket(len(members)), int(batch_size))
        chunks += [Chunk(frames, rows, tuple(members[start:start + rows])) for start in range(0, len(members), rows)]
    return chunks


def _window(features_T369, start, frames, padded):
    window = np.asarray(features_T369[start:start + frames], np.float32)
    return np.concatenate([window, np.repeat(window[-1:], padded - frames, axis=0)], axis=0)


def chunk_arrays(chunk, cases, dataset, positions):
    """The padded arrays of one chunk; rows past its cases repeat its first case (their results are dropped)."""
    members = list(chunk.cases) + [chunk.cases[0]] * (chunk.rows - len(chunk.cases))
    body, frames, canonical, waypoints, mask = [], [], [], [], []
    for index in members:
        case = cases[index]
        body.append(_window(dataset.features(positions[index]), case.start, case.frames, chunk.frames))
        frames.append(case.frames)
        canonical.append(case.canonical)
        rows, valid = case.constraints.to_arrays(case.frames, chunk.frames)
        waypoints.append(rows)
        mask.append(valid)
    return ChunkArrays(np.stack(body), np.asarray(frames, np.int32), np.asarray(canonical, bool),
                       np.stack(waypoints), np.stack(mask))
