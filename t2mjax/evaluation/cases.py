"""Benchmark cases: a caption, a length and root targets drawn from a real clip, written as Kimodo test cases.

Axis letters: T frames.

A case is a window [start, start + frames) of one dataset clip. Its targets are the clip's own smoothed root
(x, z) at the frames its mode picks (t2mjax.evaluation.modes), seeded. A canonical case is expressed in the
window's canonical frame (frame 0 at the origin, heading 0: facing +Z), which is where Kimodo starts a
generation; a non-canonical one keeps the clip's coordinates (a constraints file scored as it is).

On disk (docs/EVALUATION.md, "Cases"):
    DIR/cases.json              {"format", "version", "cases": [{id, clip, caption, start, frames, mode, seed,
                                 canonical}, ...]}
    DIR/<id>/meta.json          Kimodo's meta: {"text", "duration", "num_samples", "seed"}
    DIR/<id>/constraints.json   Kimodo's constraints: [{"type": "root2d", "frame_indices", "smooth_root_2d"}]
so each case folder is a Kimodo test-case folder, ready for Kimodo's own generation and metric scripts.
"""

import dataclasses
import json
import math
import pathlib
import re
import zlib

import numpy as np

from t2mjax.geometry import constraints as constraints_io
from t2mjax.evaluation import modes as modes_io

FORMAT = "t2mjax.eval-cases"
VERSION = 1
MANIFEST = "cases.json"
META = "meta.json"
CONSTRAINTS = "constraints.json"
FILE_MODE = "file"  # a case whose targets came from a constraints file, not from a mode
DEFAULT_MAX_FRAMES = 300  # the published controller's horizon (ControllerConfig.max_frames)
FPS = 30.0
_CASE_KEYS = {"id", "clip", "caption", "start", "frames", "mode", "seed", "canonical"}
_ID = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")


@dataclasses.dataclass(frozen=True)
class Case:
    id: str  # unique, a plain folder name
    clip: str  # the dataset clip id
    caption: str
    start: int  # first clip frame of the window
    frames: int  # T, the case's length
    mode: str  # one of modes.MODES, or FILE_MODE
    seed: int
    canonical: bool  # targets (and every system's output) in the window's canonical frame
    constraints: constraints_io.ConstraintList  # root (x, z) targets, frames in [0, frames - 1]

    @property
    def constrained_frames(self):
        return len(self.constraints)

    def to_json(self):
        return {"id": self.id, "clip": self.clip, "caption": self.caption, "start": self.start,
                "frames": self.frames, "mode": self.mode, "seed": self.seed, "canonical": self.canonical}


# ---------------------------------------------------------------- building


def canonical_root_xz(features_T369):
    """The smoothed root (x, z) [T, 2] (float64) in the clip's canonical frame, as motion.canonicalize puts it:
    turned by -theta[0] about the origin, then shifted so that frame 0 is at the origin."""
    features = np.asarray(features_T369, np.float64)
    theta0 = math.atan2(features[0, 4], features[0, 3])
    cos, sin = math.cos(-theta0), math.sin(-theta0)
    x, z = features[:, 0], features[:, 2]
    turned = np.stack([cos * x + sin * z, -sin * x + cos * z], axis=-1)  # motion.yaw_matrix(-theta0) on (x, z)
    return turned - turned[:1]


def caption_for(segments, start, frames):
    """The caption of the segment that overlaps frames [start, start + frames) most (the earliest on a tie)."""
    best, best_overlap = None, -1
    for segment in segments:
        overlap = min(segment.end, start + frames) - max(segment.start, start)
        if overlap > best_overlap:
            best, best_overlap = segment.text, overlap
    if best is None:
        raise ValueError("segments: the clip has no caption")
    return best


def case_id(clip_id, mode, seed):
    return f"{re.sub(r'[^A-Za-z0-9_.-]', '_', clip_id)}.{mode}.s{seed}"


def _seeds(seeds):
    seeds = list(range(seeds)) if isinstance(seeds, (int, np.integer)) and not isinstance(seeds, bool) else list(seeds)
    if not seeds or any(isinstance(s, bool) or not isinstance(s, (int, np.integer)) or s < 0 for s in seeds):
        raise ValueError(f"seeds: need a count >= 1 or a list of integers >= 0, got {seeds!r}")
    return [int(s) for s in seeds]


def resolve_clips(dataset, names):
    """Clip ids (mirrored copies excluded) for `names`: full ids or the last part of one ('05_root_path')."""
    ids = [clip["id"] for clip in dataset.clips if clip.get("mirror_of") is None]
    resolved = []
    for name in names:
        matches = [clip_id for clip_id in ids if name in (clip_id, clip_id.rsplit("/", 1)[-1])]
        if len(matches) != 1:
            found = "no clip" if not matches else f"{len(matches)} clips ({matches})"
            raise ValueError(f"clips: {name!r} names {found} of {dataset.directory}; name one of {ids}")
        resolved.append(matches[0])
    return resolved


