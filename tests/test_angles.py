"""The heading conventions (t2mjax.geometry.angles) against the definitions in SYSTEM.md and MOTION_FORMAT.md."""

import jax.numpy as jnp
import numpy as np
import pytest

from t2mjax.geometry import angles, motion, skeleton


def test_psi_is_atan2_of_dz_dx():
    directions = {(1.0, 0.0): 0.0, (0.0, 1.0): np.pi / 2, (-1.0, 0.0): np.pi, (0.0, -1.0): -np.pi / 2}
    for (dx, dz), psi in directions.items():
        np.testing.assert_allclose(angles.path_angle(dx, dz), psi, atol=1e-6)
        np.testing.assert_allclose(angles.path_direction(psi), [dx, dz], atol=1e-6)


def test_theta_and_psi_name_the_same_ground_direction():
    psi = jnp.linspace(-7.0, 7.0, 57)
    theta = angles.theta_from_psi(psi)
    np.testing.assert_allclose(angles.facing_direction(theta), angles.path_direction(psi), atol=1e-6)
    np.testing.assert_allclose(angles.psi_from_theta(theta), psi, atol=1e-6)
    # theta = 0 faces +Z (MOTION_FORMAT.md), which is psi = pi/2.
    np.testing.assert_allclose(angles.facing_direction(0.0), [0.0, 1.0], atol=1e-7)
    np.testing.assert_allclose(angles.theta_from_psi(np.pi / 2), 0.0, atol=1e-7)


def test_theta_convention_matches_the_hips_rule_and_yaw_matrix():
    # A body whose hips run along -X (right hip at -X: the rest pose) faces +Z, theta = 0; yawing it by a
    # turns it to theta = a and its facing direction to (sin a, cos a).
    joints = np.zeros((1, skeleton.NUM_JOINTS, 3), np.float32)
    joints[0, skeleton.LEFT_HIP] = [0.1, 0.9, 0.0]
    joints[0, skeleton.RIGHT_HIP] = [-0.1, 0.9, 0.0]
    np.testing.assert_allclose(motion.heading_from_joints(joints), [0.0], atol=1e-7)
    for a in (0.3, 2.0, -2.5):
        turned = jnp.einsum("ij,tkj->tki", motion.yaw_matrix(a), joints)
        np.testing.assert_allclose(motion.heading_from_joints(turned), [a], atol=1e-6)
        forward = jnp.einsum("ij,j->i", motion.yaw_matrix(a), jnp.array([0.0, 0.0, 1.0]))
        np.testing.assert_allclose(forward[jnp.array([0, 2])], angles.facing_direction(a), atol=1e-6)


def test_theta_target_faces_head_plus_delta_for_face_sign_minus_one():
    rng = np.random.default_rng(0)
    head, delta = rng.uniform(-6, 6, 100), rng.uniform(-3, 3, 100)
    target = angles.theta_target(head, delta)
    np.testing.assert_allclose(angles.facing_direction(target), angles.path_direction(head + delta), atol=1e-5)
    flipped = angles.theta_target(head, delta, face_sign=1.0)
    assert np.max(np.abs(angles.facing_direction(flipped) - angles.path_direction(head + delta))) > 0.5


def test_facing_delta_inverts_theta_target():
    rng = np.random.default_rng(1)
    theta, head = rng.uniform(-9, 9, 200), rng.uniform(-9, 9, 200)
    delta = angles.facing_delta(theta, head)
    assert np.all(np.abs(delta) <= np.pi)
    np.testing.assert_allclose(angles.angle_error(angles.theta_target(head, delta), theta), 0.0, atol=1e-5)


def test_wrap_and_unwrap():
    np.testing.assert_allclose(angles.wrap_angle(jnp.array([0.0, np.pi, -np.pi, 3 * np.pi / 2, 7.0])),
                               [0.0, -np.pi, -np.pi, -np.pi / 2, 7.0 - 2 * np.pi], atol=1e-6)
    spiral = jnp.linspace(0.0, 5 * np.pi, 40)
    np.testing.assert_allclose(angles.unwrap_angle(angles.wrap_angle(spiral)), spiral, atol=1e-5)
    np.testing.assert_allclose(angles.angle_error(0.1, 0.1 + 2 * np.pi), 0.0, atol=1e-6)


def test_travel_heading_integrates_a_circle_and_holds_when_still():
    # Two full turns anticlockwise in x-z (psi grows), a stop, then a straight line along +X.
    phase = np.linspace(0.0, 4 * np.pi, 161)[:-1]
    circle = np.stack([np.cos(phase), np.sin(phase)], -1)
    stop = np.repeat(circle[-1:], 10, axis=0)
    line = stop[-1] + np.outer(np.arange(1, 21) * 0.05, [1.0, 0.0])
    path = np.concatenate([circle, stop, line]).astype(np.float32)
    head = np.asarray(angles.travel_heading(path))
    turn = 168  # the last standing frame; the line starts at psi = 4 pi, a quarter turn back from the tangent
    assert np.all(np.abs(np.diff(head[:turn])) < 0.1), "unwrapped: no 2 pi jumps"
    # On the circle the travel direction is the tangent, psi = phase + pi/2 (+ half a step).
    step = phase[1] - phase[0]
    np.testing.assert_allclose(head[:159], phase[:159] + np.pi / 2 + step / 2, atol=1e-3)
    assert head[158] > 4 * np.pi - 0.2
    # Standing frames hold the last moving direction.
    np.testing.assert_allclose(head[159:turn + 1], head[158], atol=1e-6)
    np.testing.assert_allclose(head[turn + 1:], 4 * np.pi, atol=1e-5)


@pytest.mark.slow
def test_travel_heading_of_a_still_path_is_finite():
    head = angles.travel_heading(jnp.zeros((2, 6, 2)))
    np.testing.assert_array_equal(head, np.zeros((2, 6)))
    lead_in = jnp.concatenate([jnp.zeros((3, 2)), jnp.stack([jnp.zeros(4), jnp.arange(1.0, 5.0)], -1)])
    np.testing.assert_allclose(angles.travel_heading(lead_in), np.full(7, np.pi / 2), atol=1e-6)


def test_travel_heading_rejects_bad_shapes():
    with pytest.raises(ValueError, match="points"):
        angles.travel_heading(jnp.zeros((5, 3)))
    with pytest.raises(ValueError, match="T >= 2"):
        angles.travel_heading(jnp.zeros((1, 2)))
