"""Run systems on benchmark cases and score them: one jitted call per chunk and stage, compiled once per bucket.

Axis letters: B rows (padded), F frames (bucket), K waypoints, C caption feature width.

evaluate() returns one record per (case, system, cleanup) and the wall time of each system; the stages are
module-level jits (system outputs, the foot cleanup, the scoring), so a second evaluation in the same process
with cases of the same buckets compiles nothing. Inputs are checked here, before anything runs: a case
longer than a system supports, a controller whose caption features cannot be made, a bundle whose frame rate
is not the dataset's, each is a ValueError naming the field and the rule.
"""

import dataclasses
import time
import zlib

import jax
import numpy as np
from tqdm import tqdm

from t2mjax.text import caption_features
from t2mjax.persistence import components
from t2mjax.geometry import cleanup as cleanup_io
from t2mjax.evaluation import batches, cases as cases_io, scoring, systems

CLEANUP_SUFFIX = "+cleanup"
REFINE_SUFFIX = "+refine"
DEFAULT_BATCH_SIZE = 128

_outputs = jax.jit(systems.outputs, static_argnames=("name", "cfg", "fps"))
_cleanup = jax.jit(cleanup_io.cleanup, static_argnames=("pin", "blend_frames", "fps"))
_score = jax.jit(scoring.score, static_argnames=("fps",))


@dataclasses.dataclass
class Result:
    records: list  # one dict per (case, system variant), in case order within each variant
    seconds: dict  # system variant -> wall seconds (compilation included)
    variants: list  # system variant names in run order, e.g. ["gt", "gt+cleanup", "controller", ...]


@dataclasses.dataclass(frozen=True)
class Controller:
    variables: dict
    cfg: object
    meta: dict
    path: str


def load_controller(directory):
    """A controller component directory (t2mjax.persistence.components) -> Controller; its caption-feature kind checked."""
    component = components.load(directory, kind="controller")
    caption_features.feature_kind(component.meta, f"controller {directory}")
    return Controller(component.variables, component.config, component.meta, component.path)


def check_systems(names, controller, engine):
    names = list(dict.fromkeys(names))
    unknown = [name for name in names if name not in systems.SYSTEMS]
    if unknown or not names:
        raise ValueError(f"systems: unknown {unknown}; choose from {list(systems.SYSTEMS)}" if unknown
                         else f"systems: give at least one of {list(systems.SYSTEMS)}")
    if any(name in systems.NEEDS_CONTROLLER for name in names) and controller is None:
        raise ValueError(f"systems: {[n for n in names if n in systems.NEEDS_CONTROLLER]} need a trained controller "
                         f"(--controller RUN/controller)")
    if "engine" in names and engine is None:
        raise ValueError("systems: engine needs a bundle (--bundle BUNDLE)")
    return names


def _check_limits(cases, what, max_frames, max_waypoints=None):
    for case in cases:
        if case.frames > max_frames:
            raise ValueError(f"case {case.id!r}: {case.frames} frames is more than the {what}'s max_frames = "
                             f"{max_frames}; build the cases with --max-frames {max_frames}")
        if max_waypoints is not None and case.constrained_frames > max_waypoints:
            raise ValueError(f"case {case.id!r}: {case.constrained_frames} constrained frames is more than the "
                             f"{what}'s max_waypoints = {max_waypoints}")


def _caption_table(cases, controller, text_encoder):
    captions = sorted({case.caption for case in cases})
    features = caption_features.controller_caption_features(
        captions, controller.meta, controller.cfg.caption_dim, text_encoder, f"controller {controller.path}")
    return dict(zip(captions, features))


def case_key(case):
    """The engine's PRNG key (uint32 [2]) of a case: its seed and the crc32 of its id, independent of batch mates."""
    return np.array([case.seed, zlib.crc32(case.id.encode("utf-8"))], np.uint32)


def _engine_outputs(engine, chunk, cases, arrays):
    """Engine clips of a chunk, padded back into [B, F, 369] (last frame held) with their valid lengths."""
    members = list(chunk.cases) + [chunk.cases[0]] * (chunk.rows - len(chunk.cases))
    chosen = [cases[index] for index in members]
    clips = engine.generate([case.caption for case in chosen], [case.constraints for case in chosen],
                            [case.frames for case in chosen], [case_key(case) for case in chosen],
                            min_batch=chunk.rows, cleanup=False)  # scored raw; the cleanup is its own variant
    return _padded_clips(clips, arrays)


