"""kinematics.fit_bone_lengths against a one-joint-at-a-time numpy reference, and the engine's decoded body."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from t2mjax.geometry import kinematics, skeleton
from t2mjax.runtime import pipeline
from tests.conftest import CLIP_NAMES

PARENTS = [-1, 0, 1, 2, 3, 4, 5, 6, 6, 6, 3, 10, 11, 12, 13, 13, 3, 16, 17, 18, 19, 19, 0, 22, 23, 24,
           0, 26, 27, 28]  # MOTION_FORMAT.md


@pytest.fixture(scope="module")
def rest_joints(examples_dir):
    return np.load(examples_dir / "somaskel30_rest_joints.npy").astype(np.float64)


def _reference_fit(joints, rest):
    """Walk the tree from the root in float64: child = fitted parent + rest length x the input bone's direction."""
    fitted = np.array(joints, np.float64)
    for joint in range(1, 30):
        parent = PARENTS[joint]
        bone = joints[..., joint, :] - joints[..., parent, :]
        length = np.linalg.norm(rest[joint] - rest[parent])
        fitted[..., joint, :] = fitted[..., parent, :] + length * bone / np.linalg.norm(bone, axis=-1, keepdims=True)
    return fitted


def _stretched_pose(examples_dir, seed):
    joints = np.load(examples_dir / CLIP_NAMES[0] / "motion.npz")["posed_joints"][:40].astype(np.float64)
    return joints + np.random.default_rng(seed).normal(0.0, 0.01, joints.shape)  # bones off by about 1 cm


def test_matches_the_tree_walk_and_keeps_root_and_directions(examples_dir, rest_joints):
    joints = _stretched_pose(examples_dir, 0)
    fitted = np.asarray(kinematics.fit_bone_lengths(joints.astype(np.float32), rest_joints))
    np.testing.assert_allclose(fitted, _reference_fit(joints, rest_joints), atol=2e-6)
    np.testing.assert_allclose(skeleton.bone_lengths(fitted), np.broadcast_to(skeleton.bone_lengths(rest_joints),
                                                                             fitted.shape[:-2] + (29,)), atol=1e-6)
    np.testing.assert_array_equal(fitted[:, 0], joints[:, 0].astype(np.float32))
    old = joints[:, 1:] - joints[:, PARENTS[1:]]
    new = fitted[:, 1:] - fitted[:, PARENTS[1:]]
    cosine = np.sum(old * new, -1) / np.linalg.norm(old, axis=-1) / np.linalg.norm(new, axis=-1)
    assert np.min(cosine) > 1 - 1e-6


@pytest.mark.slow
def test_a_pose_on_the_skeleton_comes_back_unchanged(examples_dir, rest_joints):
    for name in CLIP_NAMES:
        joints = np.load(examples_dir / name / "motion.npz")["posed_joints"]
        fitted = np.asarray(kinematics.fit_bone_lengths(joints, rest_joints))
        assert np.abs(fitted - joints).max() < 1e-5, name


@pytest.mark.slow
def test_a_bone_of_zero_length_takes_the_rest_direction_with_finite_gradients(rest_joints):
    joints = rest_joints.copy()
    joints[24] = joints[23]  # LeftFoot onto LeftShin: the shin -> foot bone has no direction
    fitted = np.asarray(kinematics.fit_bone_lengths(joints, rest_joints))
    np.testing.assert_allclose(fitted[24] - fitted[23], rest_joints[24] - rest_joints[23], atol=1e-7)  # float32
    grad = jax.grad(lambda j: jnp.sum(kinematics.fit_bone_lengths(j, rest_joints) ** 2))(jnp.asarray(joints))
    assert np.isfinite(np.asarray(grad)).all()


@pytest.mark.slow
def test_the_decoded_body_is_on_the_skeleton(tiny_bundle):
    from t2mjax.runtime.engine import Engine

    engine = Engine.load(tiny_bundle["bundle"])
    spec = engine.spec(64)
    ids = jax.random.randint(jax.random.key(0), (2, 10), 0, spec.gpt.num_vq)
    lengths = jnp.array([10, 6], jnp.int32)
    body, frames = pipeline.decode_body(spec, engine.weights, ids, lengths)
    local = np.asarray(body[..., 5:95]).reshape(body.shape[:2] + (30, 3))
    np.testing.assert_allclose(skeleton.bone_lengths(local), np.broadcast_to(
        skeleton.bone_lengths(skeleton.rest_joints()), local.shape[:2] + (29,)), atol=1e-5)
    assert frames.tolist() == [40, 24]
