"""Benchmark cases: the five modes, seeded drawing from each clip's own smoothed root, the Kimodo constraints
JSON round trip, and a clear error for every malformed input."""

import json
import jax
import numpy as np
import pytest

from t2mjax.geometry import constraints, motion
from t2mjax.evaluation import cases as cases_io
from t2mjax.evaluation import modes
from tests.eval_helpers import clip_dataset

CLIPS = ("05_root_path", "06_root_waypoints")


@pytest.fixture(scope="module")
def dataset(examples_dir, tmp_path_factory):
    return clip_dataset(examples_dir, CLIPS, tmp_path_factory.mktemp("eval_cases") / "ds")


def test_modes_follow_their_definitions():
    rng = np.random.default_rng(0)
    T = 181
    for _ in range(20):
        single = modes.sample_frames(rng, T, "single_keyframe")
        assert single[0] == 0 and len(single) == 2 and T // 2 <= single[1] <= T - 1
        multi = modes.sample_frames(rng, T, "multi_keyframe")
        assert multi[0] == 0 and 3 <= len(multi) <= 5 and np.all(multi[1:] >= 10)
        for mode, (low, high) in modes.STRIDES.items():
            frames = modes.sample_frames(rng, T, mode)
            strides = np.diff(frames[:-1])
            assert frames[0] == 0 and frames[-1] == T - 1
            assert len(set(strides.tolist())) == 1 and low <= strides[0] <= high
    np.testing.assert_array_equal(modes.sample_frames(rng, T, "full_trajectory"), np.arange(T))
    with pytest.raises(ValueError, match="unknown waypoint mode 'spiral'"):
        modes.sample_frames(rng, T, "spiral")
    with pytest.raises(ValueError, match=r"modes: unknown mode\(s\) \['spiral'\]"):
        modes.check_modes(["single_keyframe", "spiral"])


@pytest.mark.slow
def test_canonical_root_matches_motion_canonicalize(dataset):
    features = np.asarray(dataset.features(dataset.position("06_root_waypoints")))
    canonical, _, _ = jax.jit(motion.canonicalize)(features)
    np.testing.assert_allclose(cases_io.canonical_root_xz(features), np.asarray(motion.root(canonical))[:, (0, 2)],
                               atol=2e-5, rtol=0)


@pytest.mark.slow
def test_targets_are_the_clip_window_smoothed_root_and_every_case_is_seeded(dataset):
    cases = cases_io.build_cases(dataset, seeds=2, max_frames=150)
    assert len(cases) == len(CLIPS) * len(modes.MODES) * 2
    assert len({case.id for case in cases}) == len(cases)
    for case in cases:
        features = np.asarray(dataset.features(dataset.position(case.clip)))
        assert case.frames == 150 and 0 <= case.start <= len(features) - 150 and case.canonical
        path = cases_io.canonical_root_xz(features[case.start:case.start + case.frames])
        for item in case.constraints:
            np.testing.assert_allclose(item.value, path[item.frame], atol=1e-12, rtol=0)
    again = cases_io.build_cases(dataset, seeds=2, max_frames=150)
    assert again == cases
    other = cases_io.build_cases(dataset, seeds=[5, 6], max_frames=150)
    assert [case.constraints for case in other] != [case.constraints for case in cases]
    # A case does not depend on which other modes were asked for.
    sparse = cases_io.build_cases(dataset, modes=["sparse_trajectory"], seeds=2, max_frames=150)
    assert sparse == [case for case in cases if case.mode == "sparse_trajectory"]


def test_cases_round_trip_through_kimodo_case_folders(dataset, tmp_path):
    cases = cases_io.build_cases(dataset, seeds=1)
    cases_io.write_cases(tmp_path / "cases", cases)
    assert cases_io.read_cases(tmp_path / "cases") == cases
    first = cases[0]
    # Each folder is a Kimodo test case: its constraints file reads with the Kimodo reader, meta.json has the
    # prompt and the duration.
    kimodo = constraints.load_kimodo_constraints(tmp_path / "cases" / first.id / "constraints.json", T=first.frames)
    assert kimodo.root2d == first.constraints and kimodo.other == ()
    meta = json.loads((tmp_path / "cases" / first.id / "meta.json").read_text())
    assert meta["text"] == first.caption and round(meta["duration"] * 30) == first.frames
    # Written twice, byte for byte the same.
    before = (tmp_path / "cases" / "cases.json").read_bytes()
    cases_io.write_cases(tmp_path / "cases", cases_io.build_cases(dataset, seeds=1))
    assert (tmp_path / "cases" / "cases.json").read_bytes() == before