def _padded_clips(clips, arrays):
    features = np.zeros_like(arrays.body)
    for row, clip in enumerate(clips):
        features[row, :len(clip.features)] = clip.features
        features[row, len(clip.features):] = clip.features[-1]
    return features, np.array([clip.valid_len for clip in clips], np.int32), clips


def _record(case, variant, scores, row, report=None):
    record = {**case.to_json(), "system": variant}
    for name in list(scoring.METRICS) + list(scoring.EXTRA):
        value = scores[name][row]
        record[name] = int(value) if name == "constrained_frames" else float(value)
    record["errors_cm"] = [round(100.0 * float(e), 4) for e in scores["errors_m"][row][:case.constrained_frames]]
    if report is not None:
        record["cleanup"] = cleanup_io.report_messages(
            cleanup_io.CleanupReport(*(np.asarray(field)[row] for field in report)))
    return record


def _check_inputs(cases, dataset, names, controller, engine, text_encoder):
    """Clip positions of the cases, and the controller's caption features by caption (None without one)."""
    positions = cases_io.check_against(cases, dataset)
    fps = float(dataset.fps)
    captions = None
    if any(name in systems.NEEDS_CONTROLLER for name in names):
        _check_limits(cases, f"controller {controller.path}", controller.cfg.max_frames)
        if controller.cfg.fps != fps:
            raise ValueError(f"controller {controller.path}: fps {controller.cfg.fps:g} is not the dataset's {fps:g}")
        if text_encoder is None and engine is not None:
            text_encoder = engine.captions
        captions = _caption_table(cases, controller, text_encoder)
    if "engine" in names:
        _check_limits(cases, "bundle", engine.max_frames, engine.max_waypoints)
        if engine.fps != fps:
            raise ValueError(f"bundle {engine.bundle.path}: fps {engine.fps:g} is not the dataset's {fps:g}")
    return positions, captions


def _system_outputs(name, chunk, arrays, cases, captions, controller, engine, fps):
    """(features [B, F, 369], valid_len [B], the window's own heading [B, F] and root path [B, F, 2]) of one
    system on one chunk."""
    caption_BC, variables, cfg = None, None, None
    if name in systems.NEEDS_CONTROLLER:
        members = list(chunk.cases) + [chunk.cases[0]] * (chunk.rows - len(chunk.cases))
        caption_BC = np.stack([captions[cases[index].caption] for index in members])
        variables, cfg = controller.variables, controller.cfg
    # The engine's rows are scored against the same windows: the gt pass gives their heading.
    out = _outputs("gt" if name == "engine" else name, arrays.body, arrays.frames, arrays.canonical, arrays.waypoints,
                   arrays.mask, caption_BC, variables, cfg, fps)
    if name == "engine":
        features, valid, clips = _engine_outputs(engine, chunk, cases, arrays)
        return features, valid, out.gt_heading, out.gt_path, clips
    return out.features, out.valid_len, out.gt_heading, out.gt_path, None


