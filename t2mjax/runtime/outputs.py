"""Files from the engine: clip.npz, BVH, mp4/gif, and the `t2mjax generate` / `t2mjax batch` runs.

Every file is written under a staging name and renamed when complete, so a file with its final name is whole;
`t2mjax batch` relies on that to resume: a job whose outputs exist (and whose npz records the same job and bundle)
is done, a job with an npz but a missing render is only rendered, everything else runs.
"""

import dataclasses
import hashlib
import json
import os
import pathlib
import sys
import tempfile

import jax
import jax.numpy as jnp
import numpy as np

from t2mjax.core import buckets, staged_files
from t2mjax.geometry import motion
from t2mjax.geometry.constraints import ConstraintList
from t2mjax.runtime.results import Clip

DEFAULT_BATCH_SIZE = 16
CLIP_SUFFIX = ".npz"
BATCH_LOCK_NAME = "t2mjax-batch"  # held as .t2mjax-batch.lock in the output folder while a batch runs


def save_clip(path, clip_result, seed=None, fps=30.0, job=None, replace=True):
    """clip.npz: features [T, 369], joints [T, 30, 3], valid_len, controller_path [T, 2] (P), head, delta,
    waypoints [K, 3], caption, tokens, fps, follow_up_rounds, notes, tau (and seed, job when given). The keys are the
    ones t2mjax.files.render.render_clip_file reads. replace=False keeps a file that exists by the time it is written
    (staged_files.commit)."""
    arrays = dict(features=clip_result.features, joints=clip_result.joints, valid_len=np.int32(clip_result.valid_len),
                  controller_path=clip_result.path, head=clip_result.head, delta=clip_result.delta,
                  waypoints=clip_result.waypoints, caption=np.str_(clip_result.caption), tokens=clip_result.tokens,
                  fps=np.float32(fps), follow_up_rounds=np.int32(clip_result.follow_up_rounds),
                  notes=np.array(list(clip_result.notes), dtype=np.str_))
    if clip_result.tau is not None:  # the recompose's timing: what `t2mjax refine` reruns it from
        arrays["tau"] = np.asarray(clip_result.tau, np.float32)
    if seed is not None:
        arrays["seed"] = np.int64(seed)
    if job is not None:
        arrays["job"] = np.str_(job)
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    staging = staged_files.staging_path(path)
    try:
        np.savez(staging, **arrays)
    except OSError as error:  # a full disk, a file-size limit: one line naming the file, no partial file left
        staging.unlink(missing_ok=True)
        raise ValueError(f"{path}: could not write the clip ({error.strerror or type(error).__name__}); nothing "
                         f"was left under that name") from None
    except BaseException:
        staging.unlink(missing_ok=True)
        raise
    return staged_files.commit(staging, path, replace=replace)


CLIP_KEYS = ("features", "joints", "valid_len", "controller_path", "head", "delta", "waypoints", "caption", "tokens",
             "follow_up_rounds", "notes")


def load_clip(path):
    """A clip.npz written by save_clip -> (Clip, fps). A file written before tau was stored loads with tau None
    (everything but `t2mjax refine` reads it)."""
    with np.load(path, allow_pickle=False) as data:
        missing = [key for key in CLIP_KEYS if key not in data]
        if missing:
            raise ValueError(f"{path}: not a t2mjax clip.npz: keys {missing} are missing")
        clip = Clip(caption=str(data["caption"]), features=data["features"], joints=data["joints"],
                    valid_len=int(data["valid_len"]), path=data["controller_path"], head=data["head"],
                    delta=data["delta"], waypoints=data["waypoints"].reshape(-1, 3), tokens=data["tokens"],
                    follow_up_rounds=int(data["follow_up_rounds"]), tau=data["tau"] if "tau" in data else None,
                    notes=tuple(str(note) for note in data["notes"]))
        return clip, float(data["fps"]) if "fps" in data else 30.0


