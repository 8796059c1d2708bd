"""Two-bone leg IK (t2mjax.geometry.leg_ik) checked against its geometric definition on random legs."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from t2mjax.geometry import leg_ik

LEFT = np.array([1.0, 0.0, 0.0])  # the bend hint: the character's left, knees bend forward (+Z)
LEGS = 64


def random_legs(seed, bend=(0.05, 1.2)):
    """(hip, knee, ankle) [LEGS, 3] float64: thigh ~0.42 m, shin ~0.40 m, knee bent forward by `bend` rad."""
    rng = np.random.default_rng(seed)
    hip = rng.normal(size=(LEGS, 3)) * [2.0, 0.05, 2.0] + [0.0, 0.9, 0.0]
    thigh_length = rng.uniform(0.38, 0.46, LEGS)[:, None]
    shin_length = rng.uniform(0.36, 0.44, LEGS)[:, None]
    swing = rng.uniform(-0.6, 0.6, LEGS)
    knee_angle = rng.uniform(*bend, LEGS)
    thigh_dir = np.stack([0.1 * rng.normal(size=LEGS), -np.cos(swing), np.sin(swing)], -1)
    thigh_dir /= np.linalg.norm(thigh_dir, axis=-1, keepdims=True)
    shin_angle = swing - knee_angle
    shin_dir = np.stack([0.1 * rng.normal(size=LEGS), -np.cos(shin_angle), np.sin(shin_angle)], -1)
    shin_dir /= np.linalg.norm(shin_dir, axis=-1, keepdims=True)
    knee = hip + thigh_length * thigh_dir
    return hip, knee, knee + shin_length * shin_dir


def solve(hip, knee, ankle, target):
    with jax.enable_x64(True):
        thigh, shin, shortfall = jax.jit(leg_ik.two_bone)(*(jnp.asarray(x) for x in (hip, knee, ankle, target)),
                                                         jnp.asarray(np.broadcast_to(LEFT, hip.shape)))
        thigh, shin, shortfall = np.asarray(thigh), np.asarray(shin), np.asarray(shortfall)
    new_knee = hip + np.einsum("nij,nj->ni", thigh, knee - hip)
    new_ankle = new_knee + np.einsum("nij,nj->ni", shin, ankle - knee)
    return thigh, shin, shortfall, new_knee, new_ankle


def assert_rotations(matrices):
    identity = np.broadcast_to(np.eye(3), matrices.shape)
    np.testing.assert_allclose(np.einsum("nji,njk->nik", matrices, matrices), identity, atol=1e-9)
    np.testing.assert_allclose(np.linalg.det(matrices), 1.0, atol=1e-9)


def test_reachable_targets_are_reached_with_the_knee_on_its_hinge():
    hip, knee, ankle = random_legs(0)
    rng = np.random.default_rng(1)
    target = ankle + rng.normal(size=ankle.shape) * 0.06
    thigh, shin, shortfall, new_knee, new_ankle = solve(hip, knee, ankle, target)
    reach = np.linalg.norm(knee - hip, axis=-1) + np.linalg.norm(ankle - knee, axis=-1) - leg_ik.REACH_MARGIN
    inside = np.linalg.norm(target - hip, axis=-1) < reach
    assert inside.sum() > LEGS // 2
    np.testing.assert_allclose(new_ankle[inside], target[inside], atol=1e-9)
    np.testing.assert_array_equal(shortfall[inside], 0.0)
    assert_rotations(thigh)
    assert_rotations(shin)
    # Both bones turn the old bend-plane normal onto the same new one: the knee's local change is a hinge turn
    # (up to the bend hint's tilt, BEND_HINT_WEIGHT / |thigh x (ankle - hip)| < 1e-4 rad for these bends).
    normal = np.cross(knee - hip, ankle - hip)
    normal /= np.linalg.norm(normal, axis=-1, keepdims=True)
    np.testing.assert_allclose(np.einsum("nij,nj->ni", thigh, normal), np.einsum("nij,nj->ni", shin, normal),
                               atol=1e-4)
    # The knee stays on the same side of the hip-ankle line (it still bends forward, not backwards).
    new_normal = np.cross(new_knee - hip, new_ankle - hip)
    assert np.all(np.sum(new_normal * np.einsum("nij,nj->ni", thigh, normal), axis=-1) > 0)


def test_target_at_the_ankle_is_the_identity():
    hip, knee, ankle = random_legs(2)
    thigh, shin, shortfall, new_knee, new_ankle = solve(hip, knee, ankle, ankle)
    # Exact but for the bend hint's tilt, which moves the knee by about BEND_HINT_WEIGHT / |ankle - hip| (~1 um).
    np.testing.assert_allclose(thigh, np.broadcast_to(np.eye(3), thigh.shape), atol=1e-5)
    np.testing.assert_allclose(shin, np.broadcast_to(np.eye(3), shin.shape), atol=1e-5)
    np.testing.assert_allclose(new_knee, knee, atol=3e-6)
    np.testing.assert_allclose(new_ankle, ankle, atol=1e-9)
    np.testing.assert_array_equal(shortfall, 0.0)


def test_unreachable_target_stretches_towards_it_and_reports_the_shortfall():
    hip, knee, ankle = random_legs(3)
    direction = np.array([0.3, -1.0, 0.2]) / np.linalg.norm([0.3, -1.0, 0.2])
    target = hip + 1.5 * direction
    _, _, shortfall, _, new_ankle = solve(hip, knee, ankle, target)
    reach = np.maximum(np.linalg.norm(knee - hip, axis=-1) + np.linalg.norm(ankle - knee, axis=-1)
                       - leg_ik.REACH_MARGIN, np.linalg.norm(ankle - hip, axis=-1))
    np.testing.assert_allclose(new_ankle, hip + reach[:, None] * direction, atol=1e-9)
    np.testing.assert_allclose(shortfall, 1.5 - reach, atol=1e-9)


@pytest.mark.slow
def test_straight_leg_bends_forward_and_has_finite_gradients():
    hip = np.zeros((1, 3)) + [0.0, 0.9, 0.0]
    knee, ankle = hip - [0.0, 0.42, 0.0], hip - [0.0, 0.82, 0.0]
    target = ankle + [0.0, 0.10, 0.0]  # nearer the hip: the knee must bend
    _, _, _, new_knee, new_ankle = solve(hip, knee, ankle, target)
    np.testing.assert_allclose(new_ankle, target, atol=1e-9)
    assert new_knee[0, 2] > 0.05  # forward, as the bend hint (the character's left) says
    loss = lambda *args: jnp.sum(leg_ik.two_bone(*args, jnp.asarray(LEFT, jnp.float32))[0] ** 2)
    for case in ((hip, knee, ankle, ankle), (hip, knee, ankle, hip)):  # straight and held; target at the hip
        grads = jax.grad(loss, argnums=(0, 1, 2, 3))(*(jnp.asarray(x, jnp.float32) for x in case))
        assert all(bool(jnp.all(jnp.isfinite(g))) for g in grads)


def test_aim_rotation_turns_one_direction_onto_another():
    rng = np.random.default_rng(4)
    u, v = rng.normal(size=(LEGS, 3)), rng.normal(size=(LEGS, 3))
    v[0] = 2.5 * u[0]  # already aligned: the identity
    with jax.enable_x64(True):
        rotation = np.asarray(leg_ik.aim_rotation(jnp.asarray(u), jnp.asarray(v)))
    assert_rotations(rotation)
    turned = np.einsum("nij,nj->ni", rotation, u / np.linalg.norm(u, axis=-1, keepdims=True))
    np.testing.assert_allclose(turned, v / np.linalg.norm(v, axis=-1, keepdims=True), atol=1e-9)
    np.testing.assert_allclose(rotation[0], np.eye(3), atol=1e-12)


def test_drop_to_reach_lowers_the_hip_exactly_enough():
    hip, knee, ankle = random_legs(5)
    rng = np.random.default_rng(6)
    reach = np.linalg.norm(knee - hip, axis=-1) + np.linalg.norm(ankle - knee, axis=-1) - leg_ik.REACH_MARGIN
    # Targets 0-4 cm beyond reach, almost below the hip: a drop can reach them.
    direction = np.stack([0.2 * rng.normal(size=LEGS), -np.ones(LEGS), 0.2 * rng.normal(size=LEGS)], -1)
    direction /= np.linalg.norm(direction, axis=-1, keepdims=True)
    target = hip + (reach + rng.uniform(-0.04, 0.04, LEGS))[:, None] * direction
    with jax.enable_x64(True):
        drop = np.asarray(leg_ik.drop_to_reach(jnp.asarray(hip), jnp.asarray(target), jnp.asarray(reach)))
    beyond = np.linalg.norm(target - hip, axis=-1) > reach
    assert 0 < beyond.sum() < LEGS
    np.testing.assert_array_equal(drop[~beyond], 0.0)
    lowered = hip - drop[:, None] * [0.0, 1.0, 0.0]
    np.testing.assert_allclose(np.linalg.norm(target - lowered, axis=-1)[beyond], reach[beyond], atol=1e-9)
    assert np.all(drop[beyond] > 0)
