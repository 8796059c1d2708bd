"""Forward kinematics and global <-> local rotations against the shared clips' posed_joints."""

import jax
import numpy as np
import pytest

from t2mjax.geometry import kinematics, motion
from tests.conftest import CLIP_NAMES

FK_TOLERANCE = 1e-5  # m; float32 FK measures at most 9.5e-7 m on the shared clips (bench/motion_features.py)


@pytest.fixture(scope="module")
def rest_joints(examples_dir):
    return np.load(examples_dir / "somaskel30_rest_joints.npy")


def _load(examples_dir, name):
    clip = np.load(examples_dir / name / "motion.npz")
    return clip["posed_joints"], clip["global_rot_mats"]


def _numpy_fk(rotations, pelvis, rest):
    """p[j] = p[parent] + R_global[parent] @ (rest[j] - rest[parent]), float64, one joint at a time."""
    parents = [-1, 0, 1, 2, 3, 4, 5, 6, 6, 6, 3, 10, 11, 12, 13, 13, 3, 16, 17, 18, 19, 19, 0, 22, 23, 24,
               0, 26, 27, 28]  # MOTION_FORMAT.md
    rotations = rotations.astype(np.float64)
    joints = np.zeros(rotations.shape[:-1])
    joints[:, 0] = pelvis
    for joint in range(1, 30):
        offset = rest[joint] - rest[parents[joint]]
        joints[:, joint] = joints[:, parents[joint]] + rotations[:, parents[joint]] @ offset
    return joints


def test_convention_matches_the_shared_data_in_float64(examples_dir, rest_joints):
    # Independent of t2mjax: shows which convention the data follows (the parent's rotation moves the child).
    for name in CLIP_NAMES:
        joints, rotations = _load(examples_dir, name)
        fk = _numpy_fk(rotations, joints[:, 0], rest_joints.astype(np.float64))
        np.testing.assert_allclose(fk, joints, atol=1e-6, rtol=0, err_msg=name)


@pytest.mark.parametrize("name", CLIP_NAMES)
def test_joints_from_rotations_reproduce_posed_joints(examples_dir, rest_joints, name):
    joints, rotations = _load(examples_dir, name)
    fk = jax.jit(kinematics.joints_from_rotations)(rotations, joints[:, 0], rest_joints)
    np.testing.assert_allclose(np.asarray(fk), joints, atol=FK_TOLERANCE, rtol=0)


def test_fk_from_stored_rot6d_matches(examples_dir, rest_joints):
    joints, rotations = _load(examples_dir, CLIP_NAMES[0])
    rot6d = motion.matrix_to_rot6d(rotations)
    fk = jax.jit(kinematics.joints_from_rotations)(motion.rot6d_to_matrix(rot6d), joints[:, 0], rest_joints)
    np.testing.assert_allclose(np.asarray(fk), joints, atol=FK_TOLERANCE, rtol=0)


def test_local_global_round_trip_and_definition(examples_dir):
    _, rotations = _load(examples_dir, CLIP_NAMES[4])
    local = np.asarray(kinematics.local_rotations(rotations))
    np.testing.assert_allclose(local[:, 0], rotations[:, 0], atol=0, rtol=0)
    # LeftShin's parent is LeftLeg (22): R_global[23] = R_global[22] @ R_local[23].
    np.testing.assert_allclose(rotations[:, 22] @ local[:, 23], rotations[:, 23], atol=1e-6, rtol=0)
    np.testing.assert_allclose(np.asarray(kinematics.global_rotations(local)), rotations, atol=1e-5, rtol=0)
    # Local rotations stay rotations.
    identity = np.einsum("tjab,tjac->tjbc", local, local)
    np.testing.assert_allclose(identity, np.broadcast_to(np.eye(3), identity.shape), atol=1e-5, rtol=0)


def test_batched_and_bad_shapes(examples_dir, rest_joints):
    joints, rotations = _load(examples_dir, CLIP_NAMES[0])
    batch = np.stack([rotations[:10], rotations[10:20]])
    fk = kinematics.joints_from_rotations(batch, np.stack([joints[:10, 0], joints[10:20, 0]]), rest_joints)
    np.testing.assert_allclose(np.asarray(fk[1]), joints[10:20], atol=FK_TOLERANCE, rtol=0)
    with pytest.raises(ValueError, match="global_rot_mats"):
        kinematics.joints_from_rotations(rotations[:, :29], joints[:, 0], rest_joints)
    with pytest.raises(ValueError, match="root_position"):
        kinematics.joints_from_rotations(rotations, joints[:5, 0], rest_joints)
    with pytest.raises(ValueError, match="rest_joints"):
        kinematics.joints_from_rotations(rotations, joints[:, 0], rest_joints[:29])
