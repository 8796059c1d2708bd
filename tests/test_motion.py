"""The 369-d features on the 8 shared clips: encode/decode, rot6d, contacts, heading, yaw, canonical frame,
stats and active dims, root modes."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from t2mjax.geometry import motion, skeleton, smoothing
from tests.conftest import CLIP_NAMES

encode = jax.jit(motion.encode_features)
features_to_joints = jax.jit(motion.features_to_joints)
rotate_then_decode = jax.jit(lambda f, a: motion.features_to_joints(motion.rotate_y(f, a)))
canonicalize = jax.jit(motion.canonicalize)
uncanonicalize = jax.jit(motion.uncanonicalize)
move = jax.jit(lambda f, angle, offset: motion.translate_xz(motion.rotate_y(f, angle), offset))
rotate_y = jax.jit(motion.rotate_y)
global_rotations = jax.jit(motion.global_rotations)
delta_round_trip = jax.jit(lambda f: (motion.from_absolute(f, "delta"), motion.to_absolute(motion.from_absolute(f, "delta"), "delta")))


@pytest.fixture(scope="module")
def clips(examples_dir):
    """name -> (posed_joints, global_rot_mats, stored foot_contacts, encoded features), each clip once."""
    loaded = {}
    for name in CLIP_NAMES:
        data = np.load(examples_dir / name / "motion.npz")
        joints, rotations = data["posed_joints"], data["global_rot_mats"]
        loaded[name] = (joints, rotations, data["foot_contacts"], np.asarray(encode(joints, rotations)))
    return loaded


@pytest.fixture(scope="module")
def all_frames(clips):
    """The 8 clips' frames back to back, for the per-frame checks (one compile instead of eight)."""
    joints, rotations, _, features = (np.concatenate(parts) for parts in zip(*clips.values()))
    return joints, rotations, features


@pytest.mark.slow
def test_all_eight_clips_present(clips):
    assert len(clips) == 8


@pytest.mark.slow
def test_decode_reproduces_posed_joints(clips):
    for name, (joints, _, _, features) in clips.items():
        assert features.shape == (joints.shape[0], motion.NUM_FEATURES) and features.dtype == np.float32
        decoded = np.asarray(features_to_joints(features))
        np.testing.assert_allclose(decoded, joints, atol=1e-5, rtol=0, err_msg=name)


def test_rot6d_round_trip(all_frames):
    _, rotations, features = all_frames
    round_trip = np.asarray(jax.jit(lambda r: motion.rot6d_to_matrix(motion.matrix_to_rot6d(r)))(rotations))
    np.testing.assert_allclose(round_trip, rotations, atol=1e-6, rtol=0)
    np.testing.assert_allclose(np.asarray(global_rotations(features)), rotations, atol=1e-6, rtol=0)


def test_recomputed_contacts_agree_with_stored_labels(clips):
    # The stored labels come from the generator, not from the rule, so agreement is high but not total.
    for name, (_, _, stored, features) in clips.items():
        agreement = np.mean(motion.contacts(features).astype(bool) == stored)
        assert agreement >= 0.90, (name, agreement)


def test_root_heading_velocities(clips):
    for name, (joints, _, _, features) in clips.items():
        pelvis = joints[:, skeleton.PELVIS]
        root = np.asarray(motion.root(features))
        distance = np.linalg.norm(root[:, (0, 2)] - pelvis[:, (0, 2)], axis=1)
        # Kimodo's final averaging pass lets the root leave the tube by half a pelvis step (docs/SMOOTHING.md).
        step = np.linalg.norm(np.diff(pelvis[:, (0, 2)], axis=0), axis=1)
        assert np.all(distance[:-2] <= smoothing.MARGIN + 1e-4 + 0.5 * step[:-1]), (name, distance.max())
        assert distance.mean() > 0.005  # the root really is smoothed, not the pelvis copied
        np.testing.assert_array_equal(root[:, 1], pelvis[:, 1])
        # Heading from the hips, written out from MOTION_FORMAT.md: theta = atan2(d_z, -d_x).
        across = joints[:, skeleton.RIGHT_HIP] - joints[:, skeleton.LEFT_HIP]
        theta = np.arctan2(across[:, 2], -across[:, 0])
        np.testing.assert_allclose(features[:, motion.HEADING], np.stack([np.cos(theta), np.sin(theta)], 1),
                                   atol=1e-6, rtol=0)
        velocity = np.concatenate([np.diff(joints, axis=0), np.diff(joints, axis=0)[-1:]]) * 30.0
        np.testing.assert_allclose(np.asarray(motion.velocities(features)), velocity, atol=1e-4, rtol=0)


