"""Controller training data: clips from a directory, procedural paths, caption features.

Axis letters: N clips, T frames. Paths are ground (x, z) in metres; angles are psi = atan2(dz, dx).

Clip directory format (`load_clip_dir(path)`): every entry below `path`, in sorted order, that is
- `NAME.npy`: 369-d features [T, 369] (t2mjax.motion layout);
- `NAME.npz` with `features` [T, 369], or with `posed_joints` [T, 30, 3] + `global_rot_mats` [T, 30, 3, 3]
  (encoded with t2mjax.motion.encode_features);
- a folder `NAME/` holding `motion.npz` as above (the layout of ../shared/data/kimodo-soma30-examples).
The GT root path is root(features)[..., [0, 2]] (the smoothed root) and the GT facing is
psi = pi/2 - heading_angle(features). The caption feature [512] is, in this order of preference: an npz key
`caption_feat`, a file `NAME.caption.npy` beside the clip or `caption_feat.npy` in its folder; otherwise the
caption text (an npz key `caption`, or meta.json's "text" / first of "texts" in the folder) is mapped to a
caption class by keywords ("backward" -> walk backward, "jog"/"run" -> jog, else walk) and gets that class's
fixed random feature (`class_features`). A clip without any of these is an error.

Caption features without CLIP: there are no CLIP weights on these machines, so each caption class has a fixed
random vector (standard normal, 512-d, seeded by the class name): the controller learns class-conditional
behaviour (speed range, backward facing) from it. Real CLIP features replace it once the text tower is loaded.
"""

import json
import pathlib

import numpy as np

from t2mjax import motion
from t2mjax.caption_features import caption_class, class_feature
from train import paths as procedural

CAPTION_DIM = 512


def class_features(names=procedural.CAPTION_CLASSES, dim=CAPTION_DIM):
    return np.stack([class_feature(name, dim) for name in names])


def path_and_facing(features):
    """(path [..., T, 2], facing [..., T]) from 369-d features: the smoothed root and psi = pi/2 - theta."""
    root = np.asarray(motion.root(features))
    theta = np.asarray(motion.heading_angle(features))
    return root[..., [0, 2]].astype(np.float32), np.unwrap(np.pi / 2 - theta, axis=-1).astype(np.float32)


def _features_from_npz(data, where):
    if "features" in data:
        return np.asarray(data["features"], np.float32)
    if "posed_joints" in data and "global_rot_mats" in data:
        return np.asarray(motion.encode_features(data["posed_joints"], data["global_rot_mats"]), np.float32)
    raise ValueError(f"{where}: an npz clip needs `features` or `posed_joints` + `global_rot_mats`, has {sorted(data)}")


def _caption_text(folder, data):
    if data is not None and "caption" in data:
        return str(data["caption"])
    meta = folder / "meta.json" if folder is not None else None
    if meta is not None and meta.is_file():
        info = json.loads(meta.read_text())
        if "text" in info:
            return info["text"]
        if info.get("texts"):
            return info["texts"][0]
    return None


def load_clip(entry):
    """One clip: {'name', 'path' [T, 2], 'facing' [T], 'caption_feat' [512], 'caption'} from a directory entry."""
    entry = pathlib.Path(entry)
    folder, data = None, None
    if entry.is_dir():
        folder, file = entry, entry / "motion.npz"
        if not file.is_file():
            raise ValueError(f"{entry}: a clip folder needs motion.npz")
    else:
        file = entry
    if file.suffix == ".npy":
        features = np.asarray(np.load(file), np.float32)
    else:
        data = dict(np.load(file))
        features = _features_from_npz(data, file)
    if features.ndim != 2 or features.shape[1] != motion.NUM_FEATURES or features.shape[0] < 2:
        raise ValueError(f"{file}: features must be [T >= 2, {motion.NUM_FEATURES}], got {features.shape}")
    if not np.all(np.isfinite(features)):
        raise ValueError(f"{file}: features contain NaN or inf")
    caption = _caption_text(folder, data)
    beside = entry.with_name(entry.stem + ".caption.npy") if folder is None else folder / "caption_feat.npy"
    if data is not None and "caption_feat" in data:
        feature = np.asarray(data["caption_feat"], np.float32)
    elif beside.is_file():
        feature = np.asarray(np.load(beside), np.float32)
    elif caption is not None:
        feature = class_feature(caption_class(caption))
    else:
        raise ValueError(f"{entry}: no caption feature (caption_feat key, {beside.name}) and no caption text")
    if feature.shape != (CAPTION_DIM,):
        raise ValueError(f"{entry}: caption feature must be [{CAPTION_DIM}], got {feature.shape}")
    path, facing = path_and_facing(features)
    return {"name": entry.name, "path": path, "facing": facing, "caption_feat": feature, "caption": caption}


def load_clip_dir(directory):
    """(clips, skipped): every clip under `directory` (module docstring) in sorted order, and the names of
    the .npy files that are not [T, 369] features (e.g. a skeleton's rest joints), for the caller to report."""
    directory = pathlib.Path(directory)
    if not directory.is_dir():
        raise FileNotFoundError(f"{directory}: clip directory not found")
    clips, skipped = [], []
    for entry in sorted(directory.iterdir()):
        if entry.suffix == ".npy" and not entry.name.endswith(".caption.npy"):
            shape = np.load(entry, mmap_mode="r").shape
            if len(shape) != 2 or shape[1] != motion.NUM_FEATURES:
                skipped.append(f"{entry.name} (shape {shape}, not [T, {motion.NUM_FEATURES}])")
                continue
            clips.append(load_clip(entry))
        elif entry.suffix == ".npz" or (entry / "motion.npz").is_file():
            clips.append(load_clip(entry))
    if not clips:
        raise ValueError(f"{directory}: no clips (.npy, .npz, or folders with motion.npz)")
    return clips, skipped


def windows(clips, T, stride):
    """Fixed-length training windows from clips: {'path' [N, T, 2] (start at the origin), 'facing' [N, T], 'caption_feat'}.

    Clips shorter than T give none; they are returned by name in 'skipped' so the caller can say so.
    """
    out = {"path": [], "facing": [], "caption_feat": [], "skipped": []}
    for clip in clips:
        length = len(clip["path"])
        if length < T:
            out["skipped"].append(f"{clip['name']} ({length} frames < {T})")
            continue
        for start in range(0, length - T + 1, stride):
            window = clip["path"][start:start + T]
            out["path"].append(window - window[:1])
            out["facing"].append(clip["facing"][start:start + T])
            out["caption_feat"].append(clip["caption_feat"])
    for key in ("path", "facing", "caption_feat"):
        out[key] = np.asarray(out[key], np.float32)
    return out


def rotate(path_NT2, facing_NT, angle_N):
    """Rotate paths about the origin and their facings by angle_N (psi convention): augmentation."""
    cos, sin = np.cos(angle_N)[:, None], np.sin(angle_N)[:, None]
    x, z = path_NT2[..., 0], path_NT2[..., 1]
    return np.stack([cos * x - sin * z, sin * x + cos * z], -1), facing_NT + angle_N[:, None]
