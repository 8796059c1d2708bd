"""The controller's real data, from a dataset built by `t2mjax data build` (t2mjax.data).

Axis letters: B batch, T frames (the training window), N body windows of the pool.

- Real rows: t2mjax.data's grain pipeline (a seeded shuffle of the split's clips, a random window of T frames
  and its best caption), with each window's smoothed root path (from its first frame), GT facing
  (psi = pi/2 - heading, unwrapped: t2mjax.data.transforms.ControllerTargets) and its own 369-d features as
  the body the body-aware losses recompose.
- Bodies for procedural rows: every window of T frames at a stride of the split's clips, grouped by caption
  class (t2mjax.text.caption_features.caption_class); a procedural row of class c borrows one of class c, with its
  caption. Clips shorter than T give no window; a split with none at all is an error.
"""

import grain
import numpy as np

from t2mjax.geometry import motion
from t2mjax.text.caption_features import CAPTION_CLASSES, caption_class
from t2mjax.data import loader, records, transforms


def path_and_facing(features):
    """(path [..., T, 2], facing [..., T]) from 369-d features: the smoothed root and psi = pi/2 - theta."""
    root = np.asarray(motion.root(features))
    theta = np.asarray(motion.heading_angle(features))
    return root[..., [0, 2]].astype(np.float32), np.unwrap(np.pi / 2 - theta, axis=-1).astype(np.float32)


class WithBody(grain.transforms.Map):
    """A RandomWindow element -> ControllerTargets' {path, facing, caption, clip, start} plus "body" [T, 369]."""

    def map(self, element):
        return {**transforms.ControllerTargets().map(element), "body": np.asarray(element["features"], np.float32)}


def long_enough(dataset, split, window):
    """Positions of `split` with at least `window` frames; ValueError naming the longest clip when none is."""
    if dataset.kind != records.SOMA369:
        raise ValueError(f"dataset: the controller trains on {records.SOMA369} clips, {dataset.directory} holds "
                         f"{dataset.kind}")
    positions = dataset.positions(split, min_frames=window)
    if not positions:
        lengths = [dataset.clips[p]["frames"] for p in dataset.positions(split)]
        longest = max(lengths) if lengths else 0
        raise ValueError(f"dataset: no {split!r} clip of {dataset.directory} has a path of at least window = "
                         f"{window} frames (the longest has {longest}); lower --window or add longer clips")
    return positions


def short_clips(dataset, split, window):
    """Ids of the clips of `split` too short for the window (they are not used; the run log says so)."""
    return [dataset.clips[p]["id"] for p in dataset.positions(split) if dataset.clips[p]["frames"] < window]


def real_loader(dataset, *, window, batch_size, seed, split, worker_count=0):
    """grain batches {path [B, T, 2], facing [B, T], caption [B], body [B, T, 369], clip, start} of `split`."""
    long_enough(dataset, split, window)
    return loader.make_loader(dataset, [transforms.RandomWindow(window), WithBody()], batch_size=batch_size,
                              seed=seed, split=split, min_frames=window, worker_count=worker_count)


class BodyPool:
    """Body windows of T frames (every `stride` frames of each long-enough clip of `split`) by caption class."""

    def __init__(self, dataset, split, window, stride):
        self.dataset, self.window = dataset, window
        self.entries = {name: [] for name in CAPTION_CLASSES}  # class -> [(position, start, caption)]
        for position in long_enough(dataset, split, window):
            segments = np.array([[c["start"], c["end"]] for c in dataset.clips[position]["captions"]], np.int64)
            texts = tuple(c["text"] for c in dataset.clips[position]["captions"])
            for start in range(0, dataset.clips[position]["frames"] - window + 1, stride):
                overlap = np.minimum(segments[:, 1], start + window) - np.maximum(segments[:, 0], start)
                caption = texts[int(np.argmax(overlap))]  # the most-overlapping segment (the earliest on a tie)
                self.entries[caption_class(caption)].append((position, start, caption))

    def classes_without_bodies(self):
        return [name for name, entries in self.entries.items() if not entries]

    def draw_any(self, rng):
        """(body, caption) of a random window of any class (for a class the split has no window of)."""
        entries = [entry for group in self.entries.values() for entry in group]
        position, start, caption = entries[int(rng.integers(len(entries)))]
        return np.asarray(self.dataset.features(position)[start:start + self.window], np.float32), caption

    def draw(self, rng, class_index):
        """(body [T, 369] float32, caption) of a random window of the class, or None when it has none."""
        entries = self.entries[CAPTION_CLASSES[class_index]]
        if not entries:
            return None
        position, start, caption = entries[int(rng.integers(len(entries)))]
        body = np.asarray(self.dataset.features(position)[start:start + self.window], np.float32)
        return body, caption


def fixed_windows(dataset, split, window, stride):
    """Every window of `split` at `stride` (for evaluation): {path [N, T, 2], facing [N, T], caption [N], clip [N]}
    or None when the split has no clip of `window` frames."""
    rows = {"path": [], "facing": [], "caption": [], "clip": []}
    for position in dataset.positions(split, min_frames=window):
        features = np.asarray(dataset.features(position), np.float32)
        texts = [c["text"] for c in dataset.clips[position]["captions"]]
        for start in range(0, len(features) - window + 1, stride):
            path, facing = path_and_facing(features[start:start + window])
            rows["path"].append(path - path[:1])
            rows["facing"].append(facing)
            rows["caption"].append(texts[0] if len(texts) == 1 else transforms.caption_for_window(
                np.array([[c["start"], c["end"]] for c in dataset.clips[position]["captions"]]), tuple(texts),
                start, window, np.random.default_rng(0)))
            rows["clip"].append(dataset.clips[position]["id"])
    if not rows["path"]:
        return None
    return {"path": np.stack(rows["path"]), "facing": np.stack(rows["facing"]), "caption": rows["caption"],
            "clip": rows["clip"]}
