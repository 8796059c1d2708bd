"""Built datasets from the shared clips, from BVH files of them and from a HumanML3D-layout tree: the same clips
come back; incremental rebuilds; mirrored copies; stats; the CLI."""

import json
import shutil

import jax
import numpy as np
import pytest

from t2mjax.files import bvh
from t2mjax import cli
from t2mjax.geometry import motion
from t2mjax.data import build, mirror, store
from tests.conftest import CLIP_NAMES

BATCH = 4  # small encoding batches: the tests build few clips per padded length
features_to_joints = jax.jit(motion.features_to_joints)


def _meta(examples_dir, name):
    return json.loads((examples_dir / name / "meta.json").read_text())


def _expected_segments(meta, frames):
    if "text" in meta:
        return [(meta["text"], 0, frames)]
    ends = np.round(np.cumsum(meta["durations"]) * 30).astype(int)
    starts = [0] + ends[:-1].tolist()
    return list(zip(meta["texts"], starts, [*ends[:-1].tolist(), frames]))


def _by_id(dataset):
    return {clip["id"]: (position, clip) for position, clip in enumerate(dataset.clips)}


@pytest.fixture(scope="module")
def copied(examples_dir, tmp_path_factory):
    """A copy of the 8 clip folders (so one can be edited) and its first build."""
    root = tmp_path_factory.mktemp("src") / "clips"
    for name in CLIP_NAMES:
        shutil.copytree(examples_dir / name, root / name)
    out = tmp_path_factory.mktemp("built") / "ds"
    report = build.build_dataset([root], out, batch_size=BATCH)
    return root, out, report


def _assert_same_clips(dataset, examples_dir, prefix):
    clips = _by_id(dataset)
    assert sorted(clips) == [f"{prefix}/{name}" for name in CLIP_NAMES]
    for name in CLIP_NAMES:
        position, clip = clips[f"{prefix}/{name}"]
        original = np.load(examples_dir / name / "motion.npz")["posed_joints"]
        features = np.asarray(dataset.features(position))
        assert features.shape == (len(original), 369) and clip["frames"] == len(original)
        np.testing.assert_allclose(np.asarray(features_to_joints(features)), original, atol=1e-3, rtol=0,
                                   err_msg=name)
        got = [(c["text"], c["start"], c["end"]) for c in clip["captions"]]
        assert got == _expected_segments(_meta(examples_dir, name), len(original)), name


@pytest.mark.slow
def test_shared_clips_come_back(copied, examples_dir):
    root, out, report = copied
    dataset = store.MotionDataset(out)
    _assert_same_clips(dataset, examples_dir, "clips")
    assert report.clips == 8 and report.encoded == [f"clips/{n}" for n in CLIP_NAMES] and report.skipped == []
    assert report.frames == sum(c["frames"] for c in dataset.clips)
    np.testing.assert_allclose(report.hours, report.frames / 30 / 3600)
    multi = _by_id(dataset)["clips/02_multi_text_prompt"][1]
    assert [(c["start"], c["end"]) for c in multi["captions"]] == [(0, 106), (106, 227)]
    entry = _by_id(dataset)["clips/05_root_path"][1]
    assert entry["source"] == str(root / "05_root_path") and entry["files"] == ["motion.npz", "meta.json"]
    assert entry["sha256"] == build.hash_files([root / "05_root_path" / f for f in entry["files"]])
    assert {c["split"] for c in dataset.clips} <= set(store.SPLITS)


@pytest.mark.slow
def test_built_features_are_encode_features(copied, examples_dir):
    dataset = store.MotionDataset(copied[1])
    encode = jax.jit(motion.encode_features)
    for name in ("04_ee_constraint", "05_root_path"):
        data = np.load(examples_dir / name / "motion.npz")
        expected = np.asarray(encode(data["posed_joints"], data["global_rot_mats"]))
        position = dataset.position(f"clips/{name}")
        np.testing.assert_allclose(dataset.features(position), expected, atol=1e-4, rtol=0, err_msg=name)


