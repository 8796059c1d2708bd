"""The Bandai-Namco-2 corpus layer: read as a folder, in its repository layout and as a tar.xz archive; labels
kept in the index, captions from them, mirrored labels, and the files' own actor groups.

The motion of these test corpora is SOMA-30 BVH written from a shared clip under corpus file names, so the
corpus layer is tested apart from the retargeting of the real rig (tests of the shared sample files are in
tests/test_data_corpus_sample.py).
"""

import json
import shutil
import tarfile

import numpy as np
import pytest

from t2mjax.files import bvh
from t2mjax.data import build, label_captions, records, store
from t2mjax.data.readers import bandai
from tests.conftest import SHARED

SAMPLE = SHARED / "data" / "bandai-namco-2" / "sample"
CORPUS_DIR = "Bandai-Namco-Research-Motiondataset-2"
CLIPS = (("walk", "normal", 1), ("wave-left-hand", "elderly", 1), ("run", "youthful", 2))
FRAMES = 40
BATCH = 4


def _write_corpus(folder, examples_dir, clips=CLIPS):
    """A corpus folder (cfg/ copied from the sample, data/ of SOMA BVH + label JSON) of `clips`."""
    (folder / "cfg").mkdir(parents=True)
    for path in (SAMPLE / "cfg").iterdir():
        shutil.copyfile(path, folder / "cfg" / path.name)  # contents only: the sample is read-only
    (folder / "data").mkdir()
    data = np.load(examples_dir / "05_root_path" / "motion.npz")
    for index, (content, style, take) in enumerate(clips):
        start = 10 * index  # different motion per clip
        stem = f"dataset-2_{content}_{style}_{take:03d}"
        bvh.write_bvh(folder / "data" / f"{stem}.bvh", data["posed_joints"][start:start + FRAMES],
                      data["global_rot_mats"][start:start + FRAMES], units="cm")
        labels = {"content": label_captions.DEFAULT_CONTENTS.index(content),
                  "style": label_captions.DEFAULT_STYLES.index(style)}
        (folder / "data" / f"{stem}.json").write_text(json.dumps(labels))
    return folder


@pytest.fixture(scope="module")
def layouts(examples_dir, tmp_path_factory):
    """The same corpus as a folder, inside a repository and as a .tar.xz archive: {layout: SRC path}."""
    root = tmp_path_factory.mktemp("corpus")
    folder = _write_corpus(root / CORPUS_DIR, examples_dir)
    repository = root / "Bandai-Namco-Research-Motiondataset"
    shutil.copytree(folder, repository / "dataset" / CORPUS_DIR)
    (repository / "README.md").write_text("the public repository's readme\n")
    archive = root / f"{CORPUS_DIR}.tar.xz"
    with tarfile.open(archive, "w:xz") as stream:
        stream.add(folder, arcname=CORPUS_DIR)
    return {"folder": folder, "repository": repository, "archive": archive}


@pytest.fixture(scope="module")
def built(layouts, tmp_path_factory):
    out = tmp_path_factory.mktemp("built")
    return {name: (build.build_dataset([src], out / name, batch_size=BATCH), store.MotionDataset(out / name))
            for name, src in layouts.items()}


@pytest.mark.slow
def test_every_layout_builds_the_same_dataset(built, layouts):
    expected_ids = sorted(f"bandai-namco-2/dataset-2_{c}_{s}_{t:03d}" for c, s, t in CLIPS)
    reference = None
    for name, (report, dataset) in built.items():
        assert report.skipped == [] and report.clips == len(CLIPS), (name, report.summary_lines())
        assert sorted(clip["id"] for clip in dataset.clips) == expected_ids, name
        seen = {clip["id"]: (clip["labels"], clip["captions"], clip["split"],
                             np.asarray(dataset.features(position)))
                for position, clip in enumerate(dataset.clips)}
        if reference is None:
            reference = seen
            continue
        for clip_id, (labels, captions, split, features) in seen.items():
            assert (labels, captions, split) == reference[clip_id][:3], (name, clip_id)
            np.testing.assert_array_equal(features, reference[clip_id][3])
    archive_sources = {clip["source"] for clip in built["archive"][1].clips}
    assert all(source.startswith(str(layouts["archive"]) + "/" + CORPUS_DIR + "/data/") for source in archive_sources)


