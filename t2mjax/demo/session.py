"""The demo's generation calls on top of t2mjax.runtime.engine.Engine: one clip, a clip longer than the engine's
horizon, and "continue from frame F" with a new path or caption; plus the clip's exports.

Axis letters: T frames, J joints (30), K waypoints. Waypoint rows are (frame, x, z) on the demo's timeline.

Continuing from frame F keeps frames [0, F) of the current clip and generates frames [F, T):
- with constraints, from a frame the engine generated: Engine.continue_clip (cap-and-reinfer online
  adaptation): the body continues its own tokens under the new caption and the controller restarts at the
  clip's root and travel heading at F, so neither the gait nor the path has a seam. Waypoints at or before F
  (already walked; the engine refuses them) are left out here and `DemoClip.notes` says how many.
- with constraints, from a frame of a free segment (no engine Clip to continue): a fresh engine clip that
  starts on a frame-0 waypoint at F's root; the body starts from scratch there.
- free (no constraints): the body's own motion (free369), turned and shifted so that its first frame stands at
  frame F's root with F's heading. The engine's free pass has no token continuation, so this join stays a
  stitch (the gait phase can jump at F).
The engine generates at most `engine.max_frames` frames per call, so a longer clip is a chain of
continuations, each from the previous segment's last frame.
"""

import dataclasses
import json
import pathlib

import jax
import numpy as np

from t2mjax.core import staged_files
from t2mjax.geometry import constraints as constraints_lib
from t2mjax.geometry import motion, skeleton

PATH_CONTROLLER = "controller"
PATH_MODEL = "model"
PATH_MIXED = "mixed"  # segments of both kinds


@dataclasses.dataclass(frozen=True)
class Segment:
    start: int  # first frame of the segment on the clip's timeline
    caption: str
    free: bool


@dataclasses.dataclass(frozen=True)
class DemoClip:
    """A clip on the demo's timeline, possibly made of several generated segments."""

    features: np.ndarray  # [T, 369] float32, absolute root layout
    joints: np.ndarray  # [T, J, 3]
    path: np.ndarray  # [T, 2]: the controller's path ("controller"), the body's own root path ("model"), or both
    path_kind: str
    waypoints: np.ndarray  # [K, 3] (frame, x, z) that steered the clip
    valid_len: int  # frames [valid_len, T) hold a pose because the body ran out of travel
    segments: tuple
    fps: float
    notes: tuple = ()
    # The engine Clip whose frames are this clip's frames [engine_start, engine_start + its length): what
    # Engine.continue_clip continues. None when the clip ends in a free segment that no engine clip covers.
    engine_clip: object = None
    engine_start: int = 0

    @property
    def num_frames(self):
        return int(self.features.shape[0])


def _rows(waypoints):
    rows = np.asarray(waypoints, np.float64).reshape(-1, 3)
    if not np.all(np.isfinite(rows)):
        raise ValueError("waypoints: values must be finite")
    frames = rows[:, 0]
    if np.any(frames != np.round(frames)):
        raise ValueError(f"waypoints: frames must be integers, got {frames[frames != np.round(frames)].tolist()}")
    return rows[np.argsort(frames, kind="stable")]


def _rows_within(waypoints, frames):
    rows = _rows(waypoints)
    outside = rows[(rows[:, 0] < 0) | (rows[:, 0] > frames - 1)]
    if len(outside):
        raise ValueError(f"waypoints: frame {int(outside[0, 0])} is outside [0, T-1] = [0, {frames - 1}] "
                         f"(max frames {frames})")
    return rows


def constraint_list(rows):
    """A ConstraintList from (frame, x, z) rows (its own checks name the offending row)."""
    return constraints_lib.from_waypoints([(int(f), float(x), float(z)) for f, x, z in rows])


def _check_caption(caption):
    if not isinstance(caption, str) or not caption.strip():
        raise ValueError("caption: must be a non-empty string")
    return caption.strip()


def _check_total(frames, minimum=1):
    if isinstance(frames, bool) or not isinstance(frames, (int, np.integer)) or frames < minimum:
        raise ValueError(f"frames: must be an integer >= {minimum}, got {frames!r}")
    return int(frames)


def _bucketed(function, features, *args):
    """function(features [T, 369], *args)[:T], run on the clip padded (edge frames) to a power-of-two length:
    these per-frame functions run eagerly, and a handful of shapes keeps their compiled ops cached."""
    features = np.asarray(features, np.float32)
    length = len(features)
    bucket = max(64, 1 << (length - 1).bit_length())
    padded = np.pad(features, ((0, bucket - length), (0, 0)), mode="edge")
    return np.asarray(function(padded, *args), np.float32)[:length]