@pytest.mark.slow
def test_second_build_re_encodes_only_the_changed_source(copied):
    root, out, _ = copied
    before = {p.name: p.stat().st_mtime_ns for p in (out / store.ARRAYS_DIR).glob("*.npy")}
    unchanged = build.build_dataset([root], out, batch_size=BATCH)
    assert unchanged.encoded == [] and len(unchanged.reused) == 8
    meta_path = root / "06_root_waypoints" / "meta.json"
    original = meta_path.read_text()
    meta = json.loads(original)
    meta["text"] = "A person dances hip hop while moving around"
    try:
        meta_path.write_text(json.dumps(meta))
        changed = build.build_dataset([root], out, batch_size=BATCH)
        assert changed.encoded == ["clips/06_root_waypoints"] and len(changed.reused) == 7
        after = {p.name: p.stat().st_mtime_ns for p in (out / store.ARRAYS_DIR).glob("*.npy")}
        assert len(after) == 8 and len(set(after) - set(before)) == 1  # one new array, the stale one removed
        assert all(after[name] == before[name] for name in set(after) & set(before))
        dataset = store.MotionDataset(out)
        assert _by_id(dataset)["clips/06_root_waypoints"][1]["captions"][0]["text"] == meta["text"]
    finally:  # the module's other tests read this build: the shared caption comes back
        meta_path.write_text(original)
        assert build.build_dataset([root], out, batch_size=BATCH).encoded == ["clips/06_root_waypoints"]


@pytest.mark.slow
def test_bvh_files_of_the_shared_clips_come_back(examples_dir, tmp_path):
    folder = tmp_path / "bvh"
    folder.mkdir()
    for index, name in enumerate(CLIP_NAMES):
        data = np.load(examples_dir / name / "motion.npz")
        units = "cm" if index % 2 else "m"  # both units are read back
        bvh.write_bvh(folder / f"{name}.bvh", data["posed_joints"], data["global_rot_mats"], units=units)
        shutil.copy(examples_dir / name / "meta.json", folder / f"{name}.json")
    report = build.build_dataset([folder], tmp_path / "ds", batch_size=BATCH)
    assert report.skipped == [] and report.clips == 8
    _assert_same_clips(store.MotionDataset(tmp_path / "ds"), examples_dir, "bvh")


def _humanml3d_tree(root, rng):
    """4 clips of random 263-d features with HumanML3D-style texts and split files."""
    (root / "new_joint_vecs").mkdir(parents=True)
    (root / "texts").mkdir()
    lengths = {"000001": 40, "000002": 64, "M000001": 40, "000003": 90}
    texts = {
        "000001": ["a man walks forward.#a/DET man/NOUN walk/VERB forward/ADV#0.0#0.0",
                   "someone strolls ahead#someone/PRON stroll/VERB ahead/ADV#0.0#0.0"],
        "000002": ["a person jumps#a/DET person/NOUN jump/VERB#0.0#0.0",
                   "then the person sits down#the/DET person/NOUN sit/VERB down/ADV#1.0#2.5"],
        "M000001": ["a man walks forward.#a/DET man/NOUN walk/VERB forward/ADV#0.0#0.0"],
        "000003": ["a person turns around#a/DET person/NOUN turn/VERB around/ADV#nan#nan"],
    }
    features = {}
    for name, frames in lengths.items():
        features[name] = rng.normal(size=(frames, 263)).astype(np.float32)
        np.save(root / "new_joint_vecs" / f"{name}.npy", features[name])
        (root / "texts" / f"{name}.txt").write_text("\n".join(texts[name]) + "\n")
    (root / "train.txt").write_text("000001\nM000001\n000003\n")
    (root / "val.txt").write_text("000002\n")
    (root / "test.txt").write_text("")
    np.save(root / "Mean.npy", np.full(263, 0.5, np.float32))
    np.save(root / "Std.npy", np.full(263, 2.0, np.float32))
    return features


