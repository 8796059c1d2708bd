"""The root smoother: Kimodo's schedule against a float64 run written from its description (docs/SMOOTHING.md),
the final averaging pass, the tube, near-optimality of the ADMM levels, padded batches, jit, gradients."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from t2mjax.geometry import motion, smoothing
from tests.conftest import CLIP_NAMES

smooth = jax.jit(smoothing.smooth_root_xz)
encode = jax.jit(motion.encode_features)
encode_with_root = jax.jit(lambda j, r, root: motion.encode_features(j, r, root_xz=root))


def kimodo_schedule_float64(pelvis, margin=0.06, iterations=500, relaxation=1.8):
    """Kimodo's root smoother as docs/SMOOTHING.md describes it, in float64 numpy, written from that text.

    In-place on one array s, as the description says: s starts at the mean; per level (stride k) ADMM on the
    frames 0, k, 2k, ...; then the frames k/2, 3k/2, ... get midpoints of their neighbours, the last one, if
    it has no right neighbour, the extrapolation; with k = 1 (half-stride 0) that fill covers every frame.
    """
    pelvis = np.asarray(pelvis, np.float64)
    num_frames = len(pelvis)
    s = np.repeat(pelvis.mean(axis=0, keepdims=True), num_frames, axis=0)
    stride = 2 ** max(int(np.floor(np.log2(num_frames))) - 4, 1)
    while True:
        frames = np.arange(0, num_frames, stride)
        count = len(frames)
        if count >= 3:
            acceleration = np.zeros((count, count))
            for row in range(1, count - 1):
                acceleration[row, row - 1:row + 2] = (-1.0, 2.0, -1.0)
            system = acceleration.T @ acceleration
            rho = 0.25 * np.sqrt(np.abs(np.diag(system)).max())
            solve = np.linalg.inv(system + rho * np.eye(count))
            x, u, target = s[frames].copy(), np.zeros((count, 2)), pelvis[frames]
            for _ in range(iterations):
                offset = x + u - target
                norm = np.linalg.norm(offset, axis=1, keepdims=True)
                z = target + offset * np.minimum(1.0, margin / np.maximum(norm, 1e-300))
                u = u + relaxation * (x - z)
                x = solve @ (rho * (z - u))
            s[frames] = x
        fill = np.arange(stride // 2, num_frames, stride)
        if len(fill) == count:
            s[fill[-1]] = s[frames[-1]] + (s[frames[-1]] - s[frames[-2]]) / 2
            fill = fill[:-1]
        s[fill] = (s[frames[:-1]] + s[frames[1:]]) / 2  # reads s after the write above (k = 1: frame T-1)
        if stride == 1:
            return s
        stride //= 2


def _noisy_curve(num_frames, seed=0):
    rng = np.random.default_rng(seed)
    t = np.arange(num_frames) / 30.0
    return np.stack([1.5 * np.sin(t), 1.2 * t], axis=1) + rng.normal(0.0, 0.03, (num_frames, 2))


def _acceleration_energy(path):
    return float(np.sum(np.diff(np.asarray(path, np.float64), n=2, axis=0) ** 2))


def _exact_optimum(pelvis, margin, iterations=20000, rho=0.25):
    """min sum |second difference|^2 s.t. |s - p| <= margin by plain projected ADMM, float64 numpy.

    Written from the problem statement, not from t2mjax.geometry.smoothing (no multigrid, no relaxation)."""
    num_frames = len(pelvis)
    d2 = np.diff(np.eye(num_frames), n=2, axis=0)
    solve = np.linalg.inv(d2.T @ d2 + rho * np.eye(num_frames)) * rho
    z, u = pelvis.copy(), np.zeros_like(pelvis)
    for _ in range(iterations):
        x = solve @ (z - u)
        offset = x + u - pelvis
        norm = np.linalg.norm(offset, axis=1, keepdims=True)
        z = pelvis + offset * np.minimum(1.0, margin / np.maximum(norm, 1e-300))
        u = u + x - z
    return z


def _tube_bound(pelvis, margin, slack=1e-4):
    """Per-frame bound on |root - pelvis| after the final averaging pass (docs/SMOOTHING.md): margin plus
    half a pelvis step inside; 1.5 margin + 0.75 step at T-2; 2 margin + 0.5 step at T-1."""
    step = np.linalg.norm(np.diff(pelvis, axis=0), axis=1)
    bound = np.empty(len(pelvis))
    bound[:-1] = margin + slack + 0.5 * step
    bound[-2] = 1.5 * (margin + slack) + 0.75 * step[-1]
    bound[-1] = 2.0 * (margin + slack) + 0.5 * step[-1]
    return bound


@pytest.fixture(scope="module")
def shared_clips(examples_dir):
    return {name: dict(np.load(examples_dir / name / "motion.npz")) for name in CLIP_NAMES}


@pytest.mark.slow
def test_encoded_root_matches_the_float64_schedule_on_all_shared_clips(shared_clips):
    assert len(shared_clips) == 8
    for name, clip in shared_clips.items():
        joints, rotations = clip["posed_joints"], clip["global_rot_mats"]
        pelvis = joints[:, 0, :].astype(np.float64)
        reference_xz = kimodo_schedule_float64(pelvis[:, (0, 2)])
        features = np.asarray(encode(joints, rotations))
        np.testing.assert_allclose(features[:, (0, 2)], reference_xz, atol=1e-3, rtol=0, err_msg=name)
        # Everything but root x, z and the local x, z follows from the joints alone: the same bits whichever
        # root the encoder is handed; the local positions move with the root.
        with_reference = np.asarray(encode_with_root(joints, rotations, reference_xz.astype(np.float32)))
        local_xz = np.arange(motion.LOCAL_POSITIONS.start, motion.LOCAL_POSITIONS.stop).reshape(-1, 3)[:, (0, 2)]
        moved = np.concatenate([[0, 2], local_xz.ravel()])
        fixed = np.setdiff1d(np.arange(motion.NUM_FEATURES), moved)
        np.testing.assert_array_equal(features[:, fixed], with_reference[:, fixed], err_msg=name)
        np.testing.assert_allclose(features[:, moved], with_reference[:, moved], atol=1e-3, rtol=0, err_msg=name)
        np.testing.assert_array_equal(features[:, 1], joints[:, 0, 1])


def test_final_pass_known_answer():
    # Stride 1, half-stride 0: the last frame first moves half a step on, then each frame averages with its
    # successor, and frame T-2 sees the moved last frame: (3 + 4.5) / 2 = 3.75.
    path = jnp.stack([jnp.arange(5.0), 10.0 * jnp.arange(5.0)], axis=-1)
    expected = np.array([0.5, 1.5, 2.5, 3.75, 4.5])
    np.testing.assert_allclose(np.asarray(smoothing._final_pass(path)), np.stack([expected, 10 * expected], -1),
                               atol=1e-6, rtol=0)


@pytest.mark.slow
def test_tube_bound_and_near_optimal_inside():
    pelvis = _noisy_curve(96)
    smoothed = np.asarray(smooth(jnp.asarray(pelvis, jnp.float32)), np.float64)
    distance = np.linalg.norm(smoothed - pelvis, axis=1)
    assert np.all(distance <= _tube_bound(pelvis, smoothing.MARGIN))
    assert distance.max() > smoothing.MARGIN + 1e-3  # the averaging pass really leaves the tube here
    optimum = _exact_optimum(pelvis, smoothing.MARGIN)
    energy, best = _acceleration_energy(smoothed[:-2]), _acceleration_energy(optimum)
    assert energy < 1e-3 * _acceleration_energy(pelvis)
    # Away from the last two frames (the extrapolation kink) the schedule is within 5 % of the optimum.
    assert energy <= 1.05 * best, (energy, best)


def test_wiggle_inside_tube_becomes_straight_line():
    t = np.arange(120, dtype=np.float64)
    pelvis = np.stack([0.04 * np.sin(t * 0.7), 0.04 * t], axis=1)  # 4 cm sway around a straight walk
    smoothed = np.asarray(smooth(jnp.asarray(pelvis, jnp.float32)), np.float64)
    assert np.abs(np.diff(smoothed[:-2], n=2, axis=0)).max() < 2e-4  # m / frame^2: practically a line
    # The extrapolated last frame and its in-place average bend the end: second differences of a quarter
    # and half a step (0.04 m) at the last two frames.
    np.testing.assert_allclose(np.abs(np.diff(smoothed, n=2, axis=0))[-1, 1], 0.04 / 2, atol=2e-3)
    assert np.all(np.linalg.norm(smoothed - pelvis, axis=1) <= _tube_bound(pelvis, smoothing.MARGIN))


@pytest.mark.slow
def test_batched_equals_per_clip():
    paths = np.stack([_noisy_curve(24, seed) for seed in range(3)]).astype(np.float32)
    batched = np.asarray(smooth(paths))
    for index in range(3):
        single = np.asarray(smooth(paths[index]))
        np.testing.assert_allclose(batched[index], single, atol=1e-5, rtol=0)
    # jit against disable_jit: tests/test_motion.py, through encode_features.


@pytest.mark.slow
def test_padded_rows_match_the_float64_schedule(shared_clips):
    # Every shared clip of 128-255 frames plus crops at both ends of that range, in one padded batch.
    pelvis = {name: clip["posed_joints"][:, 0][:, (0, 2)] for name, clip in shared_clips.items()}
    rows = [p for p in pelvis.values() if 128 <= len(p) < 256]
    rows += [pelvis["05_root_path"][:128], pelvis["05_root_path"][40:295]]
    lengths = np.array([len(r) for r in rows])
    padded = np.zeros((len(rows), 256, 2), np.float32)
    for index, row in enumerate(rows):
        padded[index, :len(row)] = row
    strides, matrices = smoothing.padded_level_matrices(lengths, 256)
    run = jax.jit(functools.partial(smoothing.smooth_root_xz_padded, strides=strides))
    out = np.asarray(run(padded, lengths, matrices=matrices))
    for index, row in enumerate(rows):
        np.testing.assert_allclose(out[index, :len(row)], kimodo_schedule_float64(row), atol=1e-3, rtol=0)
        np.testing.assert_array_equal(out[index, len(row):], 0.0)


@pytest.mark.slow
def test_gradient_is_finite_and_nonzero():
    pelvis = jnp.asarray(_noisy_curve(40), jnp.float32)
    grad = jax.jit(jax.grad(lambda p: jnp.sum(smoothing.smooth_root_xz(p) ** 2)))(pelvis)
    assert np.all(np.isfinite(np.asarray(grad)))
    assert np.abs(np.asarray(grad)).max() > 0


def test_schedule_and_edge_cases():
    assert smoothing.level_strides(300) == (16, 8, 4, 2, 1)
    assert smoothing.level_strides(121) == (4, 2, 1)
    assert smoothing.level_strides(3) == (1,)
    short = jnp.asarray([[0.0, 0.0], [0.1, 0.2]])
    np.testing.assert_array_equal(np.asarray(smoothing.smooth_root_xz(short)), np.asarray(short))
    with pytest.raises(ValueError, match="pelvis_xz"):
        smoothing.smooth_root_xz(jnp.zeros((10, 3)))
    with pytest.raises(ValueError, match="margin"):
        smoothing.smooth_root_xz(jnp.zeros((10, 2)), margin=0.0)
    with pytest.raises(ValueError, match="level strides"):
        smoothing.padded_level_matrices(np.array([100, 200]), 256)
    with pytest.raises(ValueError, match="padded_frames"):
        smoothing.padded_level_matrices(np.array([200, 300]), 256)