def write_bvh_for(path, features, joints, fps=30.0, units="m", replace=True):
    """BVH of a generated clip: the root from `joints`, the limbs from the features' global rotations.

    Generated positions and rot6d are predicted separately and disagree, so the file holds the pose the
    rotations define (no tolerance against `joints`); returns the deviation write_bvh measured (metres).
    """
    from t2mjax.files import bvh

    rotations = np.asarray(motion.global_rotations(jnp.asarray(features)), np.float64)
    return bvh.write_bvh(path, np.asarray(joints, np.float64), rotations, fps=fps, units=units, tolerance_m=None,
                         replace=replace)


def check_output_paths(paths, force=False):
    """Check {label: path} (None = not asked for) before any work: every path a writable file name, none a
    directory, none the same as another, none existing unless force. Returns {label: Path}."""
    checked, seen = {}, {}
    for label, path in paths.items():
        if path is None:
            continue
        target = pathlib.Path(path)
        staged_files.check_stem(target.stem, f"{label} {path}: the file name")
        if target.is_dir():
            raise ValueError(f"{label} {path}: is a directory; give a file name")
        if target.exists() and not force:
            raise FileExistsError(f"{label} {path}: already exists (pass --force to overwrite)")
        resolved = target.resolve()
        if resolved in seen:
            raise ValueError(f"{label} {path}: the same file as {seen[resolved]}")
        seen[resolved] = label
        ancestor = resolved.parent
        while not ancestor.exists():
            ancestor = ancestor.parent
        if not ancestor.is_dir():
            raise ValueError(f"{label} {path}: {ancestor} is a file, so the folder cannot be made")
        try:  # a real probe: permissions alone do not say (root, read-only mounts, /proc)
            tempfile.TemporaryFile(dir=ancestor).close()
        except OSError as error:
            raise ValueError(f"{label} {path}: {ancestor} is not writable ({error.strerror})") from None
        checked[label] = target
    if any(label in checked for label in ("--mp4", "--gif")):
        _check_renderer()
    return checked


def _check_renderer():
    try:
        import imageio_ffmpeg
        import matplotlib  # noqa: F401

        imageio_ffmpeg.get_ffmpeg_exe()
    except (ImportError, RuntimeError) as error:
        raise ValueError(f"--mp4/--gif: rendering needs matplotlib, imageio and ffmpeg (pip install 't2mjax[render]'):"
                         f" {error}") from None


def check_limits(bundle_dir, frames, waypoints):
    """--frames and --waypoints against the bundle's own limits (read from its files, before it is loaded)."""
    from t2mjax.persistence import default_model

    try:
        max_frames, max_waypoints = default_model.limits(bundle_dir)
    except ValueError:  # a damaged bundle: its loader names what is wrong more precisely
        return
    if frames > max_frames:
        raise ValueError(f"--frames {frames}: more than this bundle's max_frames = {max_frames} ({bundle_dir})")
    if waypoints is not None and len(waypoints) > max_waypoints:
        raise ValueError(f"--waypoints: {len(waypoints)} waypoints, more than this bundle's max_waypoints = "
                         f"{max_waypoints} ({bundle_dir})")


def print_notes(name, clip_result):
    for note in clip_result.notes:
        print(f"{name}: {note}")


def with_model_note(clip_result, engine):
    """The clip with the model and its weights' licence appended to its notes (what every written file carries)."""
    from t2mjax.persistence import bundle

    return dataclasses.replace(clip_result, notes=tuple(clip_result.notes) + (bundle.model_note(engine.bundle),))


def generate_to_files(bundle_dir, caption, waypoints, frames, seed, out, mp4=None, gif=None, bvh=None, bvh_units="m",
                      force=False, cleanup=True, view="side"):
    """`t2mjax generate`: one clip -> out (.npz), optionally an mp4/gif (drawn in `view`, render.VIEWS) and a BVH.
    Every output path is checked before the bundle is loaded. Returns the Clip."""
    from t2mjax.runtime.engine import Engine

    paths = {"--out": out, "--mp4": mp4, "--gif": gif, "--bvh": bvh}
    checked = check_output_paths(paths, force)
    check_limits(bundle_dir, frames, waypoints)
    # A second process on the same files is refused here; the check is repeated under the locks, since the
    # holder before us may have finished its file between the first check and our lock.
    with staged_files.output_locks(checked):
        check_output_paths(paths, force)
        engine = Engine.load(bundle_dir)
        waypoints = ConstraintList.empty() if waypoints is None else waypoints
        result = engine.generate([caption], [waypoints], frames, [jax.random.PRNGKey(seed)], cleanup=cleanup)[0]
        result = with_model_note(result, engine)
        save_clip(out, result, seed=seed, fps=engine.fps, replace=force)
        print(f"{out}: {frames} frames, valid {result.valid_len}, {len(result.tokens)} body tokens "
              f"({result.follow_up_rounds} follow-up rounds)")
        print_notes(out, result)
        if mp4 or gif:
            from t2mjax.files import render

            render.render_clip_file(out, mp4=mp4, gif=gif, view=view, replace=force)
        if bvh:
            deviation = write_bvh_for(bvh, result.features, result.joints, fps=engine.fps, units=bvh_units,
                                      replace=force)
            print(f"{bvh}: rotation-driven pose, {deviation:.3g} m from the generated joint positions")
    return result