def test_rest_pose_heading_is_zero(examples_dir):
    rest = np.load(examples_dir / "somaskel30_rest_joints.npy")
    # The raw file's hips differ by 0.25 mm in z over a 0.20 m hip width: atan(0.000246 / 0.2009) = 0.0012 rad.
    assert abs(float(motion.heading_from_joints(rest))) < 2e-3
    symmetric = rest.copy()
    hips_z = (rest[skeleton.LEFT_HIP, 2] + rest[skeleton.RIGHT_HIP, 2]) / 2
    symmetric[[skeleton.LEFT_HIP, skeleton.RIGHT_HIP], 2] = hips_z
    assert abs(float(motion.heading_from_joints(symmetric))) < 1e-6
    # Turning the symmetric rest pose by a turns its heading to a (the convention theta = 0 faces +Z).
    turned = symmetric @ np.asarray(motion.yaw_matrix(0.7)).T
    np.testing.assert_allclose(float(motion.heading_from_joints(turned)), 0.7, atol=1e-6)


@pytest.mark.parametrize("angle", [0.9, -2.6])
def test_rotate_y_rotates_the_decoded_joints(all_frames, angle):
    joints, rotations, features = all_frames
    yaw = np.array([[np.cos(angle), 0, np.sin(angle)], [0, 1, 0], [-np.sin(angle), 0, np.cos(angle)]])
    np.testing.assert_allclose(np.asarray(rotate_then_decode(features, angle)), joints @ yaw.T.astype(np.float32),
                               atol=2e-5, rtol=0)
    turned = rotate_y(features, angle)
    np.testing.assert_allclose(np.asarray(global_rotations(turned)), yaw @ rotations, atol=2e-6)
    np.testing.assert_allclose(np.asarray(motion.heading_angle(turned)),
                               np.angle(np.exp(1j * (np.asarray(motion.heading_angle(features)) + angle))),
                               atol=1e-5)
    np.testing.assert_array_equal(np.asarray(motion.contacts(turned)), motion.contacts(features))


def test_canonicalize(clips):
    joints, _, _, features = clips[CLIP_NAMES[5]]
    canon, yaw, offset = canonicalize(features)
    assert abs(float(motion.heading_angle(canon)[0])) < 1e-6
    np.testing.assert_allclose(np.asarray(motion.root(canon))[0, (0, 2)], 0.0, atol=1e-6)
    np.testing.assert_allclose(np.asarray(uncanonicalize(canon, yaw, offset)), features, atol=1e-5)
    # The canonical clip does not depend on where the clip started or which way it faced.
    moved = move(features, 1.3, jnp.array([3.0, -2.0]))
    np.testing.assert_allclose(np.asarray(canonicalize(moved)[0]), np.asarray(canon), atol=5e-5)
    # Batched: one yaw and offset per clip.
    batch = jnp.stack([features, moved])
    canon_batch, yaw_batch, offset_batch = canonicalize(batch)
    assert yaw_batch.shape == (2,) and offset_batch.shape == (2, 2)
    np.testing.assert_allclose(np.asarray(canon_batch[1]), np.asarray(canon), atol=5e-5)


def _active_dims(seed=0):
    return np.sort(np.random.default_rng(seed).permutation(motion.NUM_FEATURES)[:310])


def test_expand_and_reduce_active(clips):
    features = clips[CLIP_NAMES[0]][3]
    active = _active_dims()
    inactive = np.setdiff1d(np.arange(motion.NUM_FEATURES), active)
    const_fill = np.linspace(-1.0, 1.0, inactive.size).astype(np.float32)
    reduced = np.asarray(motion.reduce_active(features, active))
    assert reduced.shape == (features.shape[0], 310)
    np.testing.assert_array_equal(reduced, features[:, active])
    expanded = np.asarray(motion.expand_active(reduced, active, const_fill))
    np.testing.assert_array_equal(expanded[:, active], features[:, active])
    np.testing.assert_array_equal(expanded[:, inactive], np.broadcast_to(const_fill, (len(features), 59)))
    shuffled = np.random.default_rng(1).permutation(active)  # order of ActiveDims is respected
    np.testing.assert_array_equal(np.asarray(motion.reduce_active(features, shuffled)), features[:, shuffled])
    np.testing.assert_array_equal(
        np.asarray(motion.expand_active(motion.reduce_active(features, shuffled), shuffled, const_fill)), expanded)


def test_active_dims_validation():
    active = _active_dims()
    f310 = np.zeros((4, 310), np.float32)
    fill = np.zeros(59, np.float32)
    with pytest.raises(ValueError, match="unique"):
        motion.expand_active(f310, np.concatenate([active[:-1], active[:1]]), fill)
    with pytest.raises(ValueError, match=r"\[0, 368\]"):
        motion.expand_active(f310, np.concatenate([active[:-1], [369]]), fill)
    with pytest.raises(ValueError, match="const_fill"):
        motion.expand_active(f310, active, np.zeros(58, np.float32))
    with pytest.raises(ValueError, match="f310"):
        motion.expand_active(np.zeros((4, 300), np.float32), active, fill)
    with pytest.raises(ValueError, match="1-D"):
        motion.reduce_active(np.zeros((4, 369), np.float32), active.reshape(10, 31))
    with pytest.raises(ValueError, match="integers"):
        motion.reduce_active(np.zeros((4, 369), np.float32), active + 0.5)


