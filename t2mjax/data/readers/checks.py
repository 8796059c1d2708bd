"""Validation shared by the readers: arrays, files and captions; every failure is a ClipSkipped.

Axis letters: T frames, J joints (30), C feature width.
"""

import json
import pathlib
import zipfile

import numpy as np

from t2mjax.files import bvh as bvh_io
from t2mjax.geometry import skeleton
from t2mjax.data import records, resample

J = skeleton.NUM_JOINTS
ROTATION_TOLERANCE = 1e-3  # max |R^T R - I|, as t2mjax.files.bvh accepts
# Multi-prompt durations are seconds; their frame boundaries may round one frame off the clip's length.
SEGMENT_FRAME_SLACK = 1


def load_npz(path):
    """All arrays of an .npz (UNREADABLE when it is not a valid archive)."""
    try:
        with np.load(path, allow_pickle=False) as data:
            return {key: data[key] for key in data.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, KeyError) as error:
        raise records.ClipSkipped(records.UNREADABLE, f"{path.name}: not a readable .npz ({error})") from None


def load_bvh(path):
    """A BVH file parsed (t2mjax.files.bvh.ParsedBvh; UNREADABLE when it cannot be read or parsed)."""
    try:
        return bvh_io.parse_bvh(path)
    except (OSError, UnicodeDecodeError, ValueError) as error:
        raise records.ClipSkipped(records.UNREADABLE, f"{pathlib.Path(path).name}: not a readable BVH "
                                                      f"({error})") from None


def load_npy(path, mmap=False):
    try:
        return np.load(path, allow_pickle=False, mmap_mode="r" if mmap else None)
    except (OSError, ValueError, EOFError) as error:
        raise records.ClipSkipped(records.UNREADABLE, f"{path.name}: not a readable .npy ({error})") from None


def load_json(path):
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
        raise records.ClipSkipped(records.UNREADABLE, f"{path.name}: not valid JSON ({error})") from None


def _first_non_finite_frame(array):
    bad = ~np.isfinite(array.reshape(len(array), -1)).all(axis=1)
    return np.flatnonzero(bad)


def check_finite(array, name):
    frames = _first_non_finite_frame(array)
    if frames.size:
        raise records.ClipSkipped(records.NON_FINITE, f"{name}: {frames.size} frame(s) hold NaN or inf, first "
                                                      f"frame {frames[0]}")


def check_frames(num_frames, name):
    if num_frames < records.MIN_FRAMES:
        raise records.ClipSkipped(records.TOO_SHORT, f"{name}: {num_frames} frame(s), need at least "
                                                     f"{records.MIN_FRAMES}")


def check_soma_arrays(joints, rotations, where):
    """posed_joints [T, 30, 3] and global_rot_mats [T, 30, 3, 3]: shapes, frames, finite, rotations."""
    joints, rotations = np.asarray(joints), np.asarray(rotations)
    if joints.ndim != 3 or joints.shape[-1] != 3:
        raise records.ClipSkipped(records.BAD_SHAPE, f"{where} posed_joints: expected [T, {J}, 3], got {joints.shape}")
    if joints.shape[1] != J:
        raise records.ClipSkipped(records.WRONG_JOINT_COUNT, f"{where} posed_joints: {joints.shape[1]} joints, "
                                                             f"somaskel30 has {J}")
    if rotations.ndim != 4 or rotations.shape[-2:] != (3, 3):
        raise records.ClipSkipped(records.BAD_SHAPE, f"{where} global_rot_mats: expected [T, {J}, 3, 3], got "
                                                     f"{rotations.shape}")
    if rotations.shape[1] != J:
        raise records.ClipSkipped(records.WRONG_JOINT_COUNT, f"{where} global_rot_mats: {rotations.shape[1]} "
                                                             f"joints, somaskel30 has {J}")
    if rotations.shape[0] != joints.shape[0]:
        raise records.ClipSkipped(records.BAD_SHAPE, f"{where}: posed_joints has {joints.shape[0]} frames, "
                                                     f"global_rot_mats {rotations.shape[0]}")
    check_frames(len(joints), where)
    check_finite(joints, f"{where} posed_joints")
    check_finite(rotations, f"{where} global_rot_mats")
    rotations64 = rotations.astype(np.float64)
    gram = np.einsum("tjki,tjkl->tjil", rotations64, rotations64) - np.eye(3)
    bad = (np.abs(gram).max(axis=(-2, -1)) > ROTATION_TOLERANCE) | (np.linalg.det(rotations64) <= 0)
    if bad.any():
        frame, joint = np.argwhere(bad)[0]
        raise records.ClipSkipped(records.NOT_ROTATIONS, f"{where} global_rot_mats: frame {frame} joint "
                                                         f"{skeleton.JOINT_NAMES[joint]} is not a rotation "
                                                         f"(|R^T R - I| > {ROTATION_TOLERANCE} or det <= 0)")
    return joints.astype(np.float32), rotations.astype(np.float32)


