"""Bad inputs: each source is skipped with its named reason in the build report and the index, never dropped
silently; --strict turns any of them into an error before anything is written."""

import json

import numpy as np
import pytest

from t2mjax.files import bvh
from t2mjax import cli
from t2mjax.geometry import skeleton
from t2mjax.data import build, records, store


def _features(frames, rng):
    return rng.normal(size=(frames, 369)).astype(np.float32)


def _kimodo_folder(folder, joints, rotations, meta):
    folder.mkdir(parents=True)
    np.savez(folder / "motion.npz", posed_joints=joints, global_rot_mats=rotations)
    (folder / "meta.json").write_text(meta if isinstance(meta, str) else json.dumps(meta))


@pytest.fixture(scope="module")
def bad_tree(examples_dir, tmp_path_factory):
    """A folder holding one good clip and one source per rule broken; returns (root, {source name: reason})."""
    rng = np.random.default_rng(0)
    root = tmp_path_factory.mktemp("bad") / "inputs"
    root.mkdir()
    clip = np.load(examples_dir / "08_stylized_text" / "motion.npz")
    joints, rotations = clip["posed_joints"][:20], clip["global_rot_mats"][:20]
    expected = {}

    np.save(root / "good.npy", _features(30, rng))
    (root / "good.txt").write_text("a person walks\n")

    (root / "corrupt.npz").write_bytes(b"PK\x03\x04 this is not a zip archive")
    (root / "corrupt.txt").write_text("a person walks\n")
    expected["corrupt.npz"] = records.UNREADABLE

    np.savez(root / "joints22.npz", posed_joints=joints[:, :22], global_rot_mats=rotations[:, :22])
    (root / "joints22.txt").write_text("a person walks\n")
    expected["joints22.npz"] = records.WRONG_JOINT_COUNT

    nan_joints = joints.copy()
    nan_joints[5:7, 3] = np.nan
    _kimodo_folder(root / "nan_frames", nan_joints, rotations, {"text": "a person walks"})
    expected["nan_frames"] = records.NON_FINITE

    _kimodo_folder(root / "empty_caption", joints, rotations, {"text": "   "})
    expected["empty_caption"] = records.EMPTY_CAPTION

    _kimodo_folder(root / "bad_json", joints, rotations, "{ not json")
    expected["bad_json"] = records.UNREADABLE

    _kimodo_folder(root / "caption_number", joints, rotations, {"text": 5})
    expected["caption_number"] = records.BAD_META

    _kimodo_folder(root / "bad_durations", joints, rotations, {"texts": ["walk", "run"], "durations": [2.0, 3.0]})
    expected["bad_durations"] = records.BAD_SEGMENTS

    sheared = rotations.copy()
    sheared[4, 10] *= 1.5
    _kimodo_folder(root / "sheared", joints, sheared, {"text": "a person walks"})
    expected["sheared"] = records.NOT_ROTATIONS

    np.savez(root / "no_rotations.npz", posed_joints=joints)
    (root / "no_rotations.txt").write_text("a person walks\n")
    expected["no_rotations.npz"] = records.MISSING_KEY

    np.save(root / "uncaptioned.npy", _features(30, rng))
    expected["uncaptioned.npy"] = records.MISSING_CAPTION

    np.save(root / "width100.npy", rng.normal(size=(30, 100)).astype(np.float32))
    (root / "width100.txt").write_text("a person walks\n")
    expected["width100.npy"] = records.WRONG_FEATURE_WIDTH

    np.save(root / "one_frame.npy", _features(1, rng))
    (root / "one_frame.txt").write_text("a person walks\n")
    expected["one_frame.npy"] = records.TOO_SHORT

    bvh.write_bvh(root / "renamed.bvh", joints, rotations)
    text = (root / "renamed.bvh").read_text().replace("JOINT LeftEye", "JOINT LeftEyeball")
    (root / "renamed.bvh").write_text(text)
    (root / "renamed.txt").write_text("a person walks\n")
    expected["renamed.bvh"] = records.UNMAPPED_RIG  # not all somaskel30 names, and no skeleton map matches

    bvh.write_bvh(root / "slow.bvh", joints, rotations, fps=20)  # faster files are resampled, slower ones not
    (root / "slow.txt").write_text("a person walks\n")
    expected["slow.bvh"] = records.WRONG_FPS

    bvh.write_bvh(root / "inches.bvh", joints * 39.37, rotations, tolerance_m=None,
                  rest_joints=skeleton.rest_joints() * 39.37)
    (root / "inches.txt").write_text("a person walks\n")
    expected["inches.bvh"] = records.UNKNOWN_UNITS

    (root / "truncated.bvh").write_text("HIERARCHY\nROOT Hips\n{\n")
    (root / "truncated.txt").write_text("a person walks\n")
    expected["truncated.bvh"] = records.UNREADABLE
    return root, expected


