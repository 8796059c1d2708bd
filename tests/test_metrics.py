import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from t2mjax.geometry import angles, constraints, metrics, motion, skeleton
from tests.conftest import EXAMPLES

FPS = 30.0
TOES = list(skeleton.TOE_JOINTS)


class jitted:
    """The metrics under jit: one compile per call shape instead of one per eager primitive (CI has 2 cores)."""

    def __getattr__(self, name):
        return jax.jit(getattr(metrics, name))


J = jitted()


def load_clip(name):
    data = np.load(EXAMPLES / name / "motion.npz")
    return data["posed_joints"], data["global_rot_mats"], data["foot_contacts"]


def standing_body(T):
    """Rest pose, feet on the floor, standing still for T frames: [T, J, 3]."""
    rest = np.load(EXAMPLES / "somaskel30_rest_joints.npy").astype(np.float64)
    rest = rest - [0.0, rest[:, 1].min(), 0.0]
    return np.repeat(rest[None], T, axis=0)


def slide(joints, velocity_xz):
    """Translate the whole body by velocity_xz (m/s) per second."""
    t = np.arange(joints.shape[0])[:, None, None] / FPS
    step = np.array([velocity_xz[0], 0.0, velocity_xz[1]])
    return joints + t * step


def yaw(joints, angle):
    """Rotate joints about +Y by `angle` with the MOTION_FORMAT.md matrix R_y."""
    c, s = np.cos(angle), np.sin(angle)
    rotation = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
    return joints @ rotation.T


# ------------------------------------------------------------------ feet


def test_planted_foot_skates_zero_with_finite_gradient():
    joints = jnp.asarray(standing_body(20), jnp.float32)
    contacts = jnp.ones((20, 4), jnp.float32)
    assert float(J.foot_skate(joints, contacts, FPS)) == 0.0
    gradient = jax.jit(jax.grad(lambda j: metrics.foot_skate(j, contacts, FPS)))(joints)
    assert np.all(np.isfinite(gradient)) and float(jnp.abs(gradient).max()) == 0.0


def test_sliding_feet_skate_at_the_slide_speed():
    joints = slide(standing_body(20), (0.3, 0.4))  # 0.5 m/s
    contacts = np.zeros((20, 4))
    contacts[5:12, [0, 3]] = 0.9  # predicted contact on two channels for 7 frames
    np.testing.assert_allclose(J.foot_skate(jnp.asarray(joints), jnp.asarray(contacts), FPS), 0.5,
                               atol=1e-5, rtol=0)
    assert float(J.foot_skate(jnp.asarray(joints), jnp.zeros((20, 4)), FPS)) == 0.0  # no contact: 0
    gradient = jax.jit(jax.grad(lambda j: metrics.foot_skate(j, jnp.asarray(contacts), FPS)))(jnp.asarray(joints))
    assert np.all(np.isfinite(gradient)) and float(jnp.abs(gradient).sum()) > 0


def toe_clip(step_lengths, toe_heights):
    """Zero body with both toes moving along x by step_lengths[t] per frame, at toe_heights[t]."""
    T = len(toe_heights)
    joints = np.zeros((T, skeleton.NUM_JOINTS, 3))
    joints[:, skeleton.PELVIS, 1] = 1.0
    x = np.concatenate([[0.0], np.cumsum(step_lengths)])
    joints[:, TOES, 0] = x[:, None]
    joints[:, TOES, 1] = np.asarray(toe_heights)[:, None]
    return jnp.asarray(joints)


def test_foot_skate_from_height_counts_only_low_toes():
    # Toes low for frames 0-5, high (and fast, 3 m/s) for frames 6-10.
    steps = [0.01] * 6 + [0.1] * 4
    heights = [0.02] * 6 + [0.3] * 5
    joints = toe_clip(steps, heights)
    # Forward differences: frames 0-4 move 0.01 m/frame (0.3 m/s); frame 5 also lifts the toe by 0.28 m.
    expected = (5 * 0.3 + FPS * np.hypot(0.01, 0.28)) / 6
    np.testing.assert_allclose(J.foot_skate_from_height(joints, FPS), expected, atol=1e-5, rtol=0)