def _align(features, root_xz, heading):
    canon, _, _ = motion.canonicalize(features)
    return motion.translate_xz(motion.rotate_y(canon, heading), root_xz)


def align_to(features, root_xz, heading):
    """Turn and shift a clip [T, 369] so that its frame 0 stands at root_xz [2] facing heading (369 theta)."""
    return _bucketed(_align, features, np.asarray(root_xz, np.float32), np.float32(heading))


def joints_of(features):
    """Global joints [T, J, 3] of a clip [T, 369] (motion.features_to_joints)."""
    return _bucketed(motion.features_to_joints, features)


class DemoEngine:
    """Wraps an Engine for the demo. `synthetic` marks a bundle of random weights, `summary` is the bundle card's
    one-line description (t2mjax.persistence.default_model.summary), `cleanup` pins the stance feet of controlled segments."""

    def __init__(self, engine, synthetic=False, summary=None):
        self.engine = engine
        self.synthetic = synthetic
        self.summary = summary
        self.cleanup = True  # the engine's default; the demo's box turns it off
        self.fps = float(engine.layout["fps"])

    @property
    def segment_frames(self):
        return int(self.engine.max_frames)

    @property
    def max_waypoints(self):
        return int(self.engine.max_waypoints)

    # ------------------------------------------------------------------ one segment

    def _free_segment(self, caption, frames, key):
        """(features, joints, valid_len) of the body alone, at most `frames` frames (its own END decides)."""
        features, length = self.engine.free369(caption, key)
        length = min(int(length), frames)
        if length < 1:
            raise ValueError("free369: the body ended before its first frame (try another seed or caption)")
        features = np.asarray(features[:length], np.float32)
        return features, joints_of(features), length

    def _check_count(self, rows):
        if len(rows) > self.max_waypoints:
            raise ValueError(f"waypoints: {len(rows)} is more than the controller's max_waypoints = "
                             f"{self.max_waypoints}")

    def _controlled(self, caption, rows, frames, key):
        """An engine Clip of `frames` <= segment_frames frames through `rows` (the segment's own numbering)."""
        self._check_count(rows)
        return self.engine.generate([caption], [constraint_list(rows)], frames, key, cleanup=self.cleanup)[0]

    def _with_engine_clip(self, clip, start, engine_clip, segment, rows, notes):
        """`clip`'s frames [0, start) followed by all of `engine_clip`'s (the engine clip starts at `start`);
        `rows` are the waypoints (demo timeline) that steered the new segment."""
        if clip is None:
            kind, kept = None, dict(features=np.zeros((0, 369), np.float32), joints=np.zeros((0, 30, 3), np.float32),
                                    path=np.zeros((0, 2), np.float32), waypoints=np.zeros((0, 3)), segments=())
        else:
            kind = clip.path_kind
            kept = dict(features=clip.features[:start], joints=clip.joints[:start], path=clip.path[:start],
                        waypoints=clip.waypoints[clip.waypoints[:, 0] < segment.start],
                        segments=tuple(s for s in clip.segments if s.start < segment.start))
        return DemoClip(
            features=np.concatenate([kept["features"], engine_clip.features]).astype(np.float32),
            joints=np.concatenate([kept["joints"], engine_clip.joints]).astype(np.float32),
            path=np.concatenate([kept["path"], engine_clip.path]).astype(np.float32),
            path_kind=PATH_CONTROLLER if kind in (None, PATH_CONTROLLER) else PATH_MIXED,
            waypoints=np.concatenate([kept["waypoints"], rows]), valid_len=start + int(engine_clip.valid_len),
            segments=kept["segments"] + (segment,), fps=self.fps, notes=tuple(notes), engine_clip=engine_clip,
            engine_start=start)

    # ------------------------------------------------------------------ public calls

    def generate(self, caption, waypoints, frames, seed, free=False):
        """A DemoClip of `frames` frames (free: at most that many, the body's own END decides)."""
        caption = _check_caption(caption)
        frames = _check_total(frames)
        rows = np.zeros((0, 3)) if free else _rows_within(waypoints, frames)
        key = jax.random.PRNGKey(seed)
        first = min(frames, self.segment_frames)
        head_rows = rows[rows[:, 0] < first]
        if free:
            features, joints, valid = self._free_segment(caption, first, key)
            clip = DemoClip(features, joints, features[:, [0, 2]].copy(), PATH_MODEL, head_rows, valid,
                            (Segment(0, caption, True),), self.fps)
            if clip.num_frames < first:
                return clip  # the free body ended by itself
        else:
            clip = self._with_engine_clip(None, 0, self._controlled(caption, head_rows, first, key),
                                          Segment(0, caption, False), head_rows, ())
        return self._extend(clip, caption, rows, frames, key, free, index=1)

    def stream(self, caption, waypoints, frames, seed, chunk=30):
        """generate's clip (with cleanup off) as Engine.stream makes it: yields ("path", P [T, 2]), then ("joints",
        [n, J, 3] of the frames so far) per chunk of the first segment, then ("clip", DemoClip), the very clip of
        generate."""
        if self.cleanup:
            raise ValueError("stream: the foot cleanup cannot be streamed (a stance span is pinned at its mean, "
                             "which needs the span's end); set cleanup to False first")
        caption = _check_caption(caption)
        frames = _check_total(frames)
        rows = _rows_within(waypoints, frames)
        key = jax.random.PRNGKey(seed)
        first = min(frames, self.segment_frames)
        head_rows = rows[rows[:, 0] < first]
        self._check_count(head_rows)
        shown, engine_clip = [], None
        for item in self.engine.stream(caption, constraint_list(head_rows), first, key, chunk=chunk):
            if not hasattr(item, "start"):
                yield "path", item.P
                continue
            shown.append(item.joints)
            yield "joints", np.concatenate(shown)
            engine_clip = item.clip
        clip = self._with_engine_clip(None, 0, engine_clip, Segment(0, caption, False), head_rows, ())
        yield "clip", self._extend(clip, caption, rows, frames, key, False, index=1)

    def refine(self, clip, steps=100):
        """`clip` with its last engine segment refined (Engine.refine, the cleanup as the box says); frames before
        that segment are kept. A free segment, or one continued inside another, has nothing refine can rerun."""
        if clip.engine_clip is None or clip.segments[-1].free:
            raise ValueError("refine: the clip ends in a free segment (no path to refine); generate with waypoints")
        segment = clip.segments[-1]
        refined = self.engine.refine([clip.engine_clip], steps=steps, cleanup=self.cleanup)[0]
        rows = clip.waypoints[clip.waypoints[:, 0] >= segment.start]
        new_notes = refined.notes[len(clip.engine_clip.notes):]
        return self._with_engine_clip(clip, clip.engine_start, refined, segment, rows, tuple(clip.notes) + new_notes)

    def continue_from(self, clip, frame, caption, waypoints, frames, seed, free=False):
        """Keep frames [0, frame) of `clip`, generate [frame, frames) from where it stands at `frame`."""
        caption = _check_caption(caption)
        frames = _check_total(frames)
        if isinstance(frame, bool) or not isinstance(frame, (int, np.integer)) or not 0 <= frame < clip.num_frames:
            raise ValueError(f"frame: must be an integer in [0, {clip.num_frames - 1}] (the current clip), "
                             f"got {frame!r}")
        if frames < frame + 2:
            raise ValueError(f"frames: {frames} leaves nothing to continue from frame {frame}; need >= {frame + 2}")
        rows = np.zeros((0, 3)) if free else _rows_within(waypoints, frames)
        return self._continue(clip, int(frame), caption, rows, frames, jax.random.PRNGKey(seed), free, index=1)

    def _extend(self, clip, caption, rows, frames, key, free, index):
        if clip.num_frames >= frames:
            return clip
        return self._continue(clip, clip.num_frames - 1, caption, rows, frames, key, free, index)

    def _continue(self, clip, frame, caption, rows, frames, key, free, index):
        length = min(frames - frame, self.segment_frames)
        segment_key = jax.random.fold_in(key, index)
        segment = Segment(frame, caption, free)
        notes = list(clip.notes)
        engine_clip, start = clip.engine_clip, clip.engine_start
        covered = engine_clip is not None and start <= frame < start + len(engine_clip.features)
        if free:
            features, joints, valid = self._free_segment(caption, length, segment_key)
            heading = float(np.asarray(motion.heading_angle(clip.features[frame:frame + 1]))[0])
            features = align_to(features, clip.features[frame, [0, 2]], heading)
            joined = DemoClip(
                features=np.concatenate([clip.features[:frame], features]),
                joints=np.concatenate([clip.joints[:frame], joints_of(features)]),
                path=np.concatenate([clip.path[:frame], features[:, [0, 2]]]),
                path_kind=PATH_MODEL if clip.path_kind == PATH_MODEL else PATH_MIXED,
                waypoints=clip.waypoints[clip.waypoints[:, 0] < frame],
                valid_len=frame + valid,
                segments=tuple(s for s in clip.segments if s.start < frame) + (segment,),
                fps=clip.fps, notes=tuple(notes),
                # the engine clip still covers the frames before `frame` that came from it
                engine_clip=None if engine_clip is None or frame <= start else _clip_prefix(engine_clip, frame - start),
                engine_start=start)
            if len(features) < length:
                return joined  # the free body ended by itself
            return self._extend(joined, caption, rows, frames, key, free, index + 1)

        passed = rows[rows[:, 0] <= frame]
        if index == 1 and len(passed):
            notes.append(f"{len(passed)} waypoint(s) at or before frame {frame} do not steer the continuation")
        later = rows[(rows[:, 0] > frame) & (rows[:, 0] < frame + length)]
        self._check_count(later)
        if covered:
            local = later - [start, 0.0, 0.0]  # the engine clip's numbering
            continued = self.engine.continue_clip(engine_clip, frame - start, caption, constraint_list(local),
                                                  frame + length - start, segment_key, cleanup=self.cleanup)
            joined = self._with_engine_clip(clip, start, continued, segment, later, notes)
        else:  # no engine clip under `frame` (a free segment): a fresh one that starts where the body stands
            root_xz = clip.features[frame, [0, 2]]
            local = np.concatenate([[[0.0, root_xz[0], root_xz[1]]], later - [frame, 0.0, 0.0]])
            joined = self._with_engine_clip(clip, frame, self._controlled(caption, local, length, segment_key),
                                            segment, later, notes)
        return self._extend(joined, caption, rows, frames, key, free, index + 1)


