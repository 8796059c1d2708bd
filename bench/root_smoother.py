"""How close t2mjax.smoothing is to the published root smoother, on the 8 shared clips.

Prints, per variant, the distance to the exact optimum of the published problem, the distance to the
pelvis, and the distance to the published smoothed-root targets in constraints.json (05, 06, 07).
Variants: the float32 smoother t2mjax uses, the same schedule in float64, the exact optimum (plain
full-resolution ADMM run to convergence in float64), and a closed-form quadratic smoother clamped to the tube.

    .venv/bin/python bench/root_smoother.py        (about a minute on 2 cores)
"""

import json
import pathlib
import sys

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))
from t2mjax import smoothing  # noqa: E402

EXAMPLES = pathlib.Path(__file__).resolve().parents[2] / "shared" / "data" / "kimodo-soma30-examples"


def exact_optimum(pelvis, margin=smoothing.MARGIN, iterations=20000, step=0.25):
    """min |D2 s|^2 s.t. |s - p| <= margin, by plain scaled ADMM at full resolution, run far past convergence."""
    d2 = smoothing.second_difference_matrix(len(pelvis))
    x_update = jnp.asarray(np.linalg.inv(d2.T @ d2 + step * np.eye(len(pelvis))) * step)
    pelvis = jnp.asarray(pelvis)

    def iteration(_, state):
        z, u = state
        x = x_update @ (z - u)
        z_next = smoothing._project_to_tube(x + u, pelvis, margin)
        return z_next, u + x - z_next

    z, _ = jax.lax.fori_loop(0, iterations, iteration, (pelvis, jnp.zeros_like(pelvis)))
    return np.asarray(z)


def quadratic_clamped(pelvis, smoothness, margin=smoothing.MARGIN):
    d2 = smoothing.second_difference_matrix(len(pelvis))
    smoothed = np.linalg.solve(np.eye(len(pelvis)) + smoothness * d2.T @ d2, pelvis)
    return np.asarray(smoothing._project_to_tube(jnp.asarray(smoothed), jnp.asarray(pelvis), margin))


def main():
    clips = sorted(p for p in EXAMPLES.glob("0*") if (p / "motion.npz").exists())
    pelvis = {c.name: np.load(c / "motion.npz")["posed_joints"][:, 0, [0, 2]].astype(np.float64) for c in clips}
    targets = {}
    for clip in clips:
        path = clip / "constraints.json"
        for entry in json.loads(path.read_text()) if path.exists() else []:
            if entry["type"] == "root2d":
                targets[clip.name] = (np.array(entry["frame_indices"]), np.array(entry["smooth_root_2d"]))

    optimum = {name: exact_optimum(p) for name, p in pelvis.items()}
    variants = {
        "raw pelvis": pelvis,
        "exact optimum": optimum,
        "t2mjax float64": {n: np.asarray(smoothing.smooth_root_xz(jnp.asarray(p))) for n, p in pelvis.items()},
        "t2mjax float32": {n: np.asarray(jax.jit(smoothing.smooth_root_xz)(jnp.asarray(p, jnp.float32)))
                           for n, p in pelvis.items()},
    }
    for smoothness in (100.0, 1000.0, 3000.0, 10000.0):
        variants[f"quadratic+clamp {smoothness:g}"] = {n: quadratic_clamped(p, smoothness) for n, p in pelvis.items()}

    reference = variants["t2mjax float64"]
    for label, paths in variants.items():
        to_optimum = np.concatenate([np.linalg.norm(paths[n] - optimum[n], axis=1) for n in pelvis])
        to_schedule = np.concatenate([np.linalg.norm(paths[n] - reference[n], axis=1) for n in pelvis])
        to_pelvis = np.concatenate([np.linalg.norm(paths[n] - pelvis[n], axis=1) for n in pelvis])
        per_target = []
        for name, (frames, values) in targets.items():
            error = np.linalg.norm(paths[name][frames] - values, axis=1)
            per_target.append(f"{name[:2]} {100 * error.mean():.2f}/{100 * error.max():.2f}")
        print(f"{label:24s} optimum max {100 * to_optimum.max():.2f} mean {100 * to_optimum.mean():.2f} cm | "
              f"schedule64 max {100 * to_schedule.max():.3f} cm | pelvis max {100 * to_pelvis.max():.2f} "
              f"mean {100 * to_pelvis.mean():.2f} cm | targets mean/max cm: {', '.join(per_target)}")


if __name__ == "__main__":
    main()
