"""Real corpus files (3 of the shared sample): a tiny .tar.xz and a tiny repository layout build the same
labelled, retargeted dataset; a Bandai clip that no skeleton map matches is skipped as an unmapped rig
(issue 32 item 16: the reason must say what is wrong, not `unreadable`)."""

import json
import shutil
import tarfile

import numpy as np
import pytest

from t2mjax.data import build, label_captions, records, store
from tests.conftest import SHARED

SAMPLE = SHARED / "data" / "bandai-namco-2" / "sample"
CORPUS_DIR = "Bandai-Namco-Research-Motiondataset-2"
STEMS = ("dataset-2_run_active_003", "dataset-2_wave-right-hand_normal_001", "dataset-2_walk_youthful_002")


def _corpus(folder, stems=STEMS):
    for sub in ("cfg", "data"):
        (folder / sub).mkdir(parents=True)
    for path in (SAMPLE / "cfg").iterdir():
        shutil.copyfile(path, folder / "cfg" / path.name)
    for stem in stems:
        for suffix in (".bvh", ".json"):
            shutil.copyfile(SAMPLE / "data" / f"{stem}{suffix}", folder / "data" / f"{stem}{suffix}")
    return folder


def _frames(bvh_path):
    for line in bvh_path.read_text().splitlines():
        if line.startswith("Frames:"):
            return int(line.split()[1])
    raise AssertionError(bvh_path)


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    root = tmp_path_factory.mktemp("sample")
    folder = _corpus(root / "unpacked" / CORPUS_DIR)
    archive = root / f"{CORPUS_DIR}.tar.xz"
    with tarfile.open(archive, "w:xz") as stream:
        stream.add(folder, arcname=CORPUS_DIR)
    repository = root / "Bandai-Namco-Research-Motiondataset"
    _corpus(repository / "dataset" / CORPUS_DIR)
    return {name: (build.build_dataset([src], root / f"out-{name}", batch_size=4),
                   store.MotionDataset(root / f"out-{name}"))
            for name, src in (("archive", archive), ("repository", repository))}


@pytest.mark.slow
def test_both_layouts_build_the_same_labelled_clips(built):
    first = None
    for name, (report, dataset) in built.items():
        assert report.skipped == [] and report.clips == len(STEMS), (name, report.summary_lines())
        clips = {clip["id"]: (position, clip) for position, clip in enumerate(dataset.clips)}
        assert sorted(clips) == sorted(f"bandai-namco-2/{stem}" for stem in STEMS)
        for stem in STEMS:
            position, clip = clips[f"bandai-namco-2/{stem}"]
            content, style, take = stem.removeprefix("dataset-2_").split("_")
            assert clip["frames"] == _frames(SAMPLE / "data" / f"{stem}.bvh")  # 30 fps in, 30 fps out
            assert (clip["labels"]["content"], clip["labels"]["style"], clip["labels"]["take"]) == (
                content, style, int(take))
            assert tuple(c["text"] for c in clip["captions"]) == label_captions.captions_for(content, style)
            assert np.isfinite(np.asarray(dataset.features(position))).all()
        snapshot = {k: (c["labels"], c["split"], np.asarray(dataset.features(p))) for k, (p, c) in clips.items()}
        if first is None:
            first = snapshot
            continue
        for clip_id, (labels, split, features) in snapshot.items():
            assert (labels, split) == first[clip_id][:2]
            np.testing.assert_array_equal(features, first[clip_id][2])


@pytest.mark.slow
def test_actor_groups_of_the_sample_clips(built):
    _, dataset = built["archive"]
    actors = {clip["labels"]["style"]: clip["labels"]["actor"] for clip in dataset.clips}
    assert actors == {"active": 0, "normal": 1, "youthful": 2}


def test_bandai_clips_of_unknown_rigs_get_the_reason_that_is_true(tmp_path):
    folder = _corpus(tmp_path / "corpus", STEMS[:1])
    text = (SAMPLE / "data" / f"{STEMS[0]}.bvh").read_text()
    variants = {"dataset-2_run_normal_001": text.replace("JOINT ", "JOINT rig:").replace("ROOT ", "ROOT rig:"),
                "dataset-2_run_normal_002": text.replace("UpperArm_L", "Arm_Upper_L")}
    for stem, variant in variants.items():
        (folder / "data" / f"{stem}.bvh").write_text(variant)
        (folder / "data" / f"{stem}.json").write_text(json.dumps({"content": 3, "style": 5}))
    report = build.build_dataset([folder], tmp_path / "ds", batch_size=4)
    reasons = {e["source"].rsplit("/", 1)[1]: (e["reason"], e["detail"]) for e in report.skipped}
    assert reasons["dataset-2_run_normal_001.bvh"][0] == records.UNMAPPED_RIG  # every joint renamed
    assert reasons["dataset-2_run_normal_002.bvh"][0] == records.MAP_MISMATCH  # one joint renamed
    assert "UpperArm_L" in reasons["dataset-2_run_normal_002.bvh"][1]
    assert len(reasons) == 2 and report.clips == 1
