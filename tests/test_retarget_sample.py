"""The Bandai-Namco sample clips retargeted onto SOMA-30: SOMA's bone lengths, the source's bone directions and
heading, left stays left, grounded feet, locomotion that travels and turns the way its label says."""

import pathlib
import shutil

import numpy as np
import pytest

from t2mjax.files import bvh
from t2mjax.geometry import motion, skeleton
from t2mjax.data import build, retarget
from t2mjax.data.retarget import fidelity, skeleton_map, transfer

SAMPLE = pathlib.Path(__file__).resolve().parents[2] / "shared" / "data" / "bandai-namco-2" / "sample" / "data"
BANDAI_MAP = skeleton_map.SHIPPED_DIR / "bandai-namco-2.skeleton-map.json"


def _content(path):
    return path.name.split("_")[1]


@pytest.fixture(scope="module")
def sample():
    """{file name: (content, joints, placed source joints)} for the 14 sample clips."""
    rig_map = skeleton_map.load_map(BANDAI_MAP)
    clips = {}
    for path in sorted(SAMPLE.glob("*.bvh")):
        joints, rotations, fps = retarget.read_foreign_bvh(path)
        assert fps == 30 and joints.shape == (len(rotations), 30, 3)
        source, _ = transfer.source_motion(bvh.parse_bvh(path), rig_map)
        placed = fidelity.source_on_soma(source, list(bvh.parse_bvh(path).names), rig_map)
        clips[path.name] = (_content(path), joints, placed)
    assert len(clips) == 14
    return clips


def test_bone_lengths_are_soma30s(sample):
    rest = skeleton.bone_lengths(skeleton.rest_joints().astype(np.float64))
    for name, (_, joints, _) in sample.items():
        assert np.abs(skeleton.bone_lengths(joints) - rest).max() < 1e-5, name


def test_bone_directions_follow_the_source(sample):
    bones = fidelity.mapped_bones(skeleton_map.load_map(BANDAI_MAP))
    angles = np.concatenate([fidelity.direction_angles(j, p, bones) for _, j, p in sample.values()])
    mean, spread = np.nanmean(angles, axis=0), np.nanmax(angles, axis=0) - np.nanmin(angles, axis=0)
    # Over time no bone drifts from its source: at most a constant offset, where the rest shapes differ.
    assert spread.max() < 0.05
    fitted = {(s, e) for s, e in bones if skeleton.JOINT_NAMES[s] in ("Hips", "Chest")}
    for column, bone in enumerate(bones):
        assert mean[column] < (25.0 if bone in fitted else 0.01), (bone, mean[column])


@pytest.mark.slow
def test_heading_equals_the_sources_within_2_degrees(sample):
    for name, (_, joints, placed) in sample.items():
        assert np.abs(fidelity.heading_difference(joints, placed)).max() < 2.0, name


def test_left_stays_left(sample):
    hand = {side: skeleton.JOINT_INDEX[f"{side}Hand"] for side in ("Left", "Right")}
    for name, (content, joints, placed) in sample.items():
        ranges = {side: np.ptp(joints[:, index, 1]) for side, index in hand.items()}
        if content.endswith("left-hand"):
            assert ranges["Left"] > 0.3 and ranges["Right"] < 0.1, (name, ranges)
        if content.endswith("right-hand"):
            assert ranges["Right"] > 0.3 and ranges["Left"] < 0.1, (name, ranges)
        # SOMA's LeftHand moves with the source's Hand_L: the same direction from the shoulder, every frame.
        for side in hand:
            arm = joints[:, hand[side]] - joints[:, skeleton.JOINT_INDEX[f"{side}Arm"]]
            source_arm = placed[:, hand[side]] - placed[:, skeleton.JOINT_INDEX[f"{side}Arm"]]
            cos = (arm * source_arm).sum(-1) / np.linalg.norm(arm, axis=-1) / np.linalg.norm(source_arm, axis=-1)
            assert cos.min() > 0.99, (name, side)


def test_feet_are_grounded_and_locomotion_goes_its_way(sample):
    for name, (content, joints, _) in sample.items():
        toes = joints[:, list(skeleton.TOE_JOINTS)]
        speed = np.linalg.norm(np.diff(toes, axis=0), axis=-1) * 30
        assert abs(np.median(toes[:-1, :, 1][speed < 0.15]) - transfer.PLANTED_TOE_HEIGHT) < 1e-6, name
        assert 0.85 < np.median(joints[:, 0, 1]) < 1.1, name
        turn = np.degrees(np.diff(np.unwrap(np.asarray(motion.heading_from_joints(joints))[[0, -1]])))[0]
        travel = np.linalg.norm(joints[-1, 0, [0, 2]] - joints[0, 0, [0, 2]]) / (len(joints) / 30)
        if content == "walk-turn-left":
            assert turn > 60, (name, turn)
        if content == "walk-turn-right":
            assert turn < -60, (name, turn)
        if content in ("walk", "run"):
            assert travel > 0.5 and abs(turn) < 30, (name, travel, turn)
        if "hand" in content:
            assert travel < 0.1, (name, travel)


@pytest.mark.slow
def test_data_build_reads_a_foreign_bvh(tmp_path):
    """`t2mjax data build` finds the shipped map by the file's joint names (captions here from a .txt sidecar)."""
    source = tmp_path / "bandai"
    source.mkdir()
    for name in ("dataset-2_walk_normal_001", "dataset-2_wave-right-hand_normal_001"):
        shutil.copy(SAMPLE / f"{name}.bvh", source)
        (source / f"{name}.txt").write_text("a person moves\n")
    report = build.build_dataset([source], tmp_path / "ds")
    assert report.clips == 2 and report.skipped == []
