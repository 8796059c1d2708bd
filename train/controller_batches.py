"""The controller's training batches: procedural paths mixed with real windows, waypoints in the five modes.

Axis letters: B batch, T frames (the window), K waypoints (= T, padded), C caption feature width.

Each batch has round(real_share * B) real rows (train/data.py's grain loader over the training clips, each
row turned by a random angle about its start: the path and the facing, not the body, which the recompose
places anyway) and the rest procedural (train/paths.py, seeded by (seed, step)). Procedural rows take a
caption of a training window of their caption class and, when the body-aware terms are on, that window's
body (train/data.py's BodyPool); a class with no training window keeps its class name as caption and
borrows a body of any class. MixedBatches is an iterator with get_state / set_state (the grain state and the
step), so train/loop.py's checkpoints resume it where it was. A share free_share of the real rows ("free")
keeps only its start waypoint and gets its GT start heading: with nothing to say how fast or where, the
controller must take both from the caption (an elderly walk is slower than an active one).
"""

import numpy as np

from t2mjax.text.caption_features import CAPTION_CLASSES
from train import data, paths, waypoints


def turn(path_BT2, facing_BT, angle_B):
    """Paths and facings turned by angle_B about the origin (psi convention: facing + angle)."""
    c, s = np.cos(angle_B)[:, None], np.sin(angle_B)[:, None]
    x, z = path_BT2[..., 0], path_BT2[..., 1]
    return np.stack([c * x - s * z, s * x + c * z], -1).astype(np.float32), (facing_BT + angle_B[:, None]).astype(
        np.float32)


def real_rows(tcfg):
    return int(round(tcfg.real_share * tcfg.batch_size))


class MixedBatches:
    """Iterator of host batches {caption [B, C], waypoints [B, K, 3], mask [B, K], path [B, T, 2], facing [B, T],
    is_real [B], free [B], start_heading [B] (NaN: derived from the waypoints)} (+ body [B, T, 369] when
    tcfg.body_aware)."""

    def __init__(self, tcfg, captions, seed, dataset=None, split="train", workers=0):
        self.tcfg, self.captions, self.seed, self.step = tcfg, captions, int(seed), 0
        self.num_real = real_rows(tcfg) if dataset is not None else 0
        self.pool = None if dataset is None else data.BodyPool(dataset, split, tcfg.window, tcfg.real_stride)
        if tcfg.body_aware and self.pool is None:
            raise ValueError("body-aware terms: need --dataset (the bodies they recompose come from its clips)")
        self.real = None
        if self.num_real:
            self.real = iter(data.real_loader(dataset, window=tcfg.window, batch_size=self.num_real, seed=seed,
                                              split=split, worker_count=workers))

    def __iter__(self):
        return self

    def get_state(self):
        return {"step": self.step, "real": None if self.real is None else self.real.get_state()}

    def set_state(self, state):
        self.step = int(state["step"])
        if self.real is not None:
            self.real.set_state(state["real"])

    def _procedural(self, rng, num):
        generated = paths.generate_paths(num, self.tcfg.window, [self.seed, self.step, 1])
        captions, bodies = [], []
        for class_index in generated["caption_class"]:
            drawn = None if self.pool is None else self.pool.draw(rng, int(class_index))
            if drawn is None and self.pool is not None and self.tcfg.body_aware:
                drawn = (self.pool.draw_any(rng)[0], CAPTION_CLASSES[class_index])
            captions.append(CAPTION_CLASSES[class_index] if drawn is None else drawn[1])
            bodies.append(None if drawn is None else drawn[0])
        return generated["path"], generated["facing"], captions, bodies

    def __next__(self):
        tcfg = self.tcfg
        rng = np.random.default_rng([self.seed, self.step])
        num_procedural = tcfg.batch_size - self.num_real
        path, facing, captions, bodies = self._procedural(rng, num_procedural)
        if self.num_real:
            real = next(self.real)
            real_path, real_facing = turn(np.asarray(real["path"]), np.asarray(real["facing"]),
                                          rng.uniform(-np.pi, np.pi, self.num_real))
            path = np.concatenate([path, real_path])
            facing = np.concatenate([facing, real_facing])
            captions = captions + [str(text) for text in real["caption"]]
            bodies = bodies + list(np.asarray(real["body"]))
        wps, mask, _ = waypoints.sample_batch(rng, path, tcfg.mode_probabilities, tcfg.window)
        free = np.zeros(tcfg.batch_size, bool)
        if self.num_real and tcfg.free_share > 0:  # drawn last, so a run without free rows keeps its batches
            free[num_procedural:] = rng.random(self.num_real) < tcfg.free_share
            wps, mask = waypoints.start_only(wps, mask, path, free)
        batch = {"caption": self.captions.batch(captions), "waypoints": wps, "mask": mask,
                 "path": path.astype(np.float32), "facing": facing.astype(np.float32),
                 "is_real": np.arange(tcfg.batch_size) >= num_procedural, "free": free,
                 "start_heading": np.where(free, waypoints.start_heading(path, facing), np.nan).astype(np.float32)}
        if tcfg.body_aware:
            batch["body"] = np.stack(bodies).astype(np.float32)
        self.step += 1
        return batch


def training_captions(dataset, split):
    """Every caption text a batch can carry: the split's captions and the class names (procedural fallback)."""
    texts = set(CAPTION_CLASSES)
    if dataset is not None:
        for position in dataset.positions(split):
            texts.update(entry["text"] for entry in dataset.clips[position]["captions"])
    return sorted(texts)