def evaluate(cases, dataset, system_names, controller=None, engine=None, text_encoder=None, cleanup=False,
             batch_size=DEFAULT_BATCH_SIZE, bucket_limit=None, progress=True, refine_steps=0, collect=None):
    """Score `system_names` on `cases` of `dataset` (a MotionDataset); with cleanup, each also after
    t2mjax.geometry.cleanup.cleanup ("<system>+cleanup"). controller: a Controller (load_controller) for controller and
    naive; engine: a t2mjax.runtime.engine.Engine for engine; text_encoder: a CaptionEncoder for a controller with CLIP
    caption features (default: the engine's). bucket_limit: the largest frame bucket (default: the longest case
    rounded up to the frame buckets). refine_steps > 0: the engine's clips also after Engine.refine with that many
    steps ("engine+refine", and "engine+refine+cleanup" with cleanup). collect: called as collect(variant, case
    indices, features [B, F, 369], valid_len [B]) on each chunk's output (raw and cleaned), e.g. to embed it for
    the body evaluator."""
    names = check_systems(system_names, controller, engine)
    if refine_steps and "engine" not in names:
        raise ValueError(f"refine_steps: {refine_steps} refines the engine's clips; add engine to the systems")
    positions, captions = _check_inputs(cases, dataset, names, controller, engine, text_encoder)
    fps = float(dataset.fps)
    chunks = batches.plan_chunks(cases, bucket_limit or max(case.frames for case in cases), batch_size)
    chunk_inputs = [batches.chunk_arrays(chunk, cases, dataset, positions) for chunk in chunks]
    records, seconds, variants = [], {}, []
    for name in names:
        started = time.perf_counter()
        raw, cleaned, cleanup_seconds = {}, {}, 0.0  # case index -> record
        refined, refined_cleaned, refine_seconds = {}, {}, 0.0
        for chunk, arrays in tqdm(list(zip(chunks, chunk_inputs)), desc=f"eval {name}", unit="chunk",
                                  disable=not progress, leave=False):
            features, valid, gt_heading, gt_path, clips = _system_outputs(name, chunk, arrays, cases, captions,
                                                                          controller, engine, fps)
            scores = jax.device_get(_score(features, valid, arrays.frames, arrays.waypoints, arrays.mask, gt_heading,
                                           gt_path, fps))
            raw.update((index, _record(cases[index], name, scores, row)) for row, index in enumerate(chunk.cases))
            if collect is not None:
                collect(name, chunk.cases, np.asarray(features), np.asarray(valid))
            if cleanup:
                cleanup_started = time.perf_counter()
                pinned, report = _cleanup(features, None, valid, fps=fps)
                scores = jax.device_get(_score(pinned, valid, arrays.frames, arrays.waypoints, arrays.mask,
                                               gt_heading, gt_path, fps))
                report = jax.device_get(report)
                if collect is not None:
                    collect(name + CLEANUP_SUFFIX, chunk.cases, np.asarray(pinned), np.asarray(valid))
                cleaned.update((index, _record(cases[index], name + CLEANUP_SUFFIX, scores, row, report))
                               for row, index in enumerate(chunk.cases))
                cleanup_seconds += time.perf_counter() - cleanup_started
            if refine_steps and clips is not None:
                refine_started = time.perf_counter()
                refined_features, _, _ = _padded_clips(engine.refine(clips, steps=refine_steps, cleanup=False), arrays)
                _score_variant(refined, cases, chunk, name + REFINE_SUFFIX, refined_features, valid, arrays, gt_heading,
                               gt_path, fps)
                if collect is not None:
                    collect(name + REFINE_SUFFIX, chunk.cases, np.asarray(refined_features), np.asarray(valid))
                if cleanup:
                    pinned, report = _cleanup(refined_features, None, valid, fps=fps)
                    _score_variant(refined_cleaned, cases, chunk, name + REFINE_SUFFIX + CLEANUP_SUFFIX, pinned, valid,
                                   arrays, gt_heading, gt_path, fps, jax.device_get(report))
                    if collect is not None:
                        collect(name + REFINE_SUFFIX + CLEANUP_SUFFIX, chunk.cases, np.asarray(pinned),
                                np.asarray(valid))
                refine_seconds += time.perf_counter() - refine_started
        seconds[name] = time.perf_counter() - started - cleanup_seconds - refine_seconds
        variants.append(name)
        records += [raw[index] for index in range(len(cases))]
        if cleanup:
            seconds[name + CLEANUP_SUFFIX] = seconds[name] + cleanup_seconds
            variants.append(name + CLEANUP_SUFFIX)
            records += [cleaned[index] for index in range(len(cases))]
        for suffix, scored in ((REFINE_SUFFIX, refined), (REFINE_SUFFIX + CLEANUP_SUFFIX, refined_cleaned)):
            if scored:
                seconds[name + suffix] = seconds[name] + refine_seconds  # the refine's cleanup is in it too
                variants.append(name + suffix)
                records += [scored[index] for index in range(len(cases))]
    return Result(records, seconds, variants)


def _score_variant(into, cases, chunk, variant, features, valid, arrays, gt_heading, gt_path, fps, report=None):
    """Score one chunk of a variant into {case index: record}."""
    scores = jax.device_get(_score(features, valid, arrays.frames, arrays.waypoints, arrays.mask, gt_heading, gt_path,
                                   fps))
    into.update((index, _record(cases[index], variant, scores, row, report)) for row, index in enumerate(chunk.cases))
