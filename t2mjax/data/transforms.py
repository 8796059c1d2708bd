"""Per-element grain transforms the trainers choose from: windows, normalisation, controller targets, GPT rows.

Axis letters: T frames (of a window), C feature width, A active dims, N tokens.
A source record is {"features" [T_clip, C] (memory-mapped), "clip" position, "clip_id", "segments"
[S, 2] frames, "captions" (S texts)}. Transforms are numpy only (they run in grain's worker processes)
and draw randomness only from the generator grain hands them, so a pipeline is reproducible from its
seed and resumable from its iterator state.
"""

import grain
import numpy as np

from t2mjax.geometry import motion


def caption_for_window(segments, captions, start, frames, rng):
    """The caption whose segment overlaps frames [start, start + frames) most (ties: a random one)."""
    overlap = np.minimum(segments[:, 1], start + frames) - np.maximum(segments[:, 0], start)
    best = np.flatnonzero(overlap == overlap.max())
    return captions[int(best[rng.integers(len(best))])]


class RandomWindow(grain.transforms.RandomMap):
    """A window of `frames` consecutive frames at a uniform random start, with its best caption:
    {"features" [frames, C] float32, "clip", "start", "caption"}. Clips must have >= `frames` frames (the
    loaders select them with min_frames)."""

    def __init__(self, frames):
        if not isinstance(frames, int) or frames < 1:
            raise ValueError(f"frames: must be an integer >= 1, got {frames!r}")
        self.frames = frames

    def random_map(self, element, rng):
        features = element["features"]
        if len(features) < self.frames:
            raise ValueError(f"features: clip {element['clip_id']} has {len(features)} frames < window {self.frames}")
        start = int(rng.integers(0, len(features) - self.frames + 1))
        caption = caption_for_window(element["segments"], element["captions"], start, self.frames, rng)
        return {"features": np.array(features[start:start + self.frames], np.float32), "clip": element["clip"],
                "start": start, "caption": caption}


class Normalise(grain.transforms.Map):
    """features -> (features[:, active] - mean) / std: [T, A] float32 (active=None keeps every dim)."""

    def __init__(self, mean, std, active_dims=None):
        self.mean, self.std = np.asarray(mean, np.float32), np.asarray(std, np.float32)
        self.active_dims = None if active_dims is None else np.asarray(active_dims, np.int64)
        width = self.mean.shape[0] if self.active_dims is None else self.active_dims.shape[0]
        if self.mean.shape != (width,) or self.std.shape != (width,) or np.any(self.std <= 0):
            raise ValueError(f"mean, std: expected shape ({width},) each with std > 0, got {self.mean.shape} and "
                             f"{self.std.shape}")

    def map(self, element):
        features = element["features"]
        if self.active_dims is not None:
            features = features[:, self.active_dims]
        return {**element, "features": ((features - self.mean) / self.std).astype(np.float32)}


class ControllerTargets(grain.transforms.Map):
    """369-d window -> {"path" [T, 2] smoothed root (x, z) from the window's first frame, "facing" [T]
    psi = pi/2 - heading, unwrapped (train/data.py's conventions), "caption", "clip", "start"}."""

    def map(self, element):
        features = element["features"]
        ground = features[:, (motion.ROOT.start, motion.ROOT.start + 2)]
        cos_sin = features[:, motion.HEADING]
        facing = np.unwrap(np.pi / 2 - np.arctan2(cos_sin[:, 1], cos_sin[:, 0]))
        return {"path": (ground - ground[:1]).astype(np.float32), "facing": facing.astype(np.float32),
                "caption": element["caption"], "clip": element["clip"], "start": element["start"]}


class TokenRow(grain.transforms.RandomMap):
    """T2M-GPT's training row (T2M_GPT_SPEC.md 3.2) from pre-computed token ids per clip:
    a random caption; its segment's tokens (frames // frames_per_token); with probability 1/3 one token
    dropped at the head or the tail; rows longer than block_size - 1 cropped at a random start (END only
    when the crop reaches the clip's end); END, then PAD to block_size.
    Output {"ids" [block_size] int32, "length" (real tokens), "has_end", "caption", "clip"}."""

    def __init__(self, tokens_by_clip, block_size=51, end_id=512, pad_id=513, frames_per_token=4):
        self.tokens_by_clip = {k: np.asarray(v, np.int32) for k, v in tokens_by_clip.items()}
        self.block_size, self.end_id, self.pad_id = block_size, end_id, pad_id
        self.frames_per_token = frames_per_token

    def random_map(self, element, rng):
        ids = self.tokens_by_clip.get(element["clip_id"])
        if ids is None:
            raise KeyError(f"tokens_by_clip: no token ids for clip {element['clip_id']!r}")
        choice = int(rng.integers(len(element["captions"])))
        start, end = element["segments"][choice] // self.frames_per_token
        ids = ids[start:max(end, start + 1)]
        if len(ids) > 1 and rng.integers(3) == 0:
            ids = ids[:-1] if rng.integers(2) == 0 else ids[1:]
        reaches_end = True
        if len(ids) > self.block_size - 1:
            offset = int(rng.integers(len(ids) - (self.block_size - 1) + 1))
            reaches_end = offset + self.block_size - 1 == len(ids)
            ids = ids[offset:offset + self.block_size - 1]
        row = np.full(self.block_size, self.pad_id, np.int32)
        row[:len(ids)] = ids
        if reaches_end:
            row[len(ids)] = self.end_id
        return {"ids": row, "length": np.int32(len(ids)), "has_end": reaches_end,
                "caption": element["captions"][choice], "clip": element["clip"]}
