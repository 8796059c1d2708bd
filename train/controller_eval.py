"""The controller trainer's own held-out figures (the published ones come from `t2mjax eval`).

Axis letters: N rows, T frames (the training window), K waypoints.

Two fixed sets, sparse-trajectory waypoints: num_eval_paths procedural paths of another seed, and every
window (stride `real_stride`) of the held-out clips. Per set, the median over rows of the waypoint error
(m, frames after 0), the heading error (deg, facing vs GT facing; over the windows that travel, since a body
standing in place faces where its capture had it, which no waypoint says: t2mjax.geometry.angles.travels) and the
jitter (deg/frame, every window; also split into travelling and standing windows).
"""

import functools

import jax
import numpy as np

from t2mjax import controller as ctrl
from t2mjax.text.caption_features import CAPTION_CLASSES
from train import data, losses, paths, waypoints

SPARSE = tuple(1.0 if mode == "sparse_trajectory" else 0.0 for mode in waypoints.MODES)


def _rows(path, facing, caption_NC, T, seed):
    wps, mask, _ = waypoints.sample_batch(np.random.default_rng(seed), path, SPARSE, T)
    return {"caption": caption_NC, "waypoints": wps, "mask": mask, "path": path, "facing": facing}


def eval_sets(tcfg, captions, seed, dataset=None, split="val"):
    """{"procedural": rows, "held_out": rows (when the split has windows)}."""
    T = tcfg.window
    generated = paths.generate_paths(tcfg.num_eval_paths, T, seed=[seed, 10 ** 6])
    names = [CAPTION_CLASSES[c] for c in generated["caption_class"]]
    sets = {"procedural": _rows(generated["path"], generated["facing"], captions.batch(names), T, [seed, 10 ** 6, 1])}
    windows = None if dataset is None or not dataset.positions(split) else data.fixed_windows(
        dataset, split, T, tcfg.real_stride)
    if windows is not None:
        sets["held_out"] = _rows(windows["path"], windows["facing"], captions.batch(windows["caption"]), T,
                                 [seed, 10 ** 6, 2])
    return sets


@functools.partial(jax.jit, static_argnums=(1, 2))  # module level: a resumed run in the process reuses it
def _metrics_of(params, ccfg, T, rows):
    out = ctrl.rollout(params, ccfg, rows["caption"], rows["waypoints"], rows["mask"], T, num_steps=T)
    return losses.clip_metrics(out, rows, T)


def make_evaluate(ccfg, tcfg, sets):
    """evaluate(state) -> {set/metric_median: float} over `sets`."""

    def evaluate(state):
        figures = {}
        for name, rows in sets.items():
            values = jax.device_get(_metrics_of(state["params"], ccfg, tcfg.window, rows))
            travels = np.asarray(values.pop("travels"))
            for metric, per_row in values.items():
                figures[f"{name}/{metric}_median"] = float(np.nanmedian(per_row)) if travels.any() or \
                    metric != "heading_error_deg" else float("nan")
            figures[f"{name}/travelling_windows"] = int(travels.sum())
            figures[f"{name}/standing_windows"] = int((~travels).sum())
            for part, selected in (("travelling", travels), ("standing", ~travels)):
                if selected.any():
                    figures[f"{name}/{part}/jitter_deg_per_frame_median"] = float(
                        np.median(np.asarray(values["jitter_deg_per_frame"])[selected]))
        return figures

    return evaluate
