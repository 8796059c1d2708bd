"""BVH files, captions in sidecars: SOMA-30 files (as t2mjax.files.bvh writes them, or any BVH of the same skeleton)
and, through t2mjax.data.retarget, files of any rig a skeleton map covers.

Axis letters: T frames, J joints (30).
A file that has every somaskel30 joint name is read as SOMA-30: joints are matched by name, so the file may list
them in any order; every joint must keep its somaskel30 parent, and no other joint may be there
(WRONG_SKELETON). Units: metres or centimetres, told apart by the bone lengths against the shipped rest pose.
Global rotations are the products of the local ones along the chain. Any other file is retargeted
(docs/RETARGET.md). Files faster than 30 fps are resampled to 30 fps (t2mjax.data.resample).
"""

import numpy as np

from t2mjax.geometry import skeleton
from t2mjax.data import records, resample, retarget
from t2mjax.data.readers import checks, kimodo

UNIT_SCALES = {"m": 1.0, "cm": 100.0}
UNIT_TOLERANCE = 0.05  # relative: a bone-length ratio within 5 % of 1 (m) or 100 (cm)


def _match_joints(names, parents, where):
    """Index in the file of each somaskel30 joint, in JOINT_NAMES order."""
    missing = [n for n in skeleton.JOINT_NAMES if n not in names]
    unexpected = [n for n in names if n not in skeleton.JOINT_INDEX]
    if missing or unexpected or len(names) != len(set(names)):
        raise records.ClipSkipped(records.WRONG_SKELETON, f"{where}: {len(names)} joints, not somaskel30's "
                                                          f"{skeleton.NUM_JOINTS}; missing {missing[:5]}, "
                                                          f"unexpected {unexpected[:5]}")
    order = [names.index(name) for name in skeleton.JOINT_NAMES]
    for joint, name in enumerate(skeleton.JOINT_NAMES):
        file_parent = parents[order[joint]]
        parent_name = names[file_parent] if file_parent >= 0 else None
        expected = skeleton.PARENTS[joint]
        expected_name = skeleton.JOINT_NAMES[expected] if expected >= 0 else None
        if parent_name != expected_name:
            raise records.ClipSkipped(records.WRONG_SKELETON, f"{where}: joint {name} hangs from {parent_name}, "
                                                              f"somaskel30 hangs it from {expected_name}")
    return np.array(order)


def _unit_scale(joints, where):
    """1 for metres, 100 for centimetres, from frame 0's bone lengths against the rest pose."""
    rest = skeleton.rest_joints().astype(np.float64)
    parents = np.array(skeleton.PARENTS[1:])
    rest_length = np.linalg.norm(rest[1:] - rest[parents], axis=-1)
    file_length = np.linalg.norm(joints[0, 1:] - joints[0, parents], axis=-1)
    usable = rest_length > 0.01
    ratio = float(np.median(file_length[usable] / rest_length[usable]))
    for scale in UNIT_SCALES.values():
        if abs(ratio / scale - 1.0) < UNIT_TOLERANCE:
            return scale
    raise records.ClipSkipped(records.UNKNOWN_UNITS, f"{where}: bones are {ratio:.3g} x the rest pose's; expected "
                                                     f"1 (m) or 100 (cm)")


def _read_soma(parsed, where):
    """posed_joints [T, 30, 3] (m) and global_rot_mats of a somaskel30 file, at 30 fps."""
    order = _match_joints(list(parsed.names), list(parsed.parents), where)
    checks.check_bvh_motion(parsed, where, kimodo.FPS)
    joints, rotations = resample.kinematics_at(parsed, kimodo.FPS)
    joints = joints[:, order]
    return joints / _unit_scale(joints, where), rotations[:, order]


def read_motion(path):
    """(joints [T, 30, 3] in m, global rotations [T, 30, 3, 3]) of a BVH file, retargeted when it is another
    rig (raises ClipSkipped)."""
    return motion_of(checks.load_bvh(path), path)


def motion_of(parsed, path):
    """read_motion of an already parsed file (t2mjax.data.readers.checks.load_bvh) found at `path`."""
    if set(skeleton.JOINT_NAMES) <= set(parsed.names):
        joints, rotations = _read_soma(parsed, path.name)
    else:
        joints, rotations, _ = retarget.retarget_parsed(parsed, path)
    return checks.check_soma_arrays(joints, rotations, path.name)


def read_bvh(path):
    joints, rotations = read_motion(path)
    return records.RawClip(records.SOMA369, kimodo.FPS, checks.sidecar_segments(path, len(joints), kimodo.FPS),
                           joints=joints, rotations=rotations)