def test_normalise_round_trip(clips):
    features = clips[CLIP_NAMES[1]][3]
    mean, std = features.mean(0), features.std(0) + 0.1
    normalised = motion.normalise(features, mean, std)
    np.testing.assert_allclose(np.asarray(normalised), (features - mean) / std, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(np.asarray(motion.denormalise(normalised, mean, std)), features, atol=1e-5)
    with pytest.raises(ValueError, match="std"):
        motion.normalise(features, mean, std[:310])


def test_root_modes_round_trip_and_definition(all_frames):
    # The 8 clips back to back read as one long clip: the conversion does not care.
    features = all_frames[2]
    delta, back = (np.asarray(x) for x in delta_round_trip(features))
    np.testing.assert_allclose(back, features, atol=1e-5, rtol=0)
    # The definition, written out: frame 0 absolute, then per-frame displacement and heading change.
    np.testing.assert_allclose(delta[0], features[0], atol=1e-6, rtol=0)
    np.testing.assert_allclose(delta[1:, (0, 2)], np.diff(features[:, (0, 2)], axis=0), atol=1e-6)
    np.testing.assert_array_equal(delta[:, 1], features[:, 1])
    np.testing.assert_array_equal(delta[:, 5:], features[:, 5:])
    theta = np.arctan2(features[:, 4], features[:, 3])
    turn = np.angle(np.exp(1j * np.diff(theta)))
    np.testing.assert_allclose(delta[1:, 3:5], np.stack([np.cos(turn), np.sin(turn)], 1), atol=1e-6)
    assert motion.from_absolute(features, "absolute") is features
    assert motion.to_absolute(features, motion.RootMode.ABSOLUTE) is features
    with pytest.raises(ValueError):
        motion.to_absolute(features, "relative")


def test_detect_root_mode(clips):
    absolute = np.concatenate([f for *_, f in clips.values()])
    # Per-frame root displacements of each clip (dims 0 and 2 are all detect_root_mode reads).
    delta = np.concatenate([np.diff(f, axis=0) for *_, f in clips.values()])
    # The shared clips span metres like a dataset does (root x/z std ~1 m) and step centimetres per frame.
    mode, reason = motion.detect_root_mode(absolute.std(0))
    assert mode is motion.RootMode.ABSOLUTE and "absolute" in reason
    mode, reason = motion.detect_root_mode(delta.std(0))
    assert mode is motion.RootMode.DELTA and "delta" in reason
    active = np.concatenate([[2, 0], np.random.default_rng(3).permutation(np.arange(3, 369))[:308]])
    mode, _ = motion.detect_root_mode(delta.std(0)[active], active_dims=active)
    assert mode is motion.RootMode.DELTA
    with pytest.raises(ValueError, match="active_dims"):
        motion.detect_root_mode(delta.std(0)[:310])
    without_root = np.setdiff1d(np.arange(369), [0])[:310]
    with pytest.raises(ValueError, match="dim 0"):
        motion.detect_root_mode(delta.std(0)[without_root], active_dims=without_root)
    mixed = absolute.std(0).copy()
    mixed[2] = 0.01
    with pytest.raises(ValueError, match="disagree"):
        motion.detect_root_mode(mixed)


@pytest.mark.slow
def test_encode_errors_batching_and_jit_equals_eager(clips, monkeypatch):
    joints, rotations, _, _ = clips[CLIP_NAMES[7]]
    with pytest.raises(ValueError, match="posed_joints"):
        motion.encode_features(joints[:, :29], rotations)
    with pytest.raises(ValueError, match="global_rot_mats"):
        motion.encode_features(joints, rotations[:-1])
    # Eager ADMM is one dispatch per op, so compare jit and eager with a short smoother run; a fresh jit
    # wrapper so that the traced iteration count is the patched one.
    monkeypatch.setattr(smoothing, "ADMM_ITERATIONS", 20)
    short_encode = jax.jit(lambda j, r: motion.encode_features(j, r))
    pair_joints, pair_rotations = np.stack([joints[:6], joints[6:12]]), np.stack([rotations[:6], rotations[6:12]])
    batched = np.asarray(short_encode(pair_joints, pair_rotations))
    single = np.asarray(short_encode(joints[6:12], rotations[6:12]))
    np.testing.assert_allclose(batched[1], single, atol=1e-5, rtol=0)
    with jax.disable_jit():
        eager = np.asarray(motion.encode_features(joints[6:12], rotations[6:12]))
    np.testing.assert_allclose(single, eager, atol=1e-5, rtol=0)
