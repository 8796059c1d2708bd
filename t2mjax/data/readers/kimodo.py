"""Kimodo clip folders: motion.npz + meta.json.

Axis letters: T frames, J joints (30).
motion.npz: posed_joints [T, 30, 3], global_rot_mats [T, 30, 3, 3] (foot_contacts is not read: contacts are
recomputed by the label rule, so a clip and its mirror agree). meta.json: "text", or "texts" + "durations".
"""

from t2mjax.data import records
from t2mjax.data.readers import checks

FPS = 30.0
MOTION_FILE = "motion.npz"
META_FILE = "meta.json"


def is_clip_folder(path):
    return path.is_dir() and (path / MOTION_FILE).is_file()


def folder_files(folder):
    """The files a folder clip is made of (hashed for incremental rebuilds)."""
    return [p for p in (folder / MOTION_FILE, folder / META_FILE) if p.is_file()]


def soma_arrays(path, data=None):
    """(posed_joints, global_rot_mats) of an .npz, checked."""
    data = checks.load_npz(path) if data is None else data
    missing = [key for key in ("posed_joints", "global_rot_mats") if key not in data]
    if missing:
        raise records.ClipSkipped(records.MISSING_KEY, f"{path.name}: lacks {missing} (has {sorted(data)})")
    return checks.check_soma_arrays(data["posed_joints"], data["global_rot_mats"], path.name)


def read_folder(folder):
    joints, rotations = soma_arrays(folder / MOTION_FILE)
    meta = folder / META_FILE
    if not meta.is_file():
        raise records.ClipSkipped(records.MISSING_CAPTION, f"{folder.name}: no {META_FILE}")
    segments = checks.segments_from_meta(checks.load_json(meta), len(joints), FPS, f"{folder.name}/{META_FILE}")
    return records.RawClip(records.SOMA369, FPS, segments, joints=joints, rotations=rotations)