def refine_to_file(bundle_dir, clip_path, out, steps, weights=None, cleanup=True, force=False):
    """`t2mjax refine`: clip.npz -> out (.npz), refined through the recompose on `bundle_dir`'s body decoder
    (Engine.refine); the report goes into the notes and is printed. Returns the refined Clip."""
    from t2mjax.runtime.engine import Engine

    check_output_paths({"--out": out}, force)
    clip, fps = load_clip(clip_path)
    engine = Engine.load(bundle_dir)
    if fps != engine.fps:
        raise ValueError(f"{clip_path}: fps {fps:g} is not the bundle's {engine.fps:g}")
    with np.load(clip_path, allow_pickle=False) as data:
        seed = int(data["seed"]) if "seed" in data else None
    result = engine.refine([clip], steps=steps, weights=weights, cleanup=cleanup)[0]
    save_clip(out, result, seed=seed, fps=engine.fps, replace=force)
    print(f"{out}: refined {clip_path} ({steps} steps)")
    print_notes(out, dataclasses.replace(result, notes=result.notes[len(clip.notes):]))
    return result


# ---------------------------------------------------------------------- batch runs


@dataclasses.dataclass
class BatchReport:
    done: list = dataclasses.field(default_factory=list)  # job names generated (or rendered) in this run
    skipped: list = dataclasses.field(default_factory=list)  # complete before this run
    failed: list = dataclasses.field(default_factory=list)  # (name, reason)
    interrupted: bool = False

    def summary(self):
        line = f"t2mjax batch: {len(self.done)} done, {len(self.skipped)} skipped (already complete), " \
               f"{len(self.failed)} failed" + (" (interrupted: rerun to resume)" if self.interrupted else "")
        return "\n".join([f"failed {name}: {reason}" for name, reason in self.failed] + [line])


def bundle_fingerprint(bundle_dir):
    """sha256 of the bundle's manifest (which holds the checksum of every component and stats file)."""
    from t2mjax.persistence.checkpoint import file_hash

    return file_hash(os.path.join(bundle_dir, "manifest.json"))


@dataclasses.dataclass(frozen=True)
class BatchSettings:
    """How one `t2mjax batch` run writes: its folder, the bundle's fingerprint and the command's options."""

    out_dir: pathlib.Path
    bundle: str  # bundle_fingerprint of the bundle the jobs run on
    batch_size: int = DEFAULT_BATCH_SIZE
    mp4: bool = False
    bvh: bool = False
    force: bool = False
    cleanup: bool = True
    view: str = "side"
    progress: bool = True

    def outputs(self, job):
        """{"npz": path, and "mp4" / "bvh" when asked for} of a job."""
        base = pathlib.Path(self.out_dir) / job["name"]
        outputs = {"npz": base.with_suffix(CLIP_SUFFIX)}
        if self.mp4:
            outputs["mp4"] = base.with_suffix(".mp4")
        if self.bvh:
            outputs["bvh"] = base.with_suffix(".bvh")
        return outputs

    def fingerprint(self, job):
        return job_fingerprint(job, self.bundle, self.cleanup)


