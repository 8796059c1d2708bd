"""A-warp and recompose (t2mjax.warp) on the shared clips, against SYSTEM.md's definition and a numpy oracle."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads

from t2mjax.geometry import angles, metrics, motion
from t2mjax import warp
from tests.reference.recompose_np import recompose_reference

WALKING = "02_multi_text_prompt"  # walks forward casually: about 5 m in its first 121 frames
DANCE = "06_root_waypoints"  # hip hop while moving around: facing - travel spans -45..113 degrees
STANDING = "04_ee_constraint"  # picks up an object: 99 % of its frames move less than 5 mm
ZOMBIE = "08_stylized_text"  # a slow uneven walk, 121 frames
# Every clip is cut to its first CLIP_FRAMES frames (the shortest clip's length) before encoding, and most
# paths have PATH_FRAMES frames, so that the smoother and the recompose compile for few shapes (2 shared cores).
CLIP_FRAMES = 121
PATH_FRAMES = 100

recompose = jax.jit(warp.recompose)


@functools.lru_cache(maxsize=None)
def _features(name):
    from tests.conftest import EXAMPLES
    data = np.load(EXAMPLES / name / "motion.npz")
    joints, rotations = data["posed_joints"][:CLIP_FRAMES], data["global_rot_mats"][:CLIP_FRAMES]
    return np.asarray(motion.encode_features(joints, rotations))


@pytest.fixture(scope="module")
def clips(examples_dir):
    return _features


def own_controls(features):
    """The clip's own root path and a (head, delta) pair that the recompose maps back to its own heading:
    head = integrated travel angle of the path (held while still), delta = facing - travel, wrapped."""
    path = motion.root(features)[..., (0, 2)]
    head = angles.travel_heading(path)
    delta = angles.facing_delta(motion.heading_angle(features), head)
    return path, head, delta


def scaled_about_start(path, factor):
    return path[..., :1, :] + factor * (path - path[..., :1, :])


def curvy_path(frames, length, seed=0):
    """A smooth meander of about `length` metres from (0.3, -0.2)."""
    t = np.linspace(0.0, 1.0, frames)
    rng = np.random.default_rng(seed)
    phase = rng.uniform(0, 2 * np.pi)
    path = np.stack([0.25 * length * np.sin(3 * t + phase), length * t], -1) + [0.3, -0.2]
    return path.astype(np.float32)


def smooth_angles(frames, scale, seed):
    t = np.linspace(0.0, 1.0, frames)
    coefficients = np.random.default_rng(seed).normal(size=3) * scale
    return (coefficients[0] + coefficients[1] * np.sin(2 * t) + coefficients[2] * t * t).astype(np.float32)


def assert_features_close(actual, expected, atol=1e-5):
    """Positions, heading and rotations to `atol`; velocities (30 x position differences) to 100 x `atol`."""
    np.testing.assert_allclose(actual[..., :motion.VELOCITIES.start], expected[..., :motion.VELOCITIES.start],
                               atol=atol, rtol=0)
    np.testing.assert_allclose(motion.velocities(actual), motion.velocities(expected), atol=100 * atol, rtol=0)
    np.testing.assert_array_equal(motion.contacts(actual), motion.contacts(expected))


# ---------------------------------------------------------------- arc length and A-warp


@pytest.mark.slow
def test_arc_length_sums_steps_plus_time_term():
    points = jnp.array([[0.0, 0.0], [3.0, 4.0], [3.0, 4.0], [6.0, 8.0]])
    s = warp.arc_length(points, eps_time=0.01)
    np.testing.assert_allclose(s, [0.0, 5.01, 5.02, 10.03], atol=1e-5)
    still = warp.arc_length(jnp.ones((2, 5, 2)))
    np.testing.assert_allclose(still, np.broadcast_to(warp.EPS_TIME * np.arange(5), (2, 5)), atol=1e-9)
    assert np.all(np.diff(np.asarray(still)) > 0)


@pytest.mark.slow
def test_arc_length_gradient_is_finite_and_zero_at_zero_length_steps():
    grad = jax.grad(lambda p: jnp.sum(warp.arc_length(p)))(jnp.zeros((6, 2)))
    np.testing.assert_array_equal(grad, np.zeros((6, 2)))
    moving = jnp.array([[0.0, 0.0], [0.0, 1.0], [0.0, 1.0]])
    grad = jax.grad(lambda p: warp.arc_length(p)[-1])(moving)
    np.testing.assert_allclose(grad, [[0.0, -1.0], [0.0, 1.0], [0.0, 0.0]], atol=1e-5)


@pytest.mark.slow
def test_a_warp_inverts_piecewise_linearly_and_clamps():
    s_body = jnp.array([0.0, 1.0, 3.0, 6.0])
    s_ctrl = jnp.array([0.0, 0.5, 2.0, 4.5, 6.0, 7.0])
    np.testing.assert_allclose(warp.a_warp(s_body, s_ctrl), [0.0, 0.5, 1.5, 2.5, 3.0, 3.0], atol=1e-6)
    slopes = jax.jit(jax.vmap(jax.grad(lambda q: warp.a_warp(s_body, q)[0])))(s_ctrl[:, None])[:, 0]
    np.testing.assert_allclose(slopes[1:4], [1.0, 1 / 2, 1 / 3], atol=1e-6)
    assert slopes[-1] == 0.0  # beyond the body's travel: clamped
    # On the knots themselves the inverse is exact: a body against its own distances comes back at tau = t.
    s_real = warp.arc_length(curvy_path(50, 3.0))
    np.testing.assert_array_equal(warp.a_warp(s_real, s_real), np.arange(50, dtype=np.float32))


def test_a_warp_gradient_flows_to_both_arc_lengths():
    s_body = jnp.array([0.0, 1.0, 3.0, 6.0])
    d_body = jax.grad(lambda s: warp.a_warp(s, jnp.array([2.0]))[0])(s_body)
    # tau = 1 + (q - s1) / (s2 - s1): d/ds1 = -(s2 - q)/(s2 - s1)^2, d/ds2 = -(q - s1)/(s2 - s1)^2.
    np.testing.assert_allclose(d_body, [0.0, -0.25, -0.25, 0.0], atol=1e-6)


# ---------------------------------------------------------------- resample


@pytest.mark.slow
def test_resample_on_frames_and_between_them(clips):
    features = jnp.asarray(clips(ZOMBIE))
    resample = jax.jit(warp.resample)
    on_frames = resample(features, jnp.arange(features.shape[0], dtype=jnp.float32))
    np.testing.assert_allclose(on_frames, features, atol=2e-6)
    half = resample(features, jnp.array([10.5]))[0]
    np.testing.assert_allclose(motion.root(half), (features[10, :3] + features[11, :3]) / 2, atol=1e-6)
    np.testing.assert_allclose(jnp.linalg.norm(half[motion.HEADING]), 1.0, atol=1e-6)
    rotations = motion.global_rotations(half)
    np.testing.assert_allclose(jnp.einsum("jki,jkl->jil", rotations, rotations),
                               np.broadcast_to(np.eye(3), rotations.shape), atol=1e-5)


def test_resample_thresholds_contacts_after_interpolation():
    features = np.zeros((2, motion.NUM_FEATURES), np.float32)
    features[:, motion.HEADING] = [1.0, 0.0]
    features[:, motion.ROT6D] = np.tile([1.0, 0, 0, 0, 1.0, 0], motion.J)
    features[1, motion.CONTACTS] = [1.0, 1.0, 0.0, 1.0]
    resample = jax.jit(warp.resample)
    out = resample(jnp.asarray(features), jnp.array([0.3, 0.7, 1.0]))
    np.testing.assert_array_equal(motion.contacts(out), [[0, 0, 0, 0], [1, 1, 0, 1], [1, 1, 0, 1]])
    # Opposite headings averaged have no direction: a finite unit heading, not NaN.
    features[1, motion.HEADING] = [-1.0, 0.0]
    out = resample(jnp.asarray(features), jnp.array([0.5]))
    np.testing.assert_allclose(jnp.linalg.norm(out[0, motion.HEADING]), 1.0, atol=1e-6)


# ---------------------------------------------------------------- recompose: the definition


@pytest.mark.slow
@pytest.mark.parametrize("name", [WALKING, DANCE, STANDING, ZOMBIE])
def test_identity_on_own_path_and_heading(clips, name):
    features = jnp.asarray(clips(name))
    path, head, delta = own_controls(features)
    out, valid_len = recompose(features, path, head, delta)
    assert int(valid_len) == features.shape[0]
    joint_error = jnp.abs(motion.features_to_joints(out) - motion.features_to_joints(features))
    assert float(jnp.max(joint_error)) < 1e-4
    np.testing.assert_allclose(out[:, :motion.VELOCITIES.start], features[:, :motion.VELOCITIES.start], atol=2e-5)
    np.testing.assert_allclose(motion.velocities(out), motion.velocities(features), atol=2e-3)  # 30 x 1e-5 m
    np.testing.assert_array_equal(motion.contacts(out), motion.contacts(features))


@pytest.mark.slow
def test_face_sign_is_the_convention(clips):
    # The dance turns away from its travel by up to 113 degrees: only face_sign = -1 brings it back.
    features = jnp.asarray(clips(DANCE))
    path, head, delta = own_controls(features)
    out, _ = recompose(features, path, head, delta, 1.0)
    theta = motion.heading_angle(features)
    assert float(jnp.max(angles.angle_error(motion.heading_angle(out), theta))) > 1.0
    # face_sign = +1 turns the body by 2 delta past its own heading.
    assert float(jnp.max(angles.angle_error(motion.heading_angle(out), theta + 2 * delta))) < 1e-4


@pytest.mark.slow
def test_root_on_path_and_heading_on_target(clips):
    features = jnp.asarray(clips(WALKING))
    frames = PATH_FRAMES
    path = jnp.asarray(curvy_path(frames, 6.5))  # longer than the body's 5 m: the tail is invalid
    head = jnp.asarray(smooth_angles(frames, 2.0, seed=1))
    delta = jnp.asarray(smooth_angles(frames, 1.0, seed=2))
    out, valid_len = recompose(features, path, head, delta)
    valid_len = int(valid_len)
    assert 50 < valid_len < frames
    np.testing.assert_array_equal(motion.root(out)[:valid_len][:, (0, 2)], path[:valid_len])
    target = angles.theta_target(head, delta)
    assert float(jnp.max(angles.angle_error(motion.heading_angle(out)[:valid_len], target[:valid_len]))) < 1e-4
    # The joints turn with the stored heading (hips rule of MOTION_FORMAT.md).
    hips_heading = motion.heading_from_joints(motion.features_to_joints(out))
    assert float(jnp.max(angles.angle_error(hips_heading[:valid_len], target[:valid_len]))) < 1e-4
    # Invalid frames hold the last valid one.
    np.testing.assert_array_equal(out[valid_len:], jnp.broadcast_to(out[valid_len - 1], out[valid_len:].shape))
    # The valid part is self-consistent: velocities are the joints' forward differences.
    joints = motion.features_to_joints(out[:valid_len])
    np.testing.assert_allclose(motion.velocities(out[:valid_len]), motion.joint_velocities(joints), atol=1e-4)


@pytest.mark.slow
def test_standing_body_on_a_moving_path_runs_out_of_travel(clips):
    features = jnp.asarray(clips(STANDING))
    path = jnp.asarray(curvy_path(PATH_FRAMES, 3.0))
    out, valid_len = recompose(features, path, jnp.zeros(PATH_FRAMES), jnp.zeros(PATH_FRAMES))
    total = warp.arc_length(motion.root(features)[:, (0, 2)])[-1]
    s_ctrl = warp.arc_length(path)
    assert int(valid_len) == int(jnp.sum(s_ctrl <= total)) and 1 <= int(valid_len) < PATH_FRAMES
    assert bool(jnp.all(jnp.isfinite(out)))


@pytest.mark.slow
def test_yaw_and_translation_equivariance(clips):
    features = jnp.asarray(clips(ZOMBIE))
    frames = PATH_FRAMES
    path = jnp.asarray(curvy_path(frames, 4.0, seed=3))
    head = jnp.asarray(smooth_angles(frames, 2.0, seed=4))
    delta = jnp.asarray(smooth_angles(frames, 1.0, seed=5))
    out, valid_len = recompose(features, path, head, delta)
    a = 0.9
    rotation_xz = jnp.array([[jnp.cos(a), jnp.sin(a)], [-jnp.sin(a), jnp.cos(a)]])  # R_y(a) on (x, z)
    turned, turned_len = recompose(features, path @ rotation_xz.T, head - a, delta)  # psi turns by -a
    assert int(turned_len) == int(valid_len)
    np.testing.assert_allclose(turned, motion.rotate_y(out, a), atol=2e-4)
    offset = jnp.array([-3.0, 5.5])
    shifted, shifted_len = recompose(features, path + offset, head, delta)
    assert int(shifted_len) == int(valid_len)
    np.testing.assert_allclose(shifted, motion.translate_xz(out, offset), atol=2e-4)
    # The body's own placement does not matter either: only its shape and travel do.
    moved_body = motion.translate_xz(motion.rotate_y(features, -1.3), jnp.array([2.0, 1.0]))
    np.testing.assert_allclose(recompose(moved_body, path, head, delta)[0], out, atol=2e-4)


# ---------------------------------------------------------------- parity, batching, jit


def _reference_case(clips, frames, length, seed):
    features = clips(WALKING)
    path = curvy_path(frames, length, seed)
    head = smooth_angles(frames, 2.0, seed + 10)
    delta = smooth_angles(frames, 1.0, seed + 20)
    return features, path, head, delta


@pytest.mark.slow
def test_matches_numpy_reference_batched(clips):
    # Two cases in one batch: one inside the body's travel, one past it (held tail).
    frames = PATH_FRAMES
    cases = [_reference_case(clips, frames, 3.0, 0), _reference_case(clips, frames, 6.5, 1)]
    stacked = [jnp.asarray(np.stack(parts)) for parts in zip(*cases)]
    out, valid_len = recompose(*stacked)
    for index, case in enumerate(cases):
        expected, expected_len = recompose_reference(*case)
        assert int(valid_len[index]) == expected_len
        np.testing.assert_allclose(out[index, :, :motion.VELOCITIES.start], expected[:, :motion.VELOCITIES.start],
                                   atol=5e-5, rtol=0)
        np.testing.assert_allclose(motion.velocities(out[index]).reshape(frames, -1),
                                   expected[:, motion.VELOCITIES], atol=2e-3, rtol=0)
        np.testing.assert_array_equal(motion.contacts(out[index]), expected[:, motion.CONTACTS])
    assert int(valid_len[0]) == frames and int(valid_len[1]) < frames


@pytest.mark.slow
def test_one_body_broadcasts_over_many_paths(clips):
    features = jnp.asarray(clips(ZOMBIE))
    frames = PATH_FRAMES
    paths = jnp.stack([jnp.asarray(curvy_path(frames, 2.0 + seed, seed)) for seed in range(3)])
    head, delta = jnp.zeros((3, frames)), jnp.full((frames,), 0.4)
    out, valid_len = recompose(features, paths, head, delta)
    assert out.shape == (3, frames, motion.NUM_FEATURES) and valid_len.shape == (3,)
    for index in range(3):
        single, single_len = recompose(features, paths[index], head[index], delta)
        assert_features_close(out[index], single)
        assert int(single_len) == int(valid_len[index])


@pytest.mark.slow
def test_jit_matches_eager(clips):
    features, path, head, delta = (jnp.asarray(x) for x in _reference_case(clips, PATH_FRAMES, 6.5, 2))
    jitted, jitted_len = recompose(features, path, head, delta)
    with jax.disable_jit():
        eager, eager_len = warp.recompose(features, path, head, delta)
    assert int(jitted_len) == int(eager_len) < PATH_FRAMES
    assert_features_close(jitted, eager)


def test_bad_inputs_name_the_field():
    body = jnp.zeros((10, motion.NUM_FEATURES))
    path = jnp.zeros((8, 2))
    with pytest.raises(ValueError, match="body369"):
        warp.recompose(jnp.zeros((10, 368)), path, jnp.zeros(8), jnp.zeros(8))
    with pytest.raises(ValueError, match="P"):
        warp.recompose(body, jnp.zeros((8, 3)), jnp.zeros(8), jnp.zeros(8))
    with pytest.raises(ValueError, match="head"):
        warp.recompose(body, path, jnp.zeros(7), jnp.zeros(8))
    with pytest.raises(ValueError, match="delta"):
        warp.recompose(body, path, jnp.zeros(8), jnp.zeros((8, 1)))
    with pytest.raises(ValueError, match="at least 2 frames"):
        warp.recompose(body[:1], path, jnp.zeros(8), jnp.zeros(8))
    with pytest.raises(ValueError, match="eps_time"):
        warp.arc_length(path, eps_time=0.0)


# ---------------------------------------------------------------- gradients


def _gradient_cases(clips):
    """(body, P, head, delta) in float64, 40 frames each: walking, standing, and a zero-length path."""
    frames = 40
    walking = clips(WALKING)[:48]
    standing = clips(STANDING)[:48]
    head = smooth_angles(frames, 1.0, seed=7)
    delta = smooth_angles(frames, 0.5, seed=8)
    walk_path = np.asarray(motion.root(walking)[:frames][:, (0, 2)])
    stand_path = np.asarray(motion.root(standing)[:frames][:, (0, 2)])
    wobble = 0.002 * np.sin(np.linspace(0, 5, frames))[:, None]
    cases = {
        # 0.8 x its own path, off the body's knots (a kink of the piecewise-linear inverse) by the wobble.
        "walking": (walking, scaled_about_start(walk_path, 0.8) + wobble, head, delta),
        # Half of a standing body's few centimetres of travel.
        "standing": (standing, scaled_about_start(stand_path, 0.5) + 0.1 * wobble, head, delta),
        "zero_length_path": (walking, np.broadcast_to(walk_path[3], (frames, 2)), head, delta),
    }
    return {name: tuple(np.asarray(x, np.float64) for x in case) for name, case in cases.items()}


def _gradient_loss(body, weights, path, head, delta):
    out, _ = warp.recompose(body, path, head, delta)
    # Every continuous channel, plus foot skate (speeds of the feet on the contact frames).
    skate = metrics.foot_skate(motion.features_to_joints(out), motion.contacts(out))
    return jnp.sum(weights * out[..., :motion.CONTACTS.start]) / path.shape[0] + skate


_gradient_loss_jit = jax.jit(_gradient_loss)


@pytest.mark.slow
@pytest.mark.parametrize("case", ["walking", "standing", "zero_length_path"])
def test_gradients_are_finite_and_match_finite_differences(clips, case):
    with jax.enable_x64(True):
        body, path, head, delta = (jnp.asarray(x) for x in _gradient_cases(clips)[case])
        weights = jnp.asarray(np.random.default_rng(3).normal(size=(path.shape[0], motion.CONTACTS.start)))
        loss = functools.partial(_gradient_loss_jit, body, weights)
        grads = jax.grad(loss, argnums=(0, 1, 2))(path, head, delta)
        assert all(bool(jnp.all(jnp.isfinite(g))) for g in grads)
        assert float(jnp.max(jnp.abs(grads[0]))) > 0  # the path matters (root, tau)
        # The inverse arc length is piecewise linear with kinks at the body's frames, spaced by ~1 mm of
        # travel for the standing body; a central difference that straddles one disagrees with either slope,
        # so the step is small (float64 keeps its rounding error ~1e-6 relative). A zero-length path is not
        # differentiable (|step| at 0); its gradient is the symmetric choice, which differences converge to.
        check_grads(loss, (path, head, delta), order=1, modes=["rev"], eps=1e-8, atol=1e-4, rtol=1e-4)


@pytest.mark.slow
def test_gradients_finite_in_float32(clips):
    @jax.jit
    def grads(body, path, head, delta):
        return jax.grad(lambda *a: jnp.sum(warp.recompose(body, *a)[0] ** 2), argnums=(0, 1, 2))(path, head, delta)

    for case in _gradient_cases(clips).values():
        assert all(bool(jnp.all(jnp.isfinite(g))) for g in grads(*(jnp.asarray(x, jnp.float32) for x in case)))


# ---------------------------------------------------------------- the A-warp's purpose


def warped_and_unwarped_skate(features, factor=1.5):
    """Foot skate (m/s, metrics.foot_skate over the valid frames) of a clip placed on its own path scaled by
    `factor` about its start, with the A-warp and without it (tau = t, clipped).

    Both placements keep the body's own facing relative to its travel: head = travel angle of the scaled path,
    delta = the body's facing - travel at the body time used (tau for the warp, t without it), so the only
    difference between them is the time map.
    """
    features = jnp.asarray(features)
    path, body_head, body_delta = own_controls(features)
    long_path = scaled_about_start(path, factor)
    head = angles.travel_heading(long_path)
    s_body, s_ctrl = warp.arc_length(path), warp.arc_length(long_path)
    tau = warp.a_warp(s_body, s_ctrl)
    delta_at_tau = _interpolate_on_circle(body_delta, tau)
    warped, valid_len = recompose(features, long_path, head, delta_at_tau)
    frames = features.shape[0]
    unwarped = jax.jit(warp.place)(features, jnp.arange(frames, dtype=features.dtype), long_path,
                          angles.theta_target(head, body_delta), frames)

    def skate(out, length):
        out = out[:length]
        return float(metrics.foot_skate(motion.features_to_joints(out), motion.contacts(out)))

    valid_len = int(valid_len)
    return {"valid_len": valid_len, "warped": skate(warped, valid_len), "unwarped": skate(unwarped, valid_len),
            "unwarped_all_frames": skate(unwarped, frames), "original": skate(features, frames)}


def _interpolate_on_circle(angle, tau):
    unit = jnp.stack([jnp.cos(angle), jnp.sin(angle)], -1)
    lower = jnp.clip(jnp.floor(tau).astype(jnp.int32), 0, angle.shape[-1] - 2)
    frac = (tau - lower)[..., None]
    mixed = (1 - frac) * unit[lower] + frac * unit[lower + 1]
    return jnp.arctan2(mixed[..., 1], mixed[..., 0])


@pytest.mark.slow
@pytest.mark.parametrize("name", [WALKING, ZOMBIE])
def test_a_warp_reduces_foot_skate_on_a_longer_path(clips, name):
    skate = warped_and_unwarped_skate(clips(name))
    print(f"{name}: foot skate (m/s) {skate}")
    assert skate["warped"] < 0.5 * skate["unwarped"], skate
    assert skate["valid_len"] < clips(name).shape[0]