def test_humanml3d_tree_comes_back(tmp_path):
    features = _humanml3d_tree(tmp_path / "HumanML3D", np.random.default_rng(0))
    report = build.build_dataset([tmp_path / "HumanML3D"], tmp_path / "ds", mirror_clips=True)
    assert report.kind == "hml263" and report.clips == 4 and report.skipped == []
    assert any("not mirrored" in note for note in report.notes)
    dataset = store.MotionDataset(tmp_path / "ds")
    clips = _by_id(dataset)
    for name, array in features.items():
        position, clip = clips[f"HumanML3D/{name}"]
        np.testing.assert_array_equal(dataset.features(position), array)
        assert clip["fps"] == 20.0
    assert {n: c["split"] for n, (_, c) in clips.items()} == {
        "HumanML3D/000001": "train", "HumanML3D/000002": "val", "HumanML3D/M000001": "train",
        "HumanML3D/000003": "train"}
    segments = [(c["text"], c["start"], c["end"], c["tokens"]) for c in clips["HumanML3D/000002"][1]["captions"]]
    assert segments == [("a person jumps", 0, 64, "a/DET person/NOUN jump/VERB"),
                        ("then the person sits down", 20, 50, "the/DET person/NOUN sit/VERB down/ADV")]
    assert [(c["start"], c["end"]) for c in clips["HumanML3D/000003"][1]["captions"]] == [(0, 90)]  # nan#nan
    stats = dataset.stats()
    np.testing.assert_array_equal(stats["Mean"], 0.5)
    np.testing.assert_array_equal(stats["Std"], 2.0)


@pytest.mark.slow
def test_mirrored_copies_and_bones_stats(copied, tmp_path):
    root, _, _ = copied
    report = build.build_dataset([root], tmp_path / "mirrored", mirror_clips=True, batch_size=BATCH)
    assert report.clips == 16
    dataset = store.MotionDataset(tmp_path / "mirrored")
    clips = _by_id(dataset)
    for name in CLIP_NAMES:
        base_position, base = clips[f"clips/{name}"]
        position, copy = clips[f"clips/{name}{build.MIRROR_SUFFIX}"]
        assert copy["mirror_of"] == base["id"] and copy["split"] == base["split"]
        np.testing.assert_array_equal(dataset.features(position),
                                      mirror.mirror_features(dataset.features(base_position)))
        assert [c["text"] for c in copy["captions"]] == [mirror.mirror_caption(c["text"]) for c in base["captions"]]
    assert clips["clips/04_ee_constraint@mirror"][1]["captions"][0]["text"].endswith("to the right side")
    # bones_stats over the train split (originals and mirrors), in the published layout.
    stats = dataset.stats()
    train = np.concatenate([dataset.features(p) for p in dataset.positions("train")]).astype(np.float64)
    assert stats["ActiveDims"].shape == (310,) and stats["ConstFill"].shape == (59,)
    assert {0, 2} <= set(stats["ActiveDims"].tolist())
    np.testing.assert_allclose(stats["Mean"], train.mean(0)[stats["ActiveDims"]], atol=1e-5, rtol=1e-5)
    np.testing.assert_allclose(stats["Std"], train.std(0)[stats["ActiveDims"]], atol=1e-5, rtol=1e-5)
    inactive = np.setdiff1d(np.arange(369), stats["ActiveDims"])
    np.testing.assert_allclose(stats["ConstFill"], train.mean(0)[inactive], atol=1e-5, rtol=1e-5)
    velocities = np.arange(369)[motion.VELOCITIES]
    assert set(inactive.tolist()) <= set(velocities.tolist())  # only joint velocities go inactive
    active_velocities = np.intersect1d(stats["ActiveDims"], velocities)
    assert train.std(0)[inactive].max() <= train.std(0)[active_velocities].min() + 1e-6  # the quietest ones


@pytest.mark.slow
def test_cli_build_and_info(copied, tmp_path, capsys):
    root, _, _ = copied
    out = tmp_path / "cli"
    assert cli.main(["data", "build", str(root / "01_single_text_prompt"), str(root / "08_stylized_text"),
                     "--out", str(out), "--quiet", "--batch-size", "2"]) == 0
    printed = capsys.readouterr().out
    assert "2 clips (soma369)" in printed and "2 sources read and encoded" in printed
    assert cli.main(["data", "info", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "2 clips (soma369, 30 fps), 271 frames" in printed and "skipped: 0" in printed
    assert cli.main(["data", "info", str(tmp_path)]) == 1
    assert "no index.json" in capsys.readouterr().err
