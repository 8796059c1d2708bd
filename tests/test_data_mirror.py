"""Left/right mirroring: exact involution, encode/mirror commutation on the 8 shared clips, contacts, captions."""

import jax
import numpy as np
import pytest

from t2mjax.geometry import motion, skeleton
from t2mjax.data import mirror
from tests.conftest import CLIP_NAMES

encode = jax.jit(motion.encode_features)
REFLECT = np.diag([-1.0, 1.0, 1.0])


@pytest.fixture(scope="module")
def clips(examples_dir):
    out = {}
    for name in CLIP_NAMES:
        data = np.load(examples_dir / name / "motion.npz")
        joints, rotations = data["posed_joints"], data["global_rot_mats"]
        out[name] = (joints, rotations, np.asarray(encode(joints, rotations)))
    return out


def _swap_by_name(joint):
    """The mirror joint written from the names: Left<X> <-> Right<X>."""
    name = skeleton.JOINT_NAMES[joint]
    for side, other in (("Left", "Right"), ("Right", "Left")):
        if name.startswith(side):
            return skeleton.JOINT_INDEX[other + name[len(side):]]
    return joint


@pytest.mark.slow
def test_joint_swap_and_raw_mirror_follow_the_definition(clips):
    swap = np.array([_swap_by_name(j) for j in range(skeleton.NUM_JOINTS)])
    np.testing.assert_array_equal(mirror.JOINT_SWAP, swap)
    assert sum(swap != np.arange(skeleton.NUM_JOINTS)) == 22  # 11 left/right pairs
    joints, rotations, _ = clips[CLIP_NAMES[0]]
    np.testing.assert_allclose(mirror.mirror_joints(joints), joints[:, swap] @ REFLECT.T, atol=0, rtol=0)
    np.testing.assert_allclose(mirror.mirror_rotations(rotations), REFLECT @ rotations[:, swap] @ REFLECT,
                               atol=1e-7, rtol=0)
    determinant = np.linalg.det(mirror.mirror_rotations(rotations).astype(np.float64))
    np.testing.assert_allclose(determinant, 1.0, atol=1e-5)  # still proper rotations


@pytest.mark.slow
def test_mirror_twice_is_identity_bit_for_bit(clips):
    for name, (joints, rotations, features) in clips.items():
        np.testing.assert_array_equal(mirror.mirror_features(mirror.mirror_features(features)), features, name)
        np.testing.assert_array_equal(mirror.mirror_joints(mirror.mirror_joints(joints)), joints, name)
        np.testing.assert_array_equal(mirror.mirror_rotations(mirror.mirror_rotations(rotations)), rotations, name)


def test_encode_commutes_with_mirror_on_all_shared_clips(clips):
    for name, (joints, rotations, features) in clips.items():
        mirrored = np.asarray(encode(mirror.mirror_joints(joints), mirror.mirror_rotations(rotations)))
        np.testing.assert_allclose(mirrored, mirror.mirror_features(features), atol=1e-5, rtol=0, err_msg=name)
        # And the mirrored features decode to the mirrored joints.
        np.testing.assert_allclose(np.asarray(motion.features_to_joints(mirror.mirror_features(features))),
                                   mirror.mirror_joints(joints), atol=1e-5, rtol=0, err_msg=name)


def test_heading_is_negated(clips):
    _, _, features = clips["06_root_waypoints"]
    theta = np.asarray(motion.heading_angle(features))
    mirrored = np.asarray(motion.heading_angle(mirror.mirror_features(features)))
    np.testing.assert_allclose(np.angle(np.exp(1j * (mirrored + theta))), 0.0, atol=1e-5)


def test_walking_clips_mirrored_contacts_are_its_swapped_contacts(clips):
    joints, rotations, features = clips["05_root_path"]  # "A person is casually walking forward slowly"
    contacts = motion.contacts(features)
    left, right = contacts[:, :2], contacts[:, 2:]
    assert left.mean() > 0.2 and right.mean() > 0.2 and np.any(left != right)  # a real gait: feet alternate
    mirrored = np.asarray(encode(mirror.mirror_joints(joints), mirror.mirror_rotations(rotations)))
    np.testing.assert_array_equal(motion.contacts(mirrored), np.concatenate([right, left], axis=1))
    np.testing.assert_array_equal(motion.contacts(mirror.mirror_features(features)),
                                  np.concatenate([right, left], axis=1))


@pytest.mark.parametrize("text, expected", [
    ("A person turns left", "A person turns right"),
    ("Right hand up, LEFT foot forward", "Left hand up, RIGHT foot forward"),
    ("steps leftwards with the left-hand side, then rightmost",
     "steps rightwards with the right-hand side, then leftmost"),
    ("spins clockwise then counterclockwise", "spins counterclockwise then clockwise"),
    ("eats leftover food rightly", "eats leftover food rightly"),
])
def test_caption_sides_swap(text, expected):
    assert mirror.mirror_caption(text) == expected


def test_mirror_features_rejects_other_widths():
    with pytest.raises(ValueError, match="features: last axis must be 369"):
        mirror.mirror_features(np.zeros((4, 263), np.float32))
