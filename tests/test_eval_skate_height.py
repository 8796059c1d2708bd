"""Foot skate by foot height in `t2mjax eval`: the gt row against Kimodo's FootSkateFromHeight written here from
its definition (kimodo/metrics/foot_skate.py) on the clips' own source joints, and its independence of the contact
channel that a system writes."""

import numpy as np
import pytest

from t2mjax.evaluation import cases as cases_io
from t2mjax.evaluation import report, runner, scoring
from tests.conftest import CLIP_NAMES
from tests.eval_helpers import clip_dataset

FPS = 30.0
LEFT_TOE, RIGHT_TOE = 25, 29  # LeftToeBase, RightToeBase of somaskel30 (MOTION_FORMAT.md)


def kimodo_foot_skate_from_height(posed_joints, length, fps=FPS, height_thresh=0.05):
    """Kimodo's FootSkateFromHeight for one clip: toe velocities (p[t+1] - p[t]) / dt over the steps t < length - 1,
    counted where that toe's height at t is below the threshold; sum / (count + 1e-6)."""
    toes = np.asarray(posed_joints, np.float64)[:, [LEFT_TOE, RIGHT_TOE]]
    on_floor = toes[:-1, :, 1] < height_thresh
    speed = np.linalg.norm(toes[1:] - toes[:-1], axis=-1) * fps
    in_length = (np.arange(len(toes) - 1) < length - 1)[:, None]
    on_floor = on_floor & in_length
    return float(np.sum(speed * on_floor) / (np.sum(on_floor) + 1e-6))


@pytest.fixture(scope="module")
def gt_run(examples_dir, tmp_path_factory):
    dataset = clip_dataset(examples_dir, CLIP_NAMES, tmp_path_factory.mktemp("skate_height") / "ds")
    cases = cases_io.build_cases(dataset, seeds=1, max_frames=128)  # one frame bucket: one compile
    return dataset, cases, runner.evaluate(cases, dataset, ["gt"], progress=False)


@pytest.mark.slow
def test_gt_skate_from_height_is_kimodos_on_the_source_joints(examples_dir, gt_run):
    _, cases, result = gt_run
    checked = 0
    for case, record in zip(cases, result.records):
        source = np.load(examples_dir / case.clip / "motion.npz")["posed_joints"][case.start:case.start + case.frames]
        expected = kimodo_foot_skate_from_height(source, case.frames)
        assert abs(record["foot_skate_from_height_mps"] - expected) < 1e-3, (case.id, record, expected)
        checked += expected > 0.01  # the toes do touch down and move in these clips
    assert checked >= len(cases) // 2


@pytest.mark.slow
def test_skate_from_height_is_in_the_main_table(gt_run):
    _, cases, result = gt_run
    summary = report.summarise(result.records, result.variants, ["single_keyframe"])
    header, _, gt_row, *published = report.overall_table(summary, result.variants)
    assert "skate m/s (toe height)" in header and "contact: channel vs joints" in header
    expected = np.mean([r["foot_skate_from_height_mps"] for r in result.records])
    assert gt_row.split("|")[-2].strip() == f"{expected:.3f}"
    assert all(row.split("|")[-2].strip() == "–" for row in published)  # the published table does not give it


@pytest.mark.slow
def test_skate_from_height_ignores_the_contact_channel(gt_run):
    """Zeroed contacts make the channel's skate 0 (nothing in contact); the joints' skate does not move."""
    dataset, cases, _ = gt_run
    case = cases[0]
    window = np.asarray(dataset.features(dataset.position(case.clip)))[case.start:case.start + case.frames][None]
    erased = window.copy()
    erased[..., 365:369] = 0.0
    frames, valid = np.array([case.frames]), np.array([case.frames], np.int32)
    waypoints, mask = np.zeros((1, 4, 3), np.float32), np.zeros((1, 4), bool)
    heading, path = np.zeros((1, case.frames), np.float32), np.zeros((1, case.frames, 2), np.float32)
    before = scoring.score(window, valid, frames, waypoints, mask, heading, path, FPS)
    after = scoring.score(erased, valid, frames, waypoints, mask, heading, path, FPS)
    assert float(before["foot_skate_mps"][0]) > 0 and float(after["foot_skate_mps"][0]) == 0.0
    assert float(after["foot_skate_from_height_mps"][0]) == float(before["foot_skate_from_height_mps"][0]) > 0
