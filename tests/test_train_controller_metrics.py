"""The controller's benchmark figures on known answers: waypoint error (the delivered root at the constrained
frames after 0), path error (the delivered root against the window's own root up to the last constrained
frame), medians over cases, and the benchmark's clip selection (a trainer's held-out clips)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from t2mjax.geometry import metrics, motion, skeleton
from t2mjax.evaluation import cases as cases_io, report, scoring
from tests.eval_helpers import clip_dataset


def _features(root_x_BF):
    """369-d features [B, F] standing upright with the root at (x, 0.9, 0) per frame."""
    root_x_BF = np.asarray(root_x_BF, np.float32)
    B, F = root_x_BF.shape
    root = np.stack([root_x_BF, np.full_like(root_x_BF, 0.9), np.zeros_like(root_x_BF)], -1)
    local = np.zeros((B, F, skeleton.NUM_JOINTS, 3), np.float32)
    local[..., 1] = 0.5
    rotations = np.broadcast_to(np.eye(3, dtype=np.float32), (B, F, skeleton.NUM_JOINTS, 3, 3))
    return motion.assemble(jnp.asarray(root), jnp.zeros((B, F)), jnp.asarray(local), jnp.asarray(rotations),
                           jnp.zeros((B, F, skeleton.NUM_JOINTS, 3)), jnp.zeros((B, F, 4)))


def test_path_error_is_the_mean_distance_up_to_the_last_constrained_frame():
    offsets = np.array([0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 9.0, 9.0])  # frames past the keyframe must not count
    path = np.stack([offsets, np.zeros(8)], -1)[None]
    waypoints = np.zeros((1, 4, 3), np.float32)
    waypoints[0, :2, 0] = [0, 5]
    waypoints[0, 3, 0] = 7  # a padded row (masked out) beyond the keyframe
    mask = np.array([[True, True, False, False]])
    error = jax.jit(metrics.path_error)(jnp.asarray(path), jnp.zeros_like(path), jnp.asarray(waypoints),
                                        jnp.asarray(mask))
    np.testing.assert_allclose(error, [np.mean(offsets[:6])], rtol=1e-6)
    nothing = metrics.path_error(jnp.asarray(path), jnp.zeros_like(path), jnp.asarray(waypoints), jnp.zeros_like(mask))
    np.testing.assert_array_equal(nothing, [0.0])


def test_score_gives_the_waypoint_and_path_errors():
    F = 10
    # Case 0 follows its reference exactly; case 1's root is 2 cm off at frame 0 (excluded: the start) and
    # drifts by 1 cm per frame; its targets are frames 0, 4 and 6, so the path error spans frames 0-6.
    drift = 0.02 + 0.01 * np.arange(F)
    root_x = np.stack([np.zeros(F), drift])
    features = _features(root_x)
    waypoints = np.zeros((2, F, 3), np.float32)
    waypoints[:, :3, 0] = [0, 4, 6]
    mask = np.zeros((2, F), bool)
    mask[:, :3] = True
    frames = jnp.asarray([F, F], jnp.int32)
    scores = jax.jit(scoring.score)(features, frames, frames, jnp.asarray(waypoints), jnp.asarray(mask),
                                    jnp.zeros((2, F)), jnp.zeros((2, F, 2)))
    np.testing.assert_allclose(scores["waypoint_error_cm"], [0.0, 100 * np.mean(drift[[4, 6]])], atol=1e-4)
    np.testing.assert_allclose(scores["path_error_cm"], [0.0, 100 * np.mean(drift[:7])], atol=1e-4)


def test_medians_are_over_cases():
    records = [{"system": "controller", "mode": mode, **{name: value for name in report.MEDIAN_METRICS}}
               for mode, value in [("single_keyframe", 1.0), ("single_keyframe", 5.0), ("dense_trajectory", 2.0),
                                   ("dense_trajectory", 100.0), ("dense_trajectory", 3.0)]]
    cells = report.medians(records, ["controller"], ["single_keyframe", "dense_trajectory"])["controller"]
    assert cells["single_keyframe"]["heading_error_deg"] == 3.0 and cells["single_keyframe"]["cases"] == 2
    assert cells["dense_trajectory"]["path_error_cm"] == 3.0
    assert cells[report.OVERALL]["jitter_deg_per_frame"] == 3.0 and cells[report.OVERALL]["cases"] == 5
    table = "\n".join(report.median_table({"controller": cells}, ["controller"], ["single_keyframe"]))
    assert "| controller | **overall** | 5 | 3.00 |" in table


@pytest.mark.slow
def test_cases_of_named_clips_only(examples_dir, tmp_path):
    dataset = clip_dataset(examples_dir, ("05_root_path", "06_root_waypoints"), tmp_path / "ds")
    built = cases_io.build_cases(dataset, ["single_keyframe"], 2, 64, clips=["06_root_waypoints"])
    assert {case.clip for case in built} == {"06_root_waypoints"} and len(built) == 2
    every = cases_io.build_cases(dataset, ["single_keyframe"], 2, 64)
    assert [c for c in every if c.clip == "06_root_waypoints"] == built  # the same cases as without the filter
    with pytest.raises(ValueError, match="'07_mixed_constraints' names no clip"):
        cases_io.build_cases(dataset, ["single_keyframe"], 1, 64, clips=["07_mixed_constraints"])