def check_features(features, width, where):
    features = np.asarray(features)
    if features.ndim != 2 or features.shape[1] != width:
        raise records.ClipSkipped(records.WRONG_FEATURE_WIDTH, f"{where}: expected features [T, {width}], got "
                                                               f"shape {features.shape}")
    check_frames(len(features), where)
    check_finite(features, where)
    return np.asarray(features, np.float32)


def _caption(text, where):
    if not isinstance(text, str):
        raise records.ClipSkipped(records.BAD_META, f"{where}: a caption must be a string, got {type(text).__name__}")
    if not text.strip():
        raise records.ClipSkipped(records.EMPTY_CAPTION, f"{where}: caption is empty")
    return text.strip()


def segments_from_meta(meta, num_frames, fps, where):
    """Kimodo meta.json captions -> segments: "text" covers the clip; "texts" + "durations" (seconds) tile it."""
    if not isinstance(meta, dict):
        raise records.ClipSkipped(records.BAD_META, f"{where}: expected a JSON object")
    if "texts" in meta:
        texts, durations = meta["texts"], meta.get("durations")
        if not isinstance(texts, list) or not texts:
            raise records.ClipSkipped(records.BAD_META, f"{where}: 'texts' must be a non-empty list")
        if not isinstance(durations, list) or len(durations) != len(texts):
            raise records.ClipSkipped(records.BAD_SEGMENTS, f"{where}: 'durations' must list one duration per "
                                                            f"text ({len(texts)}), got {durations!r}")
        if not all(isinstance(d, (int, float)) and not isinstance(d, bool) and d > 0 for d in durations):
            raise records.ClipSkipped(records.BAD_SEGMENTS, f"{where}: 'durations' must be seconds > 0, got "
                                                            f"{durations}")
        ends = np.round(np.cumsum(durations) * fps).astype(int)
        if abs(ends[-1] - num_frames) > SEGMENT_FRAME_SLACK:
            raise records.ClipSkipped(records.BAD_SEGMENTS, f"{where}: durations sum to {ends[-1]} frames at {fps:g} "
                                                            f"fps, the motion has {num_frames}")
        ends[-1] = num_frames
        starts = np.concatenate([[0], ends[:-1]])
        if np.any(ends <= starts):
            raise records.ClipSkipped(records.BAD_SEGMENTS, f"{where}: a duration rounds to zero frames")
        return tuple(records.Segment(_caption(t, f"{where} texts[{i}]"), int(s), int(e))
                     for i, (t, s, e) in enumerate(zip(texts, starts, ends)))
    if "text" in meta:
        return (records.Segment(_caption(meta["text"], f"{where} text"), 0, num_frames),)
    raise records.ClipSkipped(records.MISSING_CAPTION, f"{where}: no 'text' or 'texts'")


def sidecar_segments(path, num_frames, fps):
    """Captions beside a file: NAME.json (meta.json schema) or NAME.txt (one caption per line, whole clip)."""
    meta, text = path.with_suffix(".json"), path.with_suffix(".txt")
    if meta.is_file():
        return segments_from_meta(load_json(meta), num_frames, fps, meta.name)
    if text.is_file():
        try:
            lines = text.read_text(encoding="utf-8").splitlines()
        except (OSError, UnicodeDecodeError) as error:
            raise records.ClipSkipped(records.UNREADABLE, f"{text.name}: {error}") from None
        lines = [line for line in lines if line.strip()]
        if not lines:
            raise records.ClipSkipped(records.EMPTY_CAPTION, f"{text.name}: no caption lines")
        return tuple(records.Segment(_caption(line, text.name), 0, num_frames) for line in lines)
    raise records.ClipSkipped(records.MISSING_CAPTION, f"{path.name}: no caption file {meta.name} or {text.name}")


def sidecar_files(path):
    """The caption file sidecar_segments reads, as a list (for hashing the source)."""
    return [p for p in (path.with_suffix(".json"), path.with_suffix(".txt")) if p.is_file()][:1]


def check_bvh_motion(parsed, where, min_fps):
    """A parsed BVH's MOTION (t2mjax.files.bvh.ParsedBvh): enough frames, a usable Frame Time, finite values."""
    check_frames(len(parsed.motion), where)
    frame_time = parsed.frame_time
    if not (np.isfinite(frame_time) and frame_time > 0):
        raise records.ClipSkipped(records.BAD_FRAME_TIME, f"{where}: Frame Time is {frame_time!r}, must be a "
                                                          f"number of seconds > 0")
    if 1.0 / frame_time < min_fps * (1 - resample.RATE_TOLERANCE):
        raise records.ClipSkipped(records.WRONG_FPS, f"{where}: {1.0 / frame_time:g} fps, below {min_fps:g} fps "
                                                     f"(faster files are resampled, slower ones are not)")
    check_finite(parsed.motion, f"{where} MOTION")