def _clip_prefix(engine_clip, frames):
    """An engine Clip cut to its first `frames` frames (its tokens stay whole: tau indexes them)."""
    per_frame = ("features", "joints", "path", "head", "delta", "tau")
    cut = {name: getattr(engine_clip, name)[:frames] for name in per_frame}
    waypoints = np.asarray(engine_clip.waypoints)
    return dataclasses.replace(engine_clip, valid_len=min(int(engine_clip.valid_len), frames),
                               waypoints=waypoints[waypoints[:, 0] < frames], **cut)


# ---------------------------------------------------------------------- exports

EXPORT_KINDS = ("npz", "bvh", "mp4")


def export_clip(clip, kind, out_path):
    """Write the clip as .npz (arrays + segments), .bvh (t2mjax.files.bvh) or .mp4 (t2mjax.files.render); returns
    (path, message). The npz keys are the ones `t2mjax render` reads (joints, path, waypoints, fps)."""
    if kind not in EXPORT_KINDS:
        raise ValueError(f"kind: must be one of {EXPORT_KINDS}, got {kind!r}")
    out_path = pathlib.Path(out_path)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    if kind == "npz":
        segments = [dataclasses.asdict(s) for s in clip.segments]
        with staged_files.staged_file(out_path) as staging:
            np.savez(staging, features=clip.features, joints=clip.joints, path=clip.path,
                     path_kind=np.str_(clip.path_kind), waypoints=clip.waypoints.astype(np.float32),
                     valid_len=np.int32(clip.valid_len), fps=np.float32(clip.fps),
                     caption=np.str_(clip.segments[0].caption), segments=np.str_(json.dumps(segments)))
        return out_path, f"{out_path.name}: {clip.num_frames} frames, {len(clip.segments)} segment(s)"
    if kind == "bvh":
        from t2mjax.runtime import outputs

        deviation = outputs.write_bvh_for(out_path, clip.features, clip.joints, fps=clip.fps)
        return out_path, (f"{out_path.name}: rotation-driven pose, {deviation:.3g} m from the generated joint "
                          f"positions")
    from t2mjax.files import render

    controller = clip.path if clip.path_kind == PATH_CONTROLLER else None
    render.render_clip(clip.joints, path=clip.joints[:, skeleton.PELVIS, [0, 2]], waypoints=clip.waypoints,
                       controller_path=controller, out=out_path, fps=clip.fps, title=clip.segments[0].caption[:60])
    return out_path, f"{out_path.name}: {clip.num_frames} frames at {clip.fps:g} fps"