def test_skate_ratio():
    # 10 steps on the floor except the one arriving at the lifted frame 10: 9 floor steps, of which
    # 4 are fast (0.3 m/s > 0.2) and 5 slow (0.03 m/s).
    steps = [0.01] * 4 + [0.001] * 5 + [0.01]
    heights = [0.0] * 10 + [0.2]
    np.testing.assert_allclose(J.skate_ratio(toe_clip(steps, heights), FPS), 4 / 9, atol=1e-6, rtol=0)


def test_contact_consistency_counts_flips_in_the_first_T_minus_1_frames():
    joints, _, _ = load_clip("01_single_text_prompt")
    joints = jnp.asarray(joints)
    labels = np.asarray(jax.jit(motion.contact_labels)(joints, FPS))
    T = labels.shape[0]
    assert float(J.contact_consistency(joints, jnp.asarray(labels), FPS)) == 1.0
    flipped = labels.copy()
    flipped[[3, 40, 77], [0, 1, 3]] = 1 - flipped[[3, 40, 77], [0, 1, 3]]
    flipped[T - 1] = 1 - flipped[T - 1]  # the last frame is not compared
    np.testing.assert_allclose(J.contact_consistency(joints, jnp.asarray(flipped), FPS),
                               1 - 3 / (4 * (T - 1)), atol=1e-6, rtol=0)


# ------------------------------------------------------------------ path following


def test_path_shifted_by_5cm_has_5cm_error():
    joints, _, _ = load_clip("05_root_path")
    frames = np.arange(0, len(joints), 7)
    targets = joints[frames, skeleton.PELVIS][:, [0, 2]] + [0.03, -0.04]
    cl = constraints.from_waypoints([(int(f), x, z) for f, (x, z) in zip(frames, targets)])
    waypoints, mask = cl.to_arrays(len(joints), max_waypoints=64)
    np.testing.assert_allclose(J.root_error_2d(jnp.asarray(joints), waypoints, mask), 0.05, atol=1e-6, rtol=0)
    assert float(J.root_accuracy(jnp.asarray(joints), waypoints, mask)) == 1.0
    assert float(J.root_accuracy(jnp.asarray(joints), waypoints, mask, radius=0.04)) == 0.0


def test_shared_waypoint_clip_scores_what_its_constraints_imply():
    joints, _, _ = load_clip("06_root_waypoints")
    raw = constraints.load_kimodo_constraints(EXAMPLES / "06_root_waypoints" / "constraints.json", T=len(joints))
    entry = json.loads((EXAMPLES / "06_root_waypoints" / "constraints.json").read_text())[0]
    frames, targets = np.array(entry["frame_indices"]), np.array(entry["smooth_root_2d"])
    expected = np.mean(np.hypot(joints[frames, 0, 0] - targets[:, 0], joints[frames, 0, 2] - targets[:, 1]))
    waypoints, mask = raw.root2d.to_arrays(len(joints), max_waypoints=8)
    measured = float(J.root_error_2d(jnp.asarray(joints), waypoints, mask))
    np.testing.assert_allclose(measured, expected, atol=1e-6, rtol=0)
    # Kimodo's targets live on its smoothed root; the pelvis sits ~4 cm from them on this clip.
    assert 0.03 < measured < 0.05


def test_root_error_summary():
    clip_errors = [np.array([0.01, 0.03]), np.array([0.2]), np.array([0.05, 0.05, 0.11])]
    summary = metrics.root_error_summary(clip_errors)
    means = [0.02, 0.2, 0.07]
    np.testing.assert_allclose(summary["root_error_m"], np.mean(means), atol=1e-6, rtol=0)
    np.testing.assert_allclose(summary["acc_10cm"], 4 / 6, atol=1e-6, rtol=0)
    np.testing.assert_allclose(summary["p95_m"], np.percentile(means, 95), atol=1e-6, rtol=0)
    with pytest.raises(ValueError, match="clip_errors"):
        metrics.root_error_summary([np.array([0.1]), np.array([])])


def test_waypoint_error_ignores_padding():
    T = 50
    path = np.stack([np.linspace(0, 2, T), np.zeros(T)], -1)
    cl = constraints.from_waypoints([(0, 0.0, 0.1), (49, 2.0, -0.3)])
    waypoints, mask = cl.to_arrays(T, max_waypoints=6)
    np.testing.assert_allclose(J.waypoint_error(jnp.asarray(path), waypoints, mask), 0.2, atol=1e-6, rtol=0)


# ------------------------------------------------------------------ heading