def test_labels_and_captions_are_kept_in_the_index(built):
    _, dataset = built["folder"]
    for clip in dataset.clips:
        content, style, take = clip["id"].split("/")[1].removeprefix("dataset-2_").split("_")
        labels = clip["labels"]
        assert (labels["content"], labels["style"], labels["take"]) == (content, style, int(take))
        assert labels["actor"] == bandai.ACTOR_OF_STYLE[style] and labels["corpus"] == "bandai-namco-2"
        assert len(labels["hips_offset"]) == 3  # the written SOMA file's Hips joint
        texts = [c["text"] for c in clip["captions"]]
        assert tuple(texts) == label_captions.captions_for(content, style)
        assert all((c["start"], c["end"]) == (0, clip["frames"]) for c in clip["captions"])
    cells = dataset.index["summary"]["label_cells"]
    assert cells == {"walk": {"normal": 1}, "wave-left-hand": {"elderly": 1}, "run": {"youthful": 1}}


def test_mirrored_copies_carry_mirrored_labels_and_captions(layouts, tmp_path):
    build.build_dataset([layouts["folder"]], tmp_path / "ds", mirror_clips=True, batch_size=BATCH)
    clips = {clip["id"]: clip for clip in store.MotionDataset(tmp_path / "ds").clips}
    mirrored = clips["bandai-namco-2/dataset-2_wave-left-hand_elderly_001@mirror"]
    assert mirrored["labels"]["content"] == "wave-right-hand" and mirrored["labels"]["take"] == 1
    assert tuple(c["text"] for c in mirrored["captions"]) == label_captions.captions_for("wave-right-hand", "elderly")


def test_a_rebuild_reuses_clips_and_keeps_their_labels(layouts, tmp_path):
    build.build_dataset([layouts["folder"]], tmp_path / "ds", batch_size=BATCH)
    again = build.build_dataset([layouts["folder"]], tmp_path / "ds", batch_size=BATCH)
    assert again.encoded == [] and len(again.reused) == len(CLIPS)
    assert all(clip["labels"]["corpus"] == "bandai-namco-2" for clip in store.MotionDataset(tmp_path / "ds").clips)


def test_label_json_that_disagrees_with_the_name_is_skipped(examples_dir, tmp_path):
    folder = _write_corpus(tmp_path / "corpus", examples_dir, CLIPS[:2])
    (folder / "data" / "dataset-2_walk_normal_001.json").write_text(json.dumps({"content": 3, "style": 5}))
    (folder / "data" / "dataset-2_walk_sleepy_001.bvh").write_text("not read: the name is checked first")
    report = build.build_dataset([folder], tmp_path / "ds", batch_size=BATCH)
    reasons = {entry["source"].rsplit("/", 1)[1]: (entry["reason"], entry["detail"]) for entry in report.skipped}
    assert reasons["dataset-2_walk_normal_001.bvh"][0] == records.BAD_META
    assert "('run', 'normal')" in reasons["dataset-2_walk_normal_001.bvh"][1]
    assert reasons["dataset-2_walk_sleepy_001.bvh"][0] == records.BAD_META
    assert "style 'sleepy'" in reasons["dataset-2_walk_sleepy_001.bvh"][1]
    assert report.clips == 1


def test_a_damaged_archive_is_skipped_as_unreadable(tmp_path):
    archive = tmp_path / "corpus.tar.xz"
    archive.write_bytes(b"\xfd7zXZ\x00 not really xz")
    report = build.build_dataset([archive], tmp_path / "ds")
    assert [(e["source"], e["reason"]) for e in report.skipped] == [(str(archive), records.UNREADABLE)]


def test_the_sample_files_hips_offsets_split_by_actor_style_group():
    """The three actors are told apart by the Hips OFFSET (the corpus README); the groups are the style groups."""
    groups = {}
    for path in sorted((SAMPLE / "data").glob("*.bvh")):
        style = bandai.read_labels(path)["style"]
        groups.setdefault(tuple(bandai.hips_offset(bvh.parse_bvh(path))), set()).add(style)
    assert len(groups) == 3
    for styles in groups.values():
        actors = {bandai.ACTOR_OF_STYLE[style] for style in styles}
        assert len(actors) == 1 and styles <= set(bandai.ACTOR_STYLES[actors.pop()])


def test_the_actor_split_from_the_command_line(layouts, tmp_path):
    from t2mjax import cli

    out = tmp_path / "ds"
    assert cli.main(["data", "build", str(layouts["folder"]), "--out", str(out), "--split", "actors",
                     "--held-out-actor", "1", "--batch-size", str(BATCH), "--quiet"]) == 0
    splits = {clip["labels"]["style"]: clip["split"] for clip in store.MotionDataset(out).clips}
    assert splits["normal"] == "test"  # actor 1: masculine, normal
    assert splits["elderly"] != "test" and splits["youthful"] != "test"
