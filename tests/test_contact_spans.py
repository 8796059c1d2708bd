"""Contact spans (t2mjax.geometry.contact_spans) against loops over frames written from the definitions."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from t2mjax.geometry import contact_spans
from tests.reference.cleanup_np import contact_spans as reference_spans, pinned_frames

FRAMES = 23


def random_masks(shape, seed, on=0.5):
    return np.random.default_rng(seed).random(shape) < on


def _loop_runs(mask):
    """Per frame (start, end) of its run, and (prev_end, next_start), from explicit spans."""
    frames = len(mask)
    start, end = np.full(frames, -1), np.full(frames, frames)
    for first, last in reference_spans(mask):
        start[first:last + 1], end[first:last + 1] = first, last
    ends = [last for _, last in reference_spans(mask)]
    starts = [first for first, _ in reference_spans(mask)]
    prev_end = np.array([max([e for e in ends if e <= t], default=-1) for t in range(frames)])
    next_start = np.array([min([s for s in starts if s >= t], default=frames) for t in range(frames)])
    return start, end, prev_end, next_start


def test_find_runs_matches_loops_batched():
    masks = random_masks((3, 4, FRAMES), seed=0)
    masks[0, 0] = True  # one run over every frame
    masks[0, 1] = False  # no run at all
    runs = jax.jit(contact_spans.find_runs)(jnp.asarray(masks))
    for index in np.ndindex(masks.shape[:-1]):
        start, end, prev_end, next_start = _loop_runs(masks[index])
        inside = masks[index]
        np.testing.assert_array_equal(runs.inside[index], inside)
        np.testing.assert_array_equal(np.asarray(runs.start[index])[inside], start[inside])
        np.testing.assert_array_equal(np.asarray(runs.end[index])[inside], end[inside])
        np.testing.assert_array_equal(runs.prev_end[index], prev_end)
        np.testing.assert_array_equal(runs.next_start[index], next_start)


def test_run_sum_and_max_match_loops():
    rng = np.random.default_rng(1)
    masks = random_masks((5, FRAMES), seed=2)
    values = rng.normal(size=(5, FRAMES, 3)).astype(np.float32)
    runs = contact_spans.find_runs(jnp.asarray(masks))
    sums = jax.jit(contact_spans.run_sum)(jnp.asarray(values), runs)
    maxima = jax.jit(contact_spans.run_max)(jnp.asarray(values), runs)
    for clip in range(5):
        expected_sum = np.zeros((FRAMES, 3), np.float32)
        expected_max = np.zeros((FRAMES, 3), np.float32)
        for first, last in reference_spans(masks[clip]):
            expected_sum[first:last + 1] = values[clip, first:last + 1].sum(axis=0)
            expected_max[first:last + 1] = values[clip, first:last + 1].max(axis=0)
        np.testing.assert_allclose(sums[clip], expected_sum, atol=1e-5, rtol=0)
        np.testing.assert_array_equal(maxima[clip], expected_max)


@pytest.mark.parametrize("valid_len", [FRAMES, 17, 2, 1])
def test_velocity_support_pins_the_frames_each_span_needs(valid_len):
    masks = random_masks((40, FRAMES), seed=3, on=0.45)
    masks[:10, valid_len - 1] = True  # spans that reach the last valid frame, some of one frame
    masks[:5, max(valid_len - 2, 0)] = False
    masks[:3, max(valid_len - 3, 0)] = True  # ...right after another span's trailing frame
    support, starts = contact_spans.velocity_support(jnp.asarray(masks), valid_len)
    runs = contact_spans.find_runs(support, starts)
    for clip in range(masks.shape[0]):
        expected = np.zeros(FRAMES, bool)
        groups = pinned_frames(masks[clip], valid_len)
        for _, frames in groups:
            expected[frames] = True
            # Each span's pinned frames form exactly one run of their own.
            assert len(set(np.asarray(runs.start[clip])[frames].tolist())) == 1, (clip, frames)
            assert int(runs.start[clip, frames[0]]) == frames[0] and int(runs.end[clip, frames[0]]) == frames[-1]
        np.testing.assert_array_equal(support[clip], expected, err_msg=str(masks[clip].astype(int)))


def test_blend_weights_fade_and_mix_between_runs():
    mask = np.zeros(FRAMES, bool)
    mask[3:6] = True  # run A
    mask[8:10] = True  # run B, two frames after A: their fades overlap
    mask[20:] = True  # run C at the end, far from B
    values = np.zeros((FRAMES, 1), np.float32)
    values[3:6], values[8:10], values[20:] = 1.0, -2.0, 4.0
    blend = 3
    blended, weight = jax.jit(contact_spans.blend_from_runs, static_argnums=2)(
        jnp.asarray(values), contact_spans.find_runs(jnp.asarray(mask)), blend)

    def smoothstep(distance):
        x = min(max(1.0 - distance / (blend + 1.0), 0.0), 1.0)
        return x * x * (3 - 2 * x)

    for frame in range(FRAMES):
        if mask[frame]:
            assert float(weight[frame]) == 1.0 and float(blended[frame, 0]) == values[frame, 0]
            continue
        ends = [last for _, last in reference_spans(mask) if last < frame]
        starts = [first for first, _ in reference_spans(mask) if first > frame]
        w_prev = smoothstep(frame - ends[-1]) if ends else 0.0
        w_next = smoothstep(starts[0] - frame) if starts else 0.0
        v_prev = values[ends[-1], 0] if ends else 0.0
        v_next = values[starts[0], 0] if starts else 0.0
        expected = (w_prev * v_prev + w_next * v_next) / max(1.0, w_prev + w_next)
        np.testing.assert_allclose(float(blended[frame, 0]), expected, atol=1e-6)
        np.testing.assert_allclose(float(weight[frame]), min(1.0, w_prev + w_next), atol=1e-6)
    assert float(weight[14]) == 0.0 and float(weight[0]) > 0.0  # beyond every fade; 3 frames before run A