def build_cases(dataset, modes=modes_io.MODES, seeds=4, max_frames=DEFAULT_MAX_FRAMES, split=None, clips=None):
    """Cases of every clip of `dataset` (a MotionDataset; mirrored copies left out) in `split` (None: all), in
    each mode and seed. seeds: a count n (seeds 0 .. n-1) or a list. A clip longer than max_frames gives a
    window of max_frames frames at a seeded start. Everything drawn from default_rng([seed, crc32(clip id),
    mode index]), so a case does not depend on the other clips or on the order of the modes. clips: only
    these clips (ids or short names, resolve_clips), e.g. a trainer's held-out ones."""
    chosen_ids = None if clips is None else set(resolve_clips(dataset, clips))
    modes = modes_io.check_modes(modes)
    seeds = _seeds(seeds)
    if isinstance(max_frames, bool) or not isinstance(max_frames, (int, np.integer)) or max_frames < 2:
        raise ValueError(f"max_frames: must be an integer >= 2, got {max_frames!r}")
    if dataset.kind != "soma369":
        raise ValueError(f"dataset {dataset.directory}: kind {dataset.kind!r}; the benchmark scores SOMA-30 "
                         f"369-d clips (kind 'soma369')")
    cases = []
    for position in dataset.positions(split, min_frames=2):
        clip = dataset.clips[position]
        if clip.get("mirror_of") is not None or (chosen_ids is not None and clip["id"] not in chosen_ids):
            continue
        features = np.asarray(dataset.features(position))
        bad = np.flatnonzero(~np.isfinite(features).all(axis=1))
        if len(bad):  # targets drawn from these frames would be NaN: name the clip, not constraints[k]
            raise ValueError(f"dataset {dataset.directory}: clip {clip['id']!r} ({clip['array']}): frame {bad[0]} "
                             f"holds NaN or inf ({len(bad)} such frames); rebuild the dataset")
        frames = min(len(features), int(max_frames))
        for mode in modes:
            for seed in seeds:
                rng = np.random.default_rng([seed, zlib.crc32(clip["id"].encode("utf-8")), modes_io.MODES.index(mode)])
                start = int(rng.integers(0, len(features) - frames + 1))
                path = canonical_root_xz(features[start:start + frames])
                chosen = modes_io.sample_frames(rng, frames, mode)
                targets = constraints_io.from_waypoints((int(f), float(path[f, 0]), float(path[f, 1])) for f in chosen)
                cases.append(Case(case_id(clip["id"], mode, seed), clip["id"],
                                  caption_for(dataset.segments(position), start, frames), start, frames, mode, seed,
                                  True, targets))
    if not cases:
        raise ValueError(f"dataset {dataset.directory}: no clip of at least 2 frames in split {split or 'all'!r}")
    return cases


def case_from_constraints_file(dataset, clip_id, path, caption=None):
    """One non-canonical case scoring the whole clip `clip_id` against a Kimodo constraints.json as it is (in
    the clip's own coordinates), e.g. the file a clip was generated under."""
    position = _position(dataset, clip_id, f"clip {clip_id!r}")
    frames = int(dataset.clips[position]["frames"])
    targets = _read_root2d(pathlib.Path(path), frames, f"{path}")
    caption = caption if caption is not None else caption_for(dataset.segments(position), 0, frames)
    name = re.sub(r"[^A-Za-z0-9_.-]", "_", clip_id)
    return Case(f"{name}.{FILE_MODE}", clip_id, caption, 0, frames, FILE_MODE, 0, False, targets)


# ---------------------------------------------------------------- writing and reading


def _json_dump(path, value):
    path.write_text(json.dumps(value, indent=1, allow_nan=False) + "\n", encoding="utf-8")


def write_cases(directory, cases):
    """Write `cases` under `directory` (created; a previous cases.json there is replaced). Returns the path."""
    directory = pathlib.Path(directory)
    _check_unique(cases)
    directory.mkdir(parents=True, exist_ok=True)
    for case in cases:
        folder = directory / case.id
        folder.mkdir(exist_ok=True)
        _json_dump(folder / META, {"text": case.caption, "duration": case.frames / FPS, "num_samples": 1,
                                   "seed": case.seed})
        items = sorted(case.constraints, key=lambda item: item.frame)
        _json_dump(folder / CONSTRAINTS, [{"type": "root2d", "frame_indices": [item.frame for item in items],
                                          "smooth_root_2d": [list(item.value) for item in items]}])
    _json_dump(directory / MANIFEST, {"format": FORMAT, "version": VERSION, "fps": FPS,
                                      "cases": [case.to_json() for case in cases]})
    return directory / MANIFEST


def _check_unique(cases):
    seen = set()
    for case in cases:
        if case.id in seen:
            raise ValueError(f"cases: id {case.id!r} appears twice; case ids must be unique")
        seen.add(case.id)


def _read_json(path, what):
    if not path.is_file():
        raise FileNotFoundError(f"{what}: {path} not found")
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as error:
        raise ValueError(f"{what}: {path} is not valid JSON ({error})") from None


