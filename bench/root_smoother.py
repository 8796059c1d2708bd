"""How close t2mjax.geometry.smoothing is to Kimodo's root smoother schedule, on the 8 shared clips.

Prints, per clip and over all frames: float32 t2mjax (one clip per call, and in padded batches) against the
schedule run in float64 numpy (tests/test_smoothing.py, written from docs/SMOOTHING.md); the distance of the
root to the pelvis; how far the root moved from t2mjax's previous smoother (the same levels without the
final averaging pass, projected back onto the tube); the distance to the smoothed-root targets of
constraints.json (05, 06, 07).

    .venv/bin/python -m bench.root_smoother        (about half a minute on 2 cores)
"""

import functools
import json
import pathlib

import jax
import jax.numpy as jnp
import numpy as np

REPO = pathlib.Path(__file__).resolve().parents[1]
from t2mjax.geometry import smoothing
from tests.conftest import EXAMPLES
from tests.test_smoothing import kimodo_schedule_float64


def previous_smoother(pelvis):
    """The smoother before the final pass was added: levels as in Kimodo, last level's ADMM iterate projected."""
    pelvis = jnp.asarray(pelvis, jnp.float32)
    path = jnp.broadcast_to(jnp.mean(pelvis, axis=-2, keepdims=True), pelvis.shape)
    for stride in smoothing.level_strides(pelvis.shape[-2]):
        level = pelvis[::stride]
        coarse = smoothing._admm_at_level(level, path[::stride], smoothing._x_update_band(len(level)),
                                          smoothing.MARGIN, smoothing.ADMM_ITERATIONS, smoothing.OVER_RELAXATION)
        path = coarse if stride == 1 else smoothing._refine(path, coarse, stride)
    return np.asarray(smoothing._project_to_tube(path, pelvis, smoothing.MARGIN))


def padded_batches(pelvis_by_name):
    """t2mjax.geometry.smoothing.smooth_root_xz_padded on the clips grouped by level strides, padded to 2^(k+1)."""
    groups = {}
    for name, pelvis in pelvis_by_name.items():
        groups.setdefault(smoothing.level_strides(len(pelvis)), []).append(name)
    out = {}
    for names in groups.values():
        lengths = np.array([len(pelvis_by_name[n]) for n in names])
        padded_frames = 2 ** (int(np.log2(lengths.max())) + 1)
        rows = np.zeros((len(names), padded_frames, 2), np.float32)
        for row, name in enumerate(names):
            rows[row, :lengths[row]] = pelvis_by_name[name]
        strides, matrices = smoothing.padded_level_matrices(lengths, padded_frames)
        run = jax.jit(functools.partial(smoothing.smooth_root_xz_padded, strides=strides))
        result = np.asarray(run(rows, lengths, matrices=matrices))
        out.update({name: result[row, :lengths[row]] for row, name in enumerate(names)})
    return out


def main():
    clips = sorted(p for p in EXAMPLES.glob("0*") if (p / "motion.npz").exists())
    pelvis = {c.name: np.load(c / "motion.npz")["posed_joints"][:, 0][:, (0, 2)] for c in clips}
    reference = {n: kimodo_schedule_float64(p) for n, p in pelvis.items()}
    single = {n: np.asarray(jax.jit(smoothing.smooth_root_xz)(jnp.asarray(p))) for n, p in pelvis.items()}
    padded = padded_batches(pelvis)
    previous = {n: previous_smoother(p) for n, p in pelvis.items()}

    def norms(a, b):
        return np.linalg.norm(np.asarray(a, np.float64) - np.asarray(b, np.float64), axis=1)

    print("clip | frames | float32 vs float64 max mm | padded vs float64 max mm | root-pelvis max / mean cm | "
          "moved from previous smoother max / mean cm")
    for name in pelvis:
        to_pelvis, moved = norms(single[name], pelvis[name]), norms(single[name], previous[name])
        print(f"{name} | {len(pelvis[name])} | {1e3 * norms(single[name], reference[name]).max():.3f} | "
              f"{1e3 * norms(padded[name], reference[name]).max():.3f} | {1e2 * to_pelvis.max():.2f} / "
              f"{1e2 * to_pelvis.mean():.2f} | {1e2 * moved.max():.2f} / {1e2 * moved.mean():.2f}")
    everything = {label: np.concatenate([norms(paths[n], other[n]) for n in pelvis]) for label, paths, other in
                  (("single", single, reference), ("padded", padded, reference), ("pelvis", single, pelvis),
                   ("moved", single, previous))}
    print(f"all frames: float32 vs float64 max {1e3 * everything['single'].max():.3f} mm, padded "
          f"{1e3 * everything['padded'].max():.3f} mm; root-pelvis max {1e2 * everything['pelvis'].max():.2f} cm "
          f"mean {1e2 * everything['pelvis'].mean():.2f} cm; moved max {1e2 * everything['moved'].max():.2f} cm "
          f"mean {1e2 * everything['moved'].mean():.2f} cm")
    for clip in clips:
        path = clip / "constraints.json"
        for entry in json.loads(path.read_text()) if path.exists() else []:
            if entry["type"] == "root2d":
                frames, targets = np.array(entry["frame_indices"]), np.array(entry["smooth_root_2d"])
                for label, paths in (("t2mjax", single), ("previous", previous), ("pelvis", pelvis)):
                    error = np.linalg.norm(paths[clip.name][frames] - targets, axis=1)
                    print(f"{clip.name} root2d targets, {label}: mean {1e2 * error.mean():.2f} cm, "
                          f"max {1e2 * error.max():.2f} cm")


if __name__ == "__main__":
    main()