def job_fingerprint(job, bundle, cleanup=True):
    """What makes a job's clip: its caption, waypoints, frames, seed, the bundle and the cleanup option."""
    waypoints = [[item.frame, *item.value] for item in job["waypoints"]]
    spec = json.dumps({"caption": job["caption"], "waypoints": waypoints, "frames": job["frames"],
                       "seed": job["seed"], "bundle": bundle, "cleanup": bool(cleanup)}, sort_keys=True)
    return hashlib.sha256(spec.encode()).hexdigest()


def _recorded_job(npz_path):
    """The job fingerprint a clip file records, or None when it cannot be read."""
    try:
        with np.load(npz_path) as data:
            return str(data["job"]) if "job" in data.files and data["features"].ndim == 2 else None
    except (OSError, ValueError, KeyError, EOFError):
        return None


def _mp4_is_whole(outputs):
    """A rerun trusts an existing mp4 only when it decodes to its clip's frame count."""
    from t2mjax.files import render

    try:
        with np.load(outputs["npz"]) as data:
            frames = len(data["joints"])
        render.check_written(outputs["mp4"], frames)
    except (OSError, ValueError, KeyError):
        return False
    return True


def plan_batch(jobs, settings):
    """Sort the jobs into (to_generate, to_render, complete, failed) by the files already in settings.out_dir."""
    generate, render, complete, failed = [], [], [], []
    for job in jobs:
        outputs = settings.outputs(job)
        fingerprint = settings.fingerprint(job)
        if settings.force or not outputs["npz"].exists():
            generate.append(job)
        elif _recorded_job(outputs["npz"]) != fingerprint:
            failed.append((job["name"], f"{outputs['npz']} exists but was not made by this job with this bundle "
                                        f"(or with another cleanup option: the cleanup is on by default, --no-cleanup turns it "
                                        f"off; pass --force to replace it)"))
        elif all(path.exists() for path in outputs.values()) and ("mp4" not in outputs or _mp4_is_whole(outputs)):
            complete.append(job)
        else:
            render.append(job)
    return generate, render, complete, failed


def _write_job(job, result, settings, fps):
    save_clip(settings.outputs(job)["npz"], result, seed=job["seed"], fps=fps, job=settings.fingerprint(job),
              replace=settings.force)
    _render_job(job, settings, fps, result.features, result.joints)


def _render_job(job, settings, fps, features=None, joints=None):
    from t2mjax.files import render

    outputs, force = settings.outputs(job), settings.force
    if "mp4" in outputs and (force or not outputs["mp4"].exists() or not _mp4_is_whole(outputs)):
        # A broken mp4 under the final name (left by an older version) is replaced: it holds nothing to keep.
        render.render_clip_file(outputs["npz"], mp4=str(outputs["mp4"]), view=settings.view,
                                replace=force or outputs["mp4"].exists())
    if "bvh" in outputs and (force or not outputs["bvh"].exists()):
        if features is None:
            with np.load(outputs["npz"]) as data:
                features, joints = data["features"], data["joints"]
        write_bvh_for(outputs["bvh"], features, joints, fps=fps, replace=force)


def generate_batch_to_files(bundle_dir, jobs, out_dir, batch_size=None, mp4=False, bvh=False, force=False,
                            problems=(), progress=True, cleanup=True, view="side", share=None):
    """`t2mjax batch`: jobs (cli.read_jobs dicts) -> out_dir/<name>.npz (+ .mp4, .bvh); returns a BatchReport.

    Every job is checked before anything is generated; a job that breaks a rule, or fails at run time, is reported
    by name and the others still run. A rerun resumes: complete jobs are skipped, nothing is redone. Jobs are
    grouped by (frame bucket, waypoint bucket) and run batch_size at a time, each chunk padded to batch_size rows
    and each job drawing with its own PRNGKey(seed): a job's clip is the same whatever jobs share its chunk.
    `share` (batch_processes.join) runs this process's share of a batch over several processes.
    """
    from t2mjax.runtime import requests

    batch_size = requests.check_batch_size(DEFAULT_BATCH_SIZE if batch_size is None else batch_size, "--batch-size")
    report = BatchReport(failed=list(problems))
    out_dir = pathlib.Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise ValueError(f"--out {out_dir}: is a file; give a directory")
    settings = BatchSettings(out_dir, bundle_fingerprint(bundle_dir), batch_size, mp4=bool(mp4), bvh=bool(bvh),
                             force=bool(force), cleanup=bool(cleanup), view=view, progress=bool(progress))
    out_dir.mkdir(parents=True, exist_ok=True)
    if share is not None and share.count > 1:
        return share.run(bundle_dir, jobs, settings, report)
    # One batch per folder at a time: a second one is refused while this one runs, and the plan is made under
    # the lock, so it sees every file the batch before it finished.
    with staged_files.output_locks({"--out": out_dir / BATCH_LOCK_NAME}):
        report_stale_staging(out_dir)
        to_generate, to_render, complete, failed = plan_batch(jobs, settings)
        report.skipped += [job["name"] for job in complete]
        report.failed += failed
        if to_generate or to_render:
            run_jobs(bundle_dir, settings, to_generate, to_render, report)
    return report