def _one_case(dataset, tmp_path):
    case = cases_io.build_cases(dataset, modes=["multi_keyframe"], seeds=1)[0]
    cases_io.write_cases(tmp_path, [case])
    return case, tmp_path / case.id / "constraints.json"


@pytest.mark.parametrize("text, message", [
    ("[{\"type\": \"root2d\", \"frame_indices\": [0, 1]", "constraints.json: .* is not valid JSON"),
    ("[{\"type\": \"root2d\", \"frame_indices\": [0, 1]}]", "root2d needs lists 'frame_indices' and 'smooth_root_2d'"),
    ("[{\"type\": \"root2d\", \"frame_indices\": [0], \"smooth_root_2d\": [[0.0, 0.0], [1.0, 1.0]]}]",
     "'frame_indices' has 1 entries but 'smooth_root_2d' has 2"),
    ("[{\"type\": \"root2d\", \"frame_indices\": [0, 999], \"smooth_root_2d\": [[0.0, 0.0], [1.0, 1.0]]}]",
     r"frame 999 is outside \[0, T-1\]"),
    ("[{\"type\": \"root2d\", \"frame_indices\": [0], \"smooth_root_2d\": [[0.0, NaN]]}]", "target must be finite"),
    ("[{\"type\": \"fullbody\", \"frame_indices\": [0]}]", "scores root2d targets only"),
    ("[]", "no root2d target"),
])
def test_a_malformed_constraints_file_is_a_clear_error(dataset, tmp_path, text, message):
    case, path = _one_case(dataset, tmp_path)
    path.write_text(text)
    with pytest.raises(ValueError, match=message) as raised:
        cases_io.read_cases(tmp_path)
    assert case.id in str(raised.value)


def test_a_malformed_manifest_or_meta_is_a_clear_error(dataset, tmp_path):
    case, _ = _one_case(dataset, tmp_path)
    manifest = json.loads((tmp_path / "cases.json").read_text())
    entry = manifest["cases"][0]
    for change, message in (({"frames": 1}, "'frames' must be an integer >= 2"),
                            ({"mode": "spiral"}, "'mode' must be one of"),
                            ({"canonical": "yes"}, "'canonical' must be a bool"),
                            ({"id": "../up"}, "'id' must be a plain folder name")):
        (tmp_path / "cases.json").write_text(json.dumps({**manifest, "cases": [{**entry, **change}]}))
        with pytest.raises(ValueError, match=message):
            cases_io.read_cases(tmp_path)
    (tmp_path / "cases.json").write_text(json.dumps({**manifest, "cases": [entry, entry]}))
    with pytest.raises(ValueError, match="appears twice"):
        cases_io.read_cases(tmp_path)
    (tmp_path / "cases.json").write_text(json.dumps({**manifest, "cases": [{**entry, "caption": "another"}]}))
    with pytest.raises(ValueError, match="meta.json 'text' must be the case's caption"):
        cases_io.read_cases(tmp_path)
    (tmp_path / "cases.json").write_text(json.dumps({**manifest, "format": "other"}))
    with pytest.raises(ValueError, match="not a t2mjax cases file"):
        cases_io.read_cases(tmp_path)


def test_a_case_longer_than_its_clip_or_of_an_unknown_clip_is_a_clear_error(dataset):
    case = cases_io.build_cases(dataset, modes=["single_keyframe"], seeds=1)[0]
    clip_frames = dataset.clips[dataset.position(case.clip)]["frames"]
    longer = cases_io.Case(**{**case.__dict__, "start": 10, "frames": clip_frames})
    with pytest.raises(ValueError, match=rf"start 10 \+ frames {clip_frames} = {clip_frames + 10} is longer than "
                                         rf"clip '{case.clip}' \({clip_frames} frames\)"):
        cases_io.check_against([longer], dataset)
    unknown = cases_io.Case(**{**case.__dict__, "clip": "no_such_clip"})
    with pytest.raises(ValueError, match="clip 'no_such_clip' is not in the dataset"):
        cases_io.check_against([unknown], dataset)


def test_a_shipped_constraints_file_becomes_a_non_canonical_case(dataset, examples_dir):
    case = cases_io.case_from_constraints_file(dataset, "06_root_waypoints",
                                               examples_dir / "06_root_waypoints" / "constraints.json")
    assert case.frames == 181 and not case.canonical and case.mode == cases_io.FILE_MODE
    assert case.constraints.frames == (0, 90, 180)
    assert case.caption == "A person is doing a hip hop dance while moving around"