def test_known_rotation_gives_known_heading_error():
    joints, _, _ = load_clip("02_multi_text_prompt")
    angle = 0.3
    heading = jax.jit(motion.heading_from_joints)
    original = heading(jnp.asarray(joints))
    rotated = heading(jnp.asarray(yaw(joints, angle), jnp.float32))
    np.testing.assert_allclose(J.heading_error(rotated, original), np.degrees(angle), atol=1e-3, rtol=0)


def test_heading_error_wraps_across_pi():
    target = jnp.full((10,), np.pi - 0.05)
    predicted = jnp.full((10,), -np.pi + 0.05)  # 0.1 rad away through the seam, not 2 pi - 0.1
    np.testing.assert_allclose(J.heading_error(predicted, target), np.degrees(0.1), atol=1e-4, rtol=0)


def test_constant_turn_gives_known_jitter():
    rate = np.radians(1.5)  # degrees per frame
    heading = jnp.asarray(np.arange(400) * rate - np.pi)  # runs past +pi: the wrap must not count as a jump
    wrapped = angles.wrap_angle(heading)
    np.testing.assert_allclose(J.jitter(wrapped), 1.5, atol=1e-4, rtol=0)
    np.testing.assert_allclose(J.jitter(-wrapped), 1.5, atol=1e-4, rtol=0)


# ------------------------------------------------------------------ body


def test_liveliness_and_stuck():
    T = 12
    body = standing_body(T)
    walking_rigidly = slide(body, (1.2, 0.0))  # root-relative: nothing moves
    assert float(J.body_liveliness(jnp.asarray(walking_rigidly))) == pytest.approx(0.0, abs=1e-3)  # float32 noise
    assert bool(J.is_stuck(jnp.asarray(walking_rigidly)))
    for mm_per_frame, stuck in ((3.0, True), (6.0, False)):
        moving = body.copy()
        others = [j for j in range(skeleton.NUM_JOINTS) if j != skeleton.PELVIS]
        moving[:, others, 2] += np.arange(T)[:, None] * mm_per_frame / 1000
        np.testing.assert_allclose(J.body_liveliness(jnp.asarray(moving)), mm_per_frame, atol=1e-4, rtol=0)
        assert bool(J.is_stuck(jnp.asarray(moving))) is stuck


# ------------------------------------------------------------------ all at once, batched, jitted


def features_from_clip(joints, rotations, contacts):
    """A 369-d clip whose root is the raw pelvis (no smoother needed for metrics)."""
    joints = jnp.asarray(joints)
    pelvis = joints[:, skeleton.PELVIS]
    ground = pelvis * jnp.array([1.0, 0.0, 1.0])
    return motion.assemble(pelvis, motion.heading_from_joints(joints), joints - ground[:, None],
                           jnp.asarray(rotations), motion.joint_velocities(joints), jnp.asarray(contacts, jnp.float32))


@pytest.mark.slow
def test_clip_metrics_batched_and_jitted_match_single_calls():
    clips = [load_clip("06_root_waypoints"), load_clip("08_stylized_text")]
    T = 121
    features = jnp.stack([jax.jit(features_from_clip)(j[:T], r[:T], c[:T]) for j, r, c in clips])
    waypoints, mask = constraints.stack_arrays(
        [constraints.from_waypoints([(0, 0.0, 0.0), (90, -1.0, 1.5)]), constraints.from_waypoints([(10, 0.0, 0.5)])],
        T=T, max_waypoints=4)
    batched = jax.jit(metrics.clip_metrics)(features, waypoints, mask)

    @jax.jit
    def single(joints, contacts, clip_waypoints, clip_mask):
        return {
            "foot_skate_mps": metrics.foot_skate(joints, contacts),
            "skate_ratio": metrics.skate_ratio(joints),
            "contact_consistency": metrics.contact_consistency(joints, contacts),
            "liveliness_mm_per_frame": metrics.body_liveliness(joints),
            "root_error_m": metrics.root_error_2d(joints, clip_waypoints, clip_mask),
        }

    for index, (joints, _, contacts) in enumerate(clips):
        expected = single(jnp.asarray(joints[:T]), jnp.asarray(contacts[:T], jnp.float32), waypoints[index], mask[index])
        for key, value in expected.items():
            np.testing.assert_allclose(batched[key][index], value, atol=1e-5, rtol=1e-5, err_msg=key)
    with pytest.raises(ValueError, match="waypoints, mask"):
        metrics.clip_metrics(features, waypoints)
