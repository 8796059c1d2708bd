"""The benchmark's metrics on known answers: OmniControl's trajectory / location / average error, and the
length-masked (valid_len) foot, contact, heading and jitter metrics against numpy written from Kimodo's
definitions (kimodo/metrics/foot_skate.py: velocities over the length - 1 steps inside a clip)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from t2mjax.geometry import metrics, motion, skeleton
from t2mjax.evaluation import scoring

FPS = 30.0
FEET = list(skeleton.FOOT_JOINTS)
TOES = list(skeleton.TOE_JOINTS)


class jitted:
    def __getattr__(self, name):
        return jax.jit(getattr(metrics, name))


J = jitted()


def pelvis_track(offsets_cm, frames=10):
    """Joints [frames, J, 3] with the pelvis at x = offsets_cm[t] / 100 (z = 0): targets at the origin give
    error offsets_cm[t] at frame t."""
    joints = np.zeros((frames, skeleton.NUM_JOINTS, 3), np.float32)
    joints[:len(offsets_cm), skeleton.PELVIS, 0] = np.asarray(offsets_cm, np.float32) / 100.0
    return jnp.asarray(joints)


def test_trajectory_location_and_average_error_on_known_errors():
    # Two cases; errors at the constrained frames: case 0: 10, 30, 60 cm; case 1: 5, 15 cm (its third row padded,
    # with a 90 cm error that must not count).
    joints = jnp.stack([pelvis_track([10, 30, 60]), pelvis_track([5, 15, 90])])
    waypoints = jnp.asarray([[[0, 0, 0], [1, 0, 0], [2, 0, 0]]] * 2, jnp.float32)
    mask = jnp.asarray([[True, True, True], [True, True, False]])
    np.testing.assert_allclose(J.trajectory_error(joints, waypoints, mask, 0.5), [1.0, 0.0])
    np.testing.assert_allclose(J.trajectory_error(joints, waypoints, mask, 0.2), [1.0, 0.0])
    np.testing.assert_allclose(J.trajectory_error(joints, waypoints, mask, 0.1), [1.0, 1.0])
    np.testing.assert_allclose(J.location_error(joints, waypoints, mask, 0.5), [1 / 3, 0.0], atol=1e-6)
    np.testing.assert_allclose(J.location_error(joints, waypoints, mask, 0.2), [2 / 3, 0.0], atol=1e-6)
    np.testing.assert_allclose(J.average_error(joints, waypoints, mask), [1.0 / 3, 0.1], atol=1e-6)
    nothing = jnp.zeros_like(mask)
    assert float(jnp.sum(J.trajectory_error(joints, waypoints, nothing))) == 0.0
    assert float(jnp.sum(J.location_error(joints, waypoints, nothing))) == 0.0


def kimodo_reference(joints, contacts, length, fps=FPS):
    """numpy, from Kimodo's definitions: skate from contacts, skate ratio, contact consistency over a clip
    of `length` frames (the arrays may be longer: padding)."""
    joints = np.asarray(joints, np.float64)[:length]
    contacts = np.asarray(contacts)[:length] > 0.5
    feet = joints[:, FEET]
    foot_speed = np.linalg.norm(feet[1:] - feet[:-1], axis=-1) * fps  # [length - 1, 4]
    in_contact = contacts[:-1]
    skate = foot_speed[in_contact].mean() if in_contact.any() else 0.0
    toes = joints[:, TOES]
    toe_speed = np.linalg.norm(toes[1:] - toes[:-1], axis=-1) * fps
    on_floor = (toes[:-1, :, 1] < 0.05) & (toes[1:, :, 1] < 0.05)
    ratio = (toe_speed[on_floor] > 0.2).mean() if on_floor.any() else 0.0
    velocity = np.concatenate([foot_speed, foot_speed[-1:]], axis=0)
    heuristic = (velocity < 0.15) & (feet[..., 1] < 0.10)
    consistency = 1.0 - np.mean(heuristic[:-1] != contacts[:-1])
    return skate, ratio, consistency


def test_length_masked_foot_metrics_match_kimodo_definitions(examples_dir):
    data = np.load(examples_dir / "05_root_path" / "motion.npz")
    joints = data["posed_joints"][:80].astype(np.float32)
    rng = np.random.default_rng(0)
    contacts = (rng.random((80, 4)) < 0.5).astype(np.float32)
    # Slide the body after frame 50, so that padding frames (past each length) would change every figure.
    joints[50:] += np.arange(30)[:, None, None] * np.array([0.05, 0.0, 0.0], np.float32)
    lengths = np.array([50, 64, 80], np.int32)
    batch_joints = jnp.asarray(np.repeat(joints[None], 3, 0))
    batch_contacts = jnp.asarray(np.repeat(contacts[None], 3, 0))
    skate = J.foot_skate(batch_joints, batch_contacts, FPS, valid_len=jnp.asarray(lengths))
    ratio = J.skate_ratio(batch_joints, FPS, valid_len=jnp.asarray(lengths))
    consistency = J.contact_consistency(batch_joints, batch_contacts, FPS, valid_len=jnp.asarray(lengths))
    for row, length in enumerate(lengths):
        expected = kimodo_reference(joints, contacts, int(length))
        np.testing.assert_allclose([skate[row], ratio[row], consistency[row]], expected, atol=2e-5, rtol=2e-5)


def test_valid_len_equal_to_T_gives_the_unmasked_ratio_and_consistency(examples_dir):
    joints = jnp.asarray(np.load(examples_dir / "01_single_text_prompt" / "motion.npz")["posed_joints"][:40])
    contacts = jax.jit(motion.contact_labels)(joints, FPS)
    contacts = contacts.at[5:9, 1].set(1.0 - contacts[5:9, 1])
    T = jnp.int32(40)
    np.testing.assert_allclose(J.skate_ratio(joints, FPS, valid_len=T), J.skate_ratio(joints, FPS), atol=1e-6)
    np.testing.assert_allclose(J.contact_consistency(joints, contacts, FPS, valid_len=T),
                               J.contact_consistency(joints, contacts, FPS), atol=1e-6)
    assert float(J.contact_consistency(joints, contacts, FPS, valid_len=T)) < 1.0


def test_heading_error_and_jitter_count_only_the_valid_frames():
    # A heading turning by 2 degrees per frame for 10 frames, then spinning (padding) at 40 degrees per frame.
    degrees = np.concatenate([2.0 * np.arange(10), 18.0 + 40.0 * np.arange(1, 7)])
    heading = jnp.asarray(np.radians(degrees), jnp.float32)[None]
    np.testing.assert_allclose(J.jitter(heading, valid_len=jnp.asarray([10])), [2.0], atol=1e-4)
    target = jnp.zeros_like(heading)
    # Mean |heading| over frames 0-9 (0, 2, ..., 18 degrees): 9 degrees.
    np.testing.assert_allclose(J.heading_error(heading, target, valid_len=jnp.asarray([10])), [9.0], atol=1e-4)
    np.testing.assert_allclose(J.jitter(heading), [np.mean(np.abs(np.diff(degrees)))], atol=1e-3)


@pytest.mark.slow
def test_score_gives_every_reported_metric_per_case():
    frames = 12
    joints = np.zeros((2, frames, skeleton.NUM_JOINTS, 3), np.float32)
    joints[..., 1] = 0.5  # every joint above the contact height: contacts 0 are consistent
    joints[1, :, skeleton.PELVIS, 0] = 0.3  # case 1 stands 30 cm off its targets
    root = np.zeros((2, frames, 3), np.float32)
    local = joints - root[:, :, None] * np.array([1.0, 0.0, 1.0], np.float32)
    rotations = np.broadcast_to(np.eye(3, dtype=np.float32), (2, frames, skeleton.NUM_JOINTS, 3, 3))
    features = motion.assemble(jnp.asarray(root), jnp.zeros((2, frames)), jnp.asarray(local), jnp.asarray(rotations),
                               jnp.zeros((2, frames, skeleton.NUM_JOINTS, 3)), jnp.zeros((2, frames, 4)))
    waypoints = jnp.zeros((2, frames, 3)).at[:, 1, 0].set(5.0)
    mask = jnp.zeros((2, frames), bool).at[:, :2].set(True)
    valid = jnp.asarray([12, 6], jnp.int32)
    scores = jax.jit(scoring.score)(features, valid, jnp.asarray([12, 12], jnp.int32), waypoints, mask,
                                    jnp.zeros((2, frames)), jnp.zeros((2, frames, 2)))
    assert set(scores) == set(scoring.METRICS) | set(scoring.EXTRA) | {"errors_m"}
    np.testing.assert_allclose(scores["root_error_cm"], [0.0, 30.0], atol=1e-4)
    np.testing.assert_allclose(scores["acc_10cm"], [1.0, 0.0])
    np.testing.assert_allclose(scores["traj_fail_20cm"], [0.0, 1.0])
    np.testing.assert_allclose(scores["traj_fail_50cm"], [0.0, 0.0])
    np.testing.assert_allclose(scores["valid_fraction"], [1.0, 0.5])
    np.testing.assert_allclose(scores["contact_consistency"], [1.0, 1.0])
    np.testing.assert_allclose(scores["errors_m"][1, :2], [0.3, 0.3], atol=1e-6)
    np.testing.assert_array_equal(scores["constrained_frames"], [2, 2])
