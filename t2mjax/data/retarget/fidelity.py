"""How faithful a retarget is to its source: bone directions and heading (tests and bench/retarget_fidelity.py).

Axis letters: T frames, J joints (30), B mapped bones.
A mapped bone runs from a driven SOMA joint's nearest driven SOMA ancestor to it; its source twin joins the
two source joints that drive them. Directions are compared, not lengths: SOMA-30's lengths replace the source's.
"""

import numpy as np

from t2mjax.geometry import angles, motion, skeleton


def source_on_soma(source_joints, names, skeleton_map):
    """[T, 30, 3]: each driven SOMA joint at the position of its source joint, NaN where no source drives it."""
    index = {name: position for position, name in enumerate(names)}
    placed = np.full(source_joints.shape[:1] + (skeleton.NUM_JOINTS, 3), np.nan)
    for soma_name, source_name in skeleton_map.sources.items():
        placed[:, skeleton.JOINT_INDEX[soma_name]] = source_joints[:, index[source_name]]
    return placed


def mapped_bones(skeleton_map):
    """[(ancestor, joint)] SOMA indices of every mapped bone."""
    bones = []
    for soma_name in skeleton_map.sources:
        joint = skeleton.JOINT_INDEX[soma_name]
        ancestor = skeleton.PARENTS[joint]
        while ancestor >= 0 and skeleton.JOINT_NAMES[ancestor] not in skeleton_map.sources:
            ancestor = skeleton.PARENTS[ancestor]
        if ancestor >= 0:
            bones.append((ancestor, joint))
    return bones


def direction_angles(soma_joints, placed_source, bones):
    """Angle in degrees [T, B] between each mapped bone of the retarget and of the source; NaN for a source
    bone shorter than 1 mm (no direction)."""
    start, end = np.array(bones).T
    soma = soma_joints[:, end] - soma_joints[:, start]
    source = placed_source[:, end] - placed_source[:, start]
    source_length = np.linalg.norm(source, axis=-1)
    cos = (soma * source).sum(-1) / (np.linalg.norm(soma, axis=-1) * np.maximum(source_length, 1e-12))
    return np.where(source_length > 1e-3, np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))), np.nan)


def heading_difference(soma_joints, placed_source):
    """Signed difference in degrees [T] of the 369 heading (from the hip joints) of the retarget and the source."""
    soma = np.asarray(motion.heading_from_joints(soma_joints))
    source = np.asarray(motion.heading_from_joints(placed_source))
    return np.degrees(np.asarray(angles.wrap_angle(soma - source)))