def report_stale_staging(out_dir):
    """Remove the half-written files a killed run left in the batch folder (the lock is held), saying so."""
    removed = staged_files.remove_stale_staging(out_dir)
    if removed:
        print(f"t2mjax batch: removed {len(removed)} half-written file(s) that a killed run left in {out_dir}: "
              f"{', '.join(removed[:3])}{' ...' if len(removed) > 3 else ''}", file=sys.stderr)


def run_jobs(bundle_dir, settings, to_generate, to_render, report, share=None):
    """Generate and render the planned jobs into report; with a share (batch_processes.ProcessShare), only its
    renders and its chunks, the chunks being those of a one-process run of the same plan."""
    from tqdm import tqdm

    from t2mjax.runtime.engine import Engine

    index, count = (0, 1) if share is None else (share.index, share.count)
    engine = Engine.load(bundle_dir)
    runnable = []
    for job in to_generate:
        if job["frames"] > engine.max_frames or len(job["waypoints"]) > engine.max_waypoints:
            if index == 0:  # every process sees it: one reports it
                report.failed.append((job["name"], f"frames {job['frames']} / {len(job['waypoints'])} waypoints "
                                                   f"exceed the bundle's limits max_frames = {engine.max_frames}, "
                                                   f"max_waypoints = {engine.max_waypoints}"))
        else:
            runnable.append(job)
    groups = {}
    for job in runnable:
        bucket = (buckets.frame_bucket(job["frames"], engine.max_frames),
                  buckets.waypoint_bucket(max(1, len(job["waypoints"])), engine.max_waypoints))
        groups.setdefault(bucket, []).append(job)
    size = settings.batch_size
    chunks = [members[start:start + size] for members in groups.values()
              for start in range(0, len(members), size)][index::count]
    try:
        for job in to_render[index::count]:
            try:
                _render_job(job, settings, engine.fps)
            except (ValueError, OSError) as error:
                report.failed.append((job["name"], str(error)))
                continue
            report.done.append(job["name"])
        description = "t2mjax batch" + (f" (process {index} of {count})" if count > 1 else "")
        with tqdm(total=sum(map(len, chunks)), unit="clip", desc=description, disable=not settings.progress) as bar:
            for chunk in chunks:
                _run_chunk(engine, chunk, settings, report)
                bar.update(len(chunk))
    except KeyboardInterrupt:
        report.interrupted = True


def _run_chunk(engine, chunk, settings, report):
    """One jitted call for the chunk; if it fails, each job alone (same padded size), so the failure is named."""
    def generate(jobs):
        return engine.generate([j["caption"] for j in jobs], [j["waypoints"] for j in jobs],
                               [j["frames"] for j in jobs], [jax.random.PRNGKey(j["seed"]) for j in jobs],
                               min_batch=settings.batch_size, cleanup=settings.cleanup)

    try:
        pairs = list(zip(chunk, generate(chunk)))
    except (ValueError, RuntimeError) as error:
        if len(chunk) == 1:
            report.failed.append((chunk[0]["name"], str(error)))
            return
        for job in chunk:
            _run_chunk(engine, [job], settings, report)
        return
    for job, result in pairs:
        result = with_model_note(result, engine)
        try:
            _write_job(job, result, settings, engine.fps)
        except (ValueError, OSError) as error:
            report.failed.append((job["name"], str(error)))
            continue
        for note in result.notes:
            print(f"{job['name']}: {note}")
        report.done.append(job["name"])
