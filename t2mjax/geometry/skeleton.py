"""The 30-joint reduced SOMA skeleton (somaskel30) the 369-d features are defined on.

Joint order and parents follow ../shared/docs/MOTION_FORMAT.md; everything that indexes joints by name
imports it from here.
"""

import pathlib

import numpy as np

JOINT_NAMES = (
    "Hips", "Spine1", "Spine2", "Chest", "Neck1", "Neck2", "Head", "Jaw", "LeftEye", "RightEye",
    "LeftShoulder", "LeftArm", "LeftForeArm", "LeftHand", "LeftHandThumbEnd", "LeftHandMiddleEnd",
    "RightShoulder", "RightArm", "RightForeArm", "RightHand", "RightHandThumbEnd", "RightHandMiddleEnd",
    "LeftLeg", "LeftShin", "LeftFoot", "LeftToeBase",
    "RightLeg", "RightShin", "RightFoot", "RightToeBase",
)
PARENTS = (-1, 0, 1, 2, 3, 4, 5, 6, 6, 6, 3, 10, 11, 12, 13, 13, 3, 16, 17, 18, 19, 19, 0, 22, 23, 24, 0, 26, 27, 28)
NUM_JOINTS = len(JOINT_NAMES)

JOINT_INDEX = {name: index for index, name in enumerate(JOINT_NAMES)}
PELVIS = JOINT_INDEX["Hips"]
LEFT_HIP = JOINT_INDEX["LeftLeg"]
RIGHT_HIP = JOINT_INDEX["RightLeg"]
# Order of the four contact channels in dims 365:369.
FOOT_JOINTS = (JOINT_INDEX["LeftFoot"], JOINT_INDEX["LeftToeBase"], JOINT_INDEX["RightFoot"], JOINT_INDEX["RightToeBase"])
TOE_JOINTS = (JOINT_INDEX["LeftToeBase"], JOINT_INDEX["RightToeBase"])
REST_JOINTS_FILE = pathlib.Path(__file__).resolve().parents[1] / "assets" / "somaskel30_rest_joints.npy"


def rest_joints():
    """The somaskel30 rest pose [30, 3] in metres, relative to the pelvis (shipped with the package); every shared
    clip has its bone lengths to 1e-6 m."""
    return np.load(REST_JOINTS_FILE)


def bone_lengths(joints):
    """[..., J - 1] lengths of the bones joint j -> PARENTS[j], j = 1..29, of joints [..., J, 3] (numpy or jax:
    only indexing and arithmetic); the root, joint 0, is the only joint without a parent."""
    bones = joints[..., 1:, :] - joints[..., list(PARENTS[1:]), :]
    return (bones * bones).sum(axis=-1) ** 0.5


def bone_offsets(rest_joints: np.ndarray) -> np.ndarray:
    """Rest-pose offset of every joint from its parent, [30, 3]; the root's offset is its rest position."""
    rest_joints = np.asarray(rest_joints, np.float32)
    if rest_joints.shape != (NUM_JOINTS, 3):
        raise ValueError(f"rest_joints: expected shape ({NUM_JOINTS}, 3), got {rest_joints.shape}")
    parents = np.array(PARENTS)
    offsets = rest_joints.copy()
    offsets[1:] -= rest_joints[parents[1:]]
    return offsets
