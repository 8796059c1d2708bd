"""Motion transfer: a parsed foreign BVH and its skeleton map -> SOMA-30 joints and global rotations.

Axis letters: T frames, J joints (30 SOMA, or the source's count where names say `source`).
Steps (docs/RETARGET.md): local transforms at 30 fps (resampled when the file is faster), forward kinematics of
the source (6-channel joints and a root above the pelvis composed as the file says), the file's axes and units
turned into SOMA's, global rotations through the rest-pose alignment, interpolated and rigid joints, the pelvis
at the source's scaled by the leg-length ratio, SOMA-30's bone lengths by forward kinematics of its rest pose,
then grounding.
"""

import numpy as np

from t2mjax.files import bvh as bvh_io
from t2mjax.geometry import skeleton
from t2mjax.data import resample
from t2mjax.data.retarget import alignment, skeleton_map as maps

TARGET_FPS = 30.0
# Kimodo's shared clips hold planted toes (speed below the contact rule's 0.15 m/s) at a median 0.0302 m
# (bench/retarget_fidelity.py measures it again); a planted-toes map puts the clip's median there.
PLANTED_TOE_HEIGHT = 0.0302
PLANTED_SPEED = 0.15  # m/s, the contact label rule of MOTION_FORMAT.md
LOW_TOE_QUANTILE = 10  # percent: with no planted toe (a clip in the air throughout), the lowest toe frames


def zero_pose(parsed):
    """Source joints [J_source, 3] with every rotation identity and the file's OFFSETs (file axes and units)."""
    joints = np.zeros((len(parsed.names), 3))
    for index, parent in enumerate(parsed.parents):
        joints[index] = parsed.offsets[index] + (joints[parent] if parent >= 0 else 0.0)
    return joints


LEG_PARTS = ("Leg", "Shin", "Foot")  # SOMA's hip, knee and ankle joints, after "Left" or "Right"


def _leg_length(joints, hip, knee, ankle):
    return np.linalg.norm(joints[knee] - joints[hip]) + np.linalg.norm(joints[ankle] - joints[knee])


def leg_scale(skeleton_map, parsed):
    """SOMA-30's hip-to-ankle length over the source's (both legs' mean, zero-pose OFFSETs in metres)."""
    rest = skeleton.rest_joints().astype(np.float64)
    source = zero_pose(parsed) / skeleton_map.units_per_metre
    names = list(parsed.names)
    soma_length, source_length = [], []
    for side in ("Left", "Right"):
        parts = [side + part for part in LEG_PARTS]
        soma_length.append(_leg_length(rest, *(skeleton.JOINT_INDEX[p] for p in parts)))
        source_length.append(_leg_length(source, *(names.index(skeleton_map.sources[p]) for p in parts)))
    return float(np.mean(soma_length) / np.mean(source_length))


def source_motion(parsed, skeleton_map):
    """(joints [T, J_source, 3] m, global_rot_mats [T, J_source, 3, 3]) in SOMA axes at 30 fps."""
    joints, world = resample.kinematics_at(parsed, TARGET_FPS)
    to_soma = skeleton_map.to_soma
    joints = joints @ to_soma.T / skeleton_map.units_per_metre
    world = to_soma @ world @ to_soma.T
    return joints, world


def soma_rotations(skeleton_map, source_world, names, alignment_by_joint):
    """SOMA global rotations [T, 30, 3, 3]: driven joints from their source, then interpolated and rigid ones."""
    index = {name: position for position, name in enumerate(names)}
    rotations = np.empty((len(source_world), skeleton.NUM_JOINTS, 3, 3))
    for soma_name, source_name in skeleton_map.sources.items():
        joint = skeleton.JOINT_INDEX[soma_name]
        rotations[:, joint] = source_world[:, index[source_name]] @ alignment_by_joint[joint].T
    for joint, name in enumerate(skeleton.JOINT_NAMES):  # parents come first, so a rigid joint's parent is set
        if name in skeleton_map.between:
            start, end, weight = skeleton_map.between[name]
            rotations[:, joint] = resample.slerp(rotations[:, skeleton.JOINT_INDEX[start]],
                                                 rotations[:, skeleton.JOINT_INDEX[end]], weight)
        elif name in skeleton_map.rigid:
            rotations[:, joint] = rotations[:, skeleton.PARENTS[joint]]
    return rotations


def soma_joints(global_rot_mats, pelvis):
    """posed_joints [T, 30, 3]: forward kinematics of SOMA-30's rest offsets (t2mjax.geometry.kinematics' convention), in
    numpy through t2mjax.files.bvh's chain, so that clips of every length share one code path without compiling."""
    parents = np.array(skeleton.PARENTS)
    local = np.concatenate([global_rot_mats[:, :1], np.swapaxes(global_rot_mats[:, parents[1:]], -1, -2)
                            @ global_rot_mats[:, 1:]], axis=1)
    offsets = np.repeat(skeleton.bone_offsets(skeleton.rest_joints()).astype(np.float64)[None], len(pelvis), axis=0)
    offsets[:, 0] = pelvis
    joints, _ = bvh_io.chain_transforms(local, offsets, skeleton.PARENTS)
    return joints


def planted_toe_heights(joints):
    """Toe heights [P] of the frames where a toe is planted (slower than PLANTED_SPEED to the next frame)."""
    toes = joints[:, list(skeleton.TOE_JOINTS)]
    speed = np.linalg.norm(np.diff(toes, axis=0), axis=-1) * TARGET_FPS
    return toes[:-1, :, 1][speed < PLANTED_SPEED]


def ground_offset(joints):
    """Height to add so that the clip's planted toes sit at PLANTED_TOE_HEIGHT (median over planted frames)."""
    planted = planted_toe_heights(joints)
    if planted.size == 0:
        heights = joints[:-1, list(skeleton.TOE_JOINTS), 1]
        planted = heights[heights <= np.percentile(heights, LOW_TOE_QUANTILE)]
    return PLANTED_TOE_HEIGHT - float(np.median(planted))


def retarget(parsed, skeleton_map):
    """(posed_joints [T, 30, 3] m, global_rot_mats [T, 30, 3, 3]) of a parsed foreign BVH at 30 fps."""
    names = list(parsed.names)
    source_joints, source_world = source_motion(parsed, skeleton_map)
    zero = zero_pose(parsed) @ skeleton_map.to_soma.T
    alignment_by_joint = alignment.rest_alignment(skeleton_map, zero, names)
    rotations = soma_rotations(skeleton_map, source_world, names, alignment_by_joint)
    pelvis = source_joints[:, names.index(skeleton_map.sources[skeleton.JOINT_NAMES[skeleton.PELVIS]])]
    pelvis = pelvis * leg_scale(skeleton_map, parsed)
    joints = soma_joints(rotations, pelvis)
    if skeleton_map.ground == maps.GROUND_PLANTED_TOES and len(joints) >= 2:
        joints[..., 1] += ground_offset(joints)
    return joints, rotations
