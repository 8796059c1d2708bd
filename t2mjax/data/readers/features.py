"""Single-file SOMA clips: NAME.npy [T, 369]; NAME.npz with `features` [T, 369] or posed_joints +
global_rot_mats; captions in the sidecar NAME.json or NAME.txt.

Axis letters: T frames.
"""

from t2mjax.data import records
from t2mjax.data.readers import checks, kimodo

WIDTH = records.FEATURE_WIDTH[records.SOMA369]


def read_npy(path):
    features = checks.check_features(checks.load_npy(path), WIDTH, path.name)
    return records.RawClip(records.SOMA369, kimodo.FPS, checks.sidecar_segments(path, len(features), kimodo.FPS),
                           features=features)


def read_npz(path):
    """NAME.npz: `features` [T, 369], or posed_joints + global_rot_mats (encoded like a Kimodo clip)."""
    data = checks.load_npz(path)
    if "features" in data:
        features = checks.check_features(data["features"], WIDTH, f"{path.name} features")
        return records.RawClip(records.SOMA369, kimodo.FPS, checks.sidecar_segments(path, len(features), kimodo.FPS),
                               features=features)
    joints, rotations = kimodo.soma_arrays(path, data)
    return records.RawClip(records.SOMA369, kimodo.FPS, checks.sidecar_segments(path, len(joints), kimodo.FPS),
                           joints=joints, rotations=rotations)