def _read_root2d(path, frames, what):
    entries = _read_json(path, what)
    try:
        parsed = constraints_io.parse_kimodo_constraints(entries, T=frames)
    except ValueError as error:
        raise ValueError(f"{what}: {error}") from None
    if parsed.other:
        raise ValueError(f"{what}: entries of type {sorted(set(parsed.other_types))}; the path-following benchmark "
                         f"scores root2d targets only")
    if not len(parsed.root2d):
        raise ValueError(f"{what}: no root2d target; a case needs at least one constrained frame")
    return parsed.root2d


def _field(entry, name, kind, where, rule=None):
    value = entry[name]
    ok = isinstance(value, kind) and not (kind is int and isinstance(value, bool))
    if not ok or (rule is not None and not rule[0](value)):
        wanted = rule[1] if rule is not None else f"a {kind.__name__}"
        raise ValueError(f"{where}: {name!r} must be {wanted}, got {value!r}")
    return value


def _parse_entry(entry, index, directory):
    where = f"{directory / MANIFEST}: cases[{index}]"
    if not isinstance(entry, dict) or set(entry) != _CASE_KEYS:
        found = sorted(entry) if isinstance(entry, dict) else type(entry).__name__
        raise ValueError(f"{where}: expected keys {sorted(_CASE_KEYS)}, got {found}")
    case_name = _field(entry, "id", str, where, (_ID.match, "a plain folder name ([A-Za-z0-9_.-], not starting with . "
                                                            "or -)"))
    where = f"case {case_name!r} ({directory})"
    clip = _field(entry, "clip", str, where, (bool, "a non-empty clip id"))
    caption = _field(entry, "caption", str, where, (str.strip, "a non-empty caption"))
    start = _field(entry, "start", int, where, (lambda v: v >= 0, "an integer >= 0"))
    frames = _field(entry, "frames", int, where, (lambda v: v >= 2, "an integer >= 2"))
    mode = _field(entry, "mode", str, where, (lambda v: v in modes_io.MODES + (FILE_MODE,),
                                              f"one of {list(modes_io.MODES) + [FILE_MODE]}"))
    seed = _field(entry, "seed", int, where, (lambda v: v >= 0, "an integer >= 0"))
    canonical = _field(entry, "canonical", bool, where)
    meta = _read_json(directory / case_name / META, f"{where}: {META}")
    if not isinstance(meta, dict) or meta.get("text") != caption:
        raise ValueError(f"{where}: {META} 'text' must be the case's caption {caption!r}, got "
                         f"{meta.get('text') if isinstance(meta, dict) else meta!r}")
    duration = meta.get("duration")
    if isinstance(duration, bool) or not isinstance(duration, (int, float)) or round(duration * FPS) != frames:
        raise ValueError(f"{where}: {META} 'duration' must be frames / {FPS:g} = {frames / FPS} s, got {duration!r}")
    targets = _read_root2d(directory / case_name / CONSTRAINTS, frames, f"{where}: {CONSTRAINTS}")
    return Case(case_name, clip, caption, start, frames, mode, seed, canonical, targets)


def read_cases(directory):
    """The cases written under `directory` by write_cases (or by hand, in the same layout), every field checked:
    a malformed manifest, meta.json or constraints.json is a ValueError naming the case, the field and the rule."""
    directory = pathlib.Path(directory)
    manifest = _read_json(directory / MANIFEST, "cases")
    if not isinstance(manifest, dict) or manifest.get("format") != FORMAT or manifest.get("version") != VERSION:
        raise ValueError(f"{directory / MANIFEST}: not a t2mjax cases file (format must be {FORMAT!r}, version "
                         f"{VERSION})")
    entries = manifest.get("cases")
    if not isinstance(entries, list) or not entries:
        raise ValueError(f"{directory / MANIFEST}: 'cases' must be a non-empty list")
    cases = [_parse_entry(entry, index, directory) for index, entry in enumerate(entries)]
    _check_unique(cases)
    return cases


# ---------------------------------------------------------------- against a dataset


def _position(dataset, clip_id, where):
    try:
        return dataset.position(clip_id)
    except KeyError:
        raise ValueError(f"{where}: clip {clip_id!r} is not in the dataset {dataset.directory}") from None


def check_against(cases, dataset):
    """Positions of the cases' clips in `dataset`; ValueError when a clip is missing or a case is longer than
    its clip (start + frames beyond the clip's last frame)."""
    if dataset.kind != "soma369":
        raise ValueError(f"dataset {dataset.directory}: kind {dataset.kind!r}; the benchmark scores 'soma369' clips")
    positions = []
    for case in cases:
        position = _position(dataset, case.clip, f"case {case.id!r}")
        clip_frames = int(dataset.clips[position]["frames"])
        if case.start + case.frames > clip_frames:
            end = case.start + case.frames
            raise ValueError(f"case {case.id!r}: start {case.start} + frames {case.frames} = {end} is longer than "
                             f"clip {case.clip!r} ({clip_frames} frames)")
        positions.append(position)
    return positions
