"""Files from the engine: clip.npz, BVH, mp4/gif, and the `t2mjax generate` / `t2mjax batch` runs."""

import os
import pathlib

import jax
import jax.numpy as jnp
import numpy as np

from t2mjax import buckets, motion
from t2mjax.constraints import ConstraintList
from t2mjax.engine import Engine

DEFAULT_BATCH_SIZE = 16

def save_clip(path, clip_result, seed=None, fps=30.0):
    """clip.npz: features [T, 369], joints [T, 30, 3], valid_len, controller_path [T, 2] (P), head, delta,
    waypoints [K, 3], caption, tokens, fps, follow_up_rounds (and seed when given). The keys are the ones
    t2mjax.render.render_clip_file reads."""
    arrays = dict(features=clip_result.features, joints=clip_result.joints, valid_len=np.int32(clip_result.valid_len),
                  controller_path=clip_result.path, head=clip_result.head, delta=clip_result.delta,
                  waypoints=clip_result.waypoints, caption=np.str_(clip_result.caption), tokens=clip_result.tokens,
                  fps=np.float32(fps), follow_up_rounds=np.int32(clip_result.follow_up_rounds))
    if seed is not None:
        arrays["seed"] = np.int64(seed)
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    staging = path.with_name(f".{path.stem}.partial.npz")
    np.savez(staging, **arrays)
    os.replace(staging, path)
    return path


def write_bvh_for(path, features, joints, fps=30.0, units="m"):
    """BVH of a generated clip: the root from `joints`, the limbs from the features' global rotations.

    Generated positions and rot6d are predicted separately and disagree, so the file holds the pose the
    rotations define (no tolerance against `joints`); returns the deviation write_bvh measured (metres).
    """
    from t2mjax import bvh

    rotations = np.asarray(motion.global_rotations(jnp.asarray(features)), np.float64)
    return bvh.write_bvh(path, np.asarray(joints, np.float64), rotations, fps=fps, units=units, tolerance_m=None)


def generate_to_files(bundle_dir, caption, waypoints, frames, seed, out, mp4=None, gif=None, bvh=None, bvh_units="m"):
    """`t2mjax generate`: one clip -> out (.npz), optionally an mp4/gif and a BVH. Returns the Clip."""
    engine = Engine.load(bundle_dir)
    waypoints = ConstraintList.empty() if waypoints is None else waypoints
    result = engine.generate([caption], [waypoints], frames, jax.random.PRNGKey(seed))[0]
    fps = engine.fps
    save_clip(out, result, seed=seed, fps=fps)
    print(f"{out}: {frames} frames, valid {result.valid_len}, {len(result.tokens)} body tokens "
          f"({result.follow_up_rounds} follow-up rounds)")
    if mp4 or gif:
        from t2mjax import render

        render.render_clip_file(out, mp4=mp4, gif=gif)
    if bvh:
        deviation = write_bvh_for(bvh, result.features, result.joints, fps=fps, units=bvh_units)
        print(f"{bvh}: rotation-driven pose, {deviation:.3g} m from the generated joint positions")
    return result


def generate_batch_to_files(bundle_dir, jobs, out_dir, batch_size=None, mp4=False, bvh=False, force=False):
    """`t2mjax batch`: jobs (cli.parse_jobs dicts) -> out_dir/<name>.npz (+ .mp4, .bvh).

    Jobs are grouped by (seed, frame bucket, waypoint bucket) and run batch_size at a time, one jitted first
    pass per group chunk; a job's seed keys its group, and its row in the chunk picks its draws.
    """
    from tqdm import tqdm

    from t2mjax import render

    batch_size = DEFAULT_BATCH_SIZE if batch_size is None else batch_size
    out_dir = pathlib.Path(out_dir)
    planned = [out_dir / f"{job['name']}{suffix}" for job in jobs
               for suffix in (".npz",) + ((".mp4",) if mp4 else ()) + ((".bvh",) if bvh else ())]
    existing = [str(p) for p in planned if p.exists()]
    if existing and not force:
        raise FileExistsError(f"{existing[0]}: already exists ({len(existing)} outputs do; pass --force to overwrite)")
    out_dir.mkdir(parents=True, exist_ok=True)
    engine = Engine.load(bundle_dir)
    fps = engine.fps
    groups = {}
    for job in jobs:
        bucket = (job["seed"], buckets.frame_bucket(job["frames"], engine.max_frames),
                  buckets.waypoint_bucket(max(1, len(job["waypoints"])), engine.max_waypoints))
        groups.setdefault(bucket, []).append(job)
    with tqdm(total=len(jobs), unit="clip", desc="t2mjax batch") as progress:
        for (seed, _, _), members in groups.items():
            for start in range(0, len(members), batch_size):
                chunk = members[start:start + batch_size]
                results = engine.generate([j["caption"] for j in chunk], [j["waypoints"] for j in chunk],
                                          [j["frames"] for j in chunk], jax.random.PRNGKey(seed))
                for job, result in zip(chunk, results):
                    target = out_dir / f"{job['name']}.npz"
                    save_clip(target, result, seed=seed, fps=fps)
                    if mp4:
                        render.render_clip_file(target, mp4=str(out_dir / f"{job['name']}.mp4"))
                    if bvh:
                        write_bvh_for(out_dir / f"{job['name']}.bvh", result.features, result.joints, fps=fps)
                progress.update(len(chunk))
    return len(jobs)
