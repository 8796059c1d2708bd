"""A foreign rig the retarget tests build themselves from a SOMA-30 motion, with its own skeleton map.

The rig has SOMA-30's bones, but: some joints renamed; another zero pose (every joint's local frame turned by a
fixed signed permutation B[j], as Maya-style joint orients bake them in); centimetres; Z up; a 6-channel
pelvis under a moving world root; `XYZ` rotation channels; any frame rate. Written here with scipy's Euler
angles, not with t2mjax.files.bvh, so that the reader is checked against an independent writer.
"""

import json

import numpy as np
from scipy.spatial.transform import Rotation

from t2mjax.geometry import skeleton

RENAMED = {"Hips": "pelvis", "Spine1": "spine_01", "LeftArm": "upperarm_l", "RightShin": "calf_r",
           "Head": "head_bone", "LeftToeBase": "ball_l"}
ROOT_NAME = "world"
# File axes in SOMA coordinates: the file's X is SOMA's left, its Z is SOMA's up, its -Y SOMA's forward.
FILE_FROM_SOMA = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])  # v_file = FILE_FROM_SOMA @ v_soma
AXES = {"left": "+X", "up": "+Z", "forward": "-Y"}
CM = 100.0
SIGNED = {f"{s}{a}": np.eye(3)[i] * (1 if s == "+" else -1) for i, a in enumerate("XYZ") for s in "+-"}


def rig_name(joint):
    return RENAMED.get(skeleton.JOINT_NAMES[joint], skeleton.JOINT_NAMES[joint])


def joint_orients(seed=0):
    """B [30, 3, 3]: a random proper signed permutation per joint."""
    rng = np.random.default_rng(seed)
    orients = []
    for _ in range(skeleton.NUM_JOINTS):
        while True:
            matrix = np.eye(3)[rng.permutation(3)] * rng.choice([-1.0, 1.0], size=3)[:, None]
            if np.linalg.det(matrix) > 0:
                orients.append(matrix)
                break
    return np.stack(orients)


def _axis_name(vector):
    return next(name for name, axis in SIGNED.items() if np.allclose(axis, vector))


def skeleton_map(orients, ground="as-recorded"):
    """The rig's map: every joint driven by its renamed twin; two declared axes each (local X and Y of the
    file's joint frame, and where SOMA's rest pose has them)."""
    joints = {}
    for joint, name in enumerate(skeleton.JOINT_NAMES):
        axes = {}
        for column in (0, 1):
            local_file = FILE_FROM_SOMA @ np.eye(3)[column]  # the joint's local axis, in file coordinates
            axes[_axis_name(local_file)] = _axis_name(orients[joint][:, column])
        joints[name] = {"source": rig_name(joint), "axes": axes}
    return {"format": "t2mjax-skeleton-map", "version": 1, "rig": "test-rig", "units": "cm", "axes": AXES,
            "ground": ground, "joints": joints}


def write_map(path, orients, **kwargs):
    path.write_text(json.dumps(skeleton_map(orients, **kwargs), indent=1))


def _numbers(values):
    return " ".join(f"{v:.6f}" for v in values)


def write_rig_bvh(path, pelvis, global_rot_mats, fps, orients, root_shift_cm=(30.0, -40.0, 5.0), root_yaw_deg=25.0):
    """Write the rig's BVH of a SOMA motion: pelvis [T, 3] m, global rotations [T, 30, 3, 3]."""
    rest = skeleton.rest_joints().astype(np.float64)
    parents = skeleton.PARENTS
    to_file = FILE_FROM_SOMA
    # Source frames in file coordinates: G_file = W R B W^T; offsets W B[parent]^T (rest offset), in cm.
    frames = to_file @ global_rot_mats @ orients[None] @ to_file.T
    root_rotation = Rotation.from_euler("z", root_yaw_deg, degrees=True).as_matrix()
    root_shift = np.array(root_shift_cm)
    pelvis_file = (pelvis @ to_file.T) * CM
    # The pelvis hangs from the world root: its local transform is the root's inverse applied to its world one.
    pelvis_local_position = (pelvis_file - root_shift) @ root_rotation
    local = np.empty_like(frames)
    local[:, 0] = root_rotation.T @ frames[:, 0]
    for joint in range(1, skeleton.NUM_JOINTS):
        local[:, joint] = np.swapaxes(frames[:, parents[joint]], -1, -2) @ frames[:, joint]
    offsets = [to_file @ orients[parents[j]].T @ (rest[j] - rest[parents[j]]) * CM if j else np.zeros(3)
               for j in range(skeleton.NUM_JOINTS)]

    lines = ["HIERARCHY", f"ROOT {ROOT_NAME}", "{", "OFFSET 0 0 0",
             "CHANNELS 6 Xposition Yposition Zposition Xrotation Yrotation Zrotation"]

    def emit(joint):
        lines.extend([f"JOINT {rig_name(joint)}", "{", "OFFSET " + _numbers(offsets[joint] if joint else [7, 8, 9])])
        channels = "CHANNELS 6 Xposition Yposition Zposition" if joint == 0 else "CHANNELS 3"
        lines.append(channels + " Xrotation Yrotation Zrotation")
        children = [c for c in range(skeleton.NUM_JOINTS) if parents[c] == joint]
        for child in children:
            emit(child)
        if not children:
            lines.extend(["End Site", "{", "OFFSET 0 0 0", "}"])
        lines.append("}")

    emit(0)
    lines.append("}")
    frame_count = len(pelvis)
    lines += ["MOTION", f"Frames: {frame_count}", f"Frame Time: {1.0 / fps:.9f}"]
    # Intrinsic "XYZ" is R = Rx @ Ry @ Rz: the channel order as listed.
    root_angles = Rotation.from_matrix(root_rotation).as_euler("XYZ", degrees=True)
    euler = Rotation.from_matrix(local.reshape(-1, 3, 3)).as_euler("XYZ", degrees=True).reshape(frame_count, -1, 3)
    for t in range(frame_count):
        row = [*root_shift, *root_angles, *pelvis_local_position[t], *euler[t, 0]]
        for joint in _hierarchy_order()[1:]:
            row += list(euler[t, joint])
        lines.append(_numbers(row))
    path.write_text("\n".join(lines) + "\n")


def _hierarchy_order():
    order = []

    def visit(joint):
        order.append(joint)
        for child in range(skeleton.NUM_JOINTS):
            if skeleton.PARENTS[child] == joint:
                visit(child)

    visit(0)
    return order
