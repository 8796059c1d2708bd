"""The systems on the shared clips: the gt row against numpy written from the definitions, clip 06 scored
against its own shipped constraints (4.00 cm at each waypoint), recompose-gt keeping gt's foot skate, and the
skate that the A-warp removes and the naive placement keeps."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from t2mjax.geometry import angles, metrics, motion
from t2mjax.evaluation import cases as cases_io
from t2mjax.evaluation import runner, systems
from tests.conftest import CLIP_NAMES
from tests.eval_helpers import clip_dataset

FPS = 30.0


@pytest.fixture(scope="module")
def dataset(examples_dir, tmp_path_factory):
    return clip_dataset(examples_dir, CLIP_NAMES, tmp_path_factory.mktemp("eval_systems") / "ds")


@pytest.fixture(scope="module")
def gt_and_ceiling(dataset):
    cases = cases_io.build_cases(dataset, seeds=1, max_frames=128)  # windows of one frame bucket: one compile
    return cases, runner.evaluate(cases, dataset, ["gt", "recompose-gt"], progress=False)


def canonical_pelvis_xz(features, start, frames):
    """numpy: the window's pelvis (x, z) turned by -theta[0] and shifted by its smoothed root at frame 0."""
    window = np.asarray(features[start:start + frames], np.float64)
    theta0 = np.arctan2(window[0, 4], window[0, 3])
    pelvis = window[:, [0, 2]] + window[:, [5, 7]]  # root ground point + the pelvis's local (x, z)
    c, s = np.cos(-theta0), np.sin(-theta0)
    turned = np.stack([c * pelvis[:, 0] + s * pelvis[:, 1], -s * pelvis[:, 0] + c * pelvis[:, 1]], -1)
    root = np.stack([c * window[0, 0] + s * window[0, 2], -s * window[0, 0] + c * window[0, 2]])
    return turned - root


@pytest.mark.slow
def test_gt_row_on_the_shared_clips(dataset, gt_and_ceiling):
    cases, result = gt_and_ceiling
    gt = [record for record in result.records if record["system"] == "gt"]
    assert len(gt) == len(CLIP_NAMES) * 5 == len(cases)
    for case, record in zip(cases, gt):
        pelvis = canonical_pelvis_xz(dataset.features(dataset.position(case.clip)), case.start, case.frames)
        targets = np.array([item.value for item in sorted(case.constraints, key=lambda item: item.frame)])
        expected_cm = 100.0 * np.linalg.norm(pelvis[list(case.constraints.frames)] - targets, axis=-1)
        np.testing.assert_allclose(record["errors_cm"], expected_cm, atol=2e-3, rtol=0)
        np.testing.assert_allclose(record["root_error_cm"], expected_cm.mean(), atol=2e-3, rtol=0)
        np.testing.assert_allclose(record["acc_10cm"], np.mean(expected_cm <= 10.0), atol=1e-6)
        # The encoded clips take their contacts from the very rule the consistency checks, and face themselves.
        assert record["contact_consistency"] == 1.0 and record["heading_error_deg"] == 0.0
        assert record["valid_fraction"] == 1.0
    overall = np.mean([record["root_error_cm"] for record in gt])
    # Targets live on the smoothed root, so ground truth scores a few cm (published: 3.76 cm on another split).
    assert 2.0 < overall < 6.0 and np.mean([record["acc_10cm"] for record in gt]) > 0.98


@pytest.mark.slow
def test_recompose_gt_keeps_the_foot_skate_of_gt(gt_and_ceiling):
    _, result = gt_and_ceiling
    gt = [record for record in result.records if record["system"] == "gt"]
    ceiling = [record for record in result.records if record["system"] == "recompose-gt"]
    for mine, theirs in zip(ceiling, gt):
        assert mine["id"] == theirs["id"]
        assert abs(mine["foot_skate_mps"] - theirs["foot_skate_mps"]) <= 0.1 * theirs["foot_skate_mps"] + 1e-6
        np.testing.assert_allclose(mine["root_error_cm"], theirs["root_error_cm"], atol=1e-3)
    overall = [np.mean([r["foot_skate_mps"] for r in rows]) for rows in (ceiling, gt)]
    assert abs(overall[0] - overall[1]) <= 0.1 * overall[1]


@pytest.mark.slow
def test_clip_06_against_its_own_constraints_file_scores_4cm_at_each_waypoint(dataset, examples_dir):
    case = cases_io.case_from_constraints_file(dataset, "06_root_waypoints",
                                               examples_dir / "06_root_waypoints" / "constraints.json")
    result = runner.evaluate([case], dataset, ["gt"], progress=False)
    record = result.records[0]
    np.testing.assert_allclose(record["errors_cm"], [4.0, 4.0, 4.0], atol=0.01, rtol=0)
    np.testing.assert_allclose(record["root_error_cm"], 4.0, atol=0.01)
    assert record["acc_10cm"] == 1.0 and record["traj_fail_20cm"] == 0.0


def _retimed(body_1T, power):
    """The body's own path and facing played back with time t -> (T-1) (t/(T-1))^power: only the speed changes."""
    P_1T2, _, delta_1T = (np.asarray(x[0], np.float64) for x in systems.own_path(body_1T))
    T = P_1T2.shape[0]
    g = (T - 1) * (np.arange(T) / (T - 1)) ** power
    lower = np.clip(np.floor(g).astype(int), 0, T - 2)
    w = (g - lower)[:, None]
    P = (1 - w) * P_1T2[lower] + w * P_1T2[lower + 1]
    unit = np.stack([np.cos(delta_1T), np.sin(delta_1T)], -1)
    mixed = (1 - w) * unit[lower] + w * unit[lower + 1]
    P = jnp.asarray(P, jnp.float32)[None]
    return P, angles.travel_heading(P), jnp.asarray(np.arctan2(mixed[:, 1], mixed[:, 0]), jnp.float32)[None]


@pytest.mark.slow
@pytest.mark.parametrize("name", ["05_root_path", "01_single_text_prompt"])
def test_the_a_warp_removes_the_skate_that_the_naive_placement_shows(dataset, name):
    body = jnp.asarray(np.asarray(dataset.features(dataset.position(name)))[:150])[None]
    frames = jnp.asarray([150], jnp.int32)

    @jax.jit
    def skate_of(features, valid):
        return metrics.foot_skate(motion.features_to_joints(features), motion.contacts(features), FPS, valid_len=valid)

    def skate(features, valid):
        return float(skate_of(features, valid)[0])

    own = skate(body, frames)
    for power in (0.7, 1.5):  # slower then faster, faster then slower
        controls = _retimed(body, power)
        warped = jax.jit(systems.recompose_on, static_argnums=5)(body, frames, *controls, FPS)
        naive = jax.jit(systems.unwarped_on, static_argnums=5)(body, frames, *controls, FPS)
        assert int(warped[1][0]) == 150
        assert skate(*warped) < max(3.0 * own, 0.08)
        assert skate(*naive) > 5.0 * skate(*warped)