def _reasons_by_source(skipped, root):
    return {entry["source"].removeprefix(str(root) + "/"): entry["reason"] for entry in skipped}


def test_each_bad_input_is_reported_with_its_reason(bad_tree, tmp_path):
    root, expected = bad_tree
    report = build.build_dataset([root], tmp_path / "ds")
    assert _reasons_by_source(report.skipped, root) == expected
    assert report.clips == 1 and report.encoded == ["inputs/good"]
    for entry in report.skipped:  # the detail says what was found
        assert entry["detail"] and entry["reason"] in records.REASONS
    nan_entry = next(e for e in report.skipped if e["source"].endswith("nan_frames"))
    assert "first frame 5" in nan_entry["detail"]
    index = store.read_index(tmp_path / "ds")
    assert _reasons_by_source(index["skipped"], root) == expected and index["summary"]["skipped"] == len(expected)
    lines = "\n".join(report.summary_lines())
    for name, reason in expected.items():
        assert f"{name}: {reason}: " in lines


def test_strict_fails_and_writes_nothing(bad_tree, tmp_path, capsys):
    root, expected = bad_tree
    with pytest.raises(build.DataBuildError, match="--strict: 16 source") as raised:
        build.build_dataset([root], tmp_path / "strict", strict=True)
    for reason in set(expected.values()):
        assert reason in str(raised.value)
    assert not (tmp_path / "strict").exists()
    assert cli.main(["data", "build", str(root), "--out", str(tmp_path / "strict"), "--strict", "--quiet"]) == 1
    assert "unmapped-rig" in capsys.readouterr().err
    good = build.build_dataset([root / "good.npy"], tmp_path / "strict_good", strict=True)
    assert good.clips == 1 and good.skipped == []


def test_duplicates_mixed_kinds_and_splits(bad_tree, tmp_path):
    root, _ = bad_tree
    tree = tmp_path / "HumanML3D"
    (tree / "new_joint_vecs").mkdir(parents=True)
    (tree / "texts").mkdir()
    for name in ("000001", "000002"):
        np.save(tree / "new_joint_vecs" / f"{name}.npy", np.ones((40, 263), np.float32))
        (tree / "texts" / f"{name}.txt").write_text("a man walks#a/DET man/NOUN walk/VERB#0.0#0.0\n")
    (tree / "train.txt").write_text("000001\n")
    report = build.build_dataset([root / "good.npy", root / "good.npy", tree], tmp_path / "ds")
    reasons = [(e["source"], e["reason"]) for e in report.skipped]
    assert (str(root / "good.npy"), records.DUPLICATE_ID) in reasons
    assert (str(tree / "new_joint_vecs" / "000002.npy"), records.NOT_IN_SPLIT) in reasons
    assert (str(tree), records.MIXED_KINDS) in reasons and report.kind == "soma369" and report.clips == 1


def test_output_folder_that_is_not_a_dataset_is_left_alone(tmp_path):
    (tmp_path / "taken").mkdir()
    (tmp_path / "taken" / "notes.txt").write_text("mine")
    with pytest.raises(build.DataBuildError, match="non-empty folder without index.json"):
        build.build_dataset([tmp_path / "nothing"], tmp_path / "taken")
    assert (tmp_path / "taken" / "notes.txt").read_text() == "mine"


def test_a_dataset_inside_its_source_folder_is_not_read_as_a_source(tmp_path):
    np.save(tmp_path / "walk.npy", _features(30, np.random.default_rng(1)))
    (tmp_path / "walk.txt").write_text("a person walks\n")
    first = build.build_dataset([tmp_path], tmp_path / "built")
    second = build.build_dataset([tmp_path], tmp_path / "built")
    assert first.clips == second.clips == 1 and second.skipped == [] and len(second.reused) == 1
