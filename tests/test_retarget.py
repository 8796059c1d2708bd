"""Retargeting foreign BVH rigs onto SOMA-30 (docs/RETARGET.md): a rig the tests build against the equivalent
SOMA BVH, and bad input with its named reasons."""

import pathlib

import numpy as np
import pytest
from scipy.spatial.transform import Rotation, Slerp

from t2mjax.files import bvh
from t2mjax.geometry import kinematics, skeleton
from t2mjax.data import records
from t2mjax.data.readers import bvh as bvh_reader
from tests import retarget_rig

KIMODO = pathlib.Path(__file__).resolve().parents[2] / "shared" / "data" / "kimodo-soma30-examples"


def _kimodo_clip(name="08_stylized_text", frames=60):
    with np.load(KIMODO / name / "motion.npz") as data:
        return data["posed_joints"][:frames].astype(np.float64), data["global_rot_mats"][:frames].astype(np.float64)


def _doubled_rate(joints, rotations):
    """The clip at 60 fps: its own frames at even indices, scipy's slerp / lerp midpoints between them."""
    frames = len(joints)
    times = np.arange(2 * frames - 1) / 2.0
    pelvis = np.stack([np.interp(times, np.arange(frames), joints[:, 0, axis]) for axis in range(3)], axis=-1)
    doubled = np.stack([Slerp(np.arange(frames), Rotation.from_matrix(rotations[:, j]))(times).as_matrix()
                        for j in range(skeleton.NUM_JOINTS)], axis=1)
    return pelvis, doubled


def _captioned(path):
    path.with_suffix(".txt").write_text("a person moves\n")
    return path


@pytest.fixture
def rig_pair(tmp_path):
    """(SOMA BVH at 30 fps, the test rig's BVH of the same motion at 60 fps, its map beside it, the orients)."""
    joints, rotations = _kimodo_clip()
    (tmp_path / "soma").mkdir()
    soma_path = _captioned(tmp_path / "soma" / "clip.bvh")
    bvh.write_bvh(soma_path, joints, rotations, fps=30)
    rig_dir = tmp_path / "rig"
    rig_dir.mkdir()
    orients = retarget_rig.joint_orients()
    retarget_rig.write_map(rig_dir / "test-rig.skeleton-map.json", orients)
    pelvis, doubled = _doubled_rate(joints, rotations)
    rig_path = rig_dir / "clip.bvh"
    retarget_rig.write_rig_bvh(rig_path, pelvis, doubled, 60, orients)
    _captioned(rig_path)
    return soma_path, rig_path, orients


def test_test_rig_retargets_to_the_equivalent_soma_motion(rig_pair):
    soma_path, rig_path, _ = rig_pair
    soma = bvh_reader.read_bvh(soma_path)
    rig = bvh_reader.read_bvh(rig_path)
    assert rig.num_frames == soma.num_frames == 60 and rig.fps == 30
    assert np.abs(rig.joints - soma.joints).max() < 1e-3  # metres
    assert np.abs(rig.rotations - soma.rotations).max() < 1e-4
    # The zero pose really is another pose: its bones do not point where SOMA's rest pose has them.
    parsed = bvh.parse_bvh(rig_path)
    rest = skeleton.rest_joints().astype(np.float64)
    rest_bones = (rest[1:] - rest[list(skeleton.PARENTS[1:])]) @ retarget_rig.FILE_FROM_SOMA.T
    zero_bones = parsed.offsets[2:]  # the rig's joints after its world root and pelvis, in SOMA order
    lengths = np.linalg.norm(rest_bones, axis=-1) * np.linalg.norm(zero_bones, axis=-1)
    cos = (rest_bones * zero_bones).sum(-1) / lengths
    assert (cos < 0.5).sum() >= 15


def test_planted_toes_grounding_lifts_a_sunken_clip(rig_pair, tmp_path):
    soma_path, rig_path, orients = rig_pair
    retarget_rig.write_map(rig_path.parent / "test-rig.skeleton-map.json", orients, ground="planted-toes")
    joints = bvh_reader.read_bvh(rig_path).joints
    toes = joints[:, list(skeleton.TOE_JOINTS)]
    speed = np.linalg.norm(np.diff(toes, axis=0), axis=-1) * 30
    planted = toes[:-1, :, 1][speed < 0.15]
    assert planted.size > 10
    assert abs(np.median(planted) - 0.0302) < 1e-4
    # Only heights moved: the same clip, lifted or lowered as a whole.
    soma = bvh_reader.read_bvh(soma_path).joints
    assert np.ptp(joints[..., 1] - soma[..., 1]) < 1e-5
    assert np.abs(joints[..., [0, 2]] - soma[..., [0, 2]]).max() < 1e-3


def _reason(path):
    with pytest.raises(records.ClipSkipped) as raised:
        bvh_reader.read_bvh(path)
    return raised.value.reason, raised.value.detail


def test_an_unmapped_rig_is_named(rig_pair):
    _, rig_path, _ = rig_pair
    (rig_path.parent / "test-rig.skeleton-map.json").unlink()
    reason, detail = _reason(rig_path)
    assert reason == records.UNMAPPED_RIG and "no skeleton map matches" in detail and "pelvis" in detail


def test_a_map_naming_a_joint_the_file_lacks_is_named(rig_pair):
    _, rig_path, _ = rig_pair
    rig_path.write_text(rig_path.read_text().replace("JOINT calf_r", "JOINT shin_r"))
    reason, detail = _reason(rig_path)
    assert reason == records.MAP_MISMATCH and "calf_r" in detail and "test-rig" in detail


def _edit_motion(path, frame_count=None, frame_time=None, nan_frame=None):
    lines = path.read_text().splitlines()
    start = lines.index("MOTION")
    if frame_time is not None:
        lines[start + 2] = f"Frame Time: {frame_time}"
    if nan_frame is not None:
        values = lines[start + 3 + nan_frame].split()
        values[4] = "nan"
        lines[start + 3 + nan_frame] = " ".join(values)
    if frame_count is not None:
        lines = lines[:start + 1] + [f"Frames: {frame_count}"] + lines[start + 2:start + 3 + frame_count]
    path.write_text("\n".join(lines) + "\n")


@pytest.mark.parametrize("which", ["soma", "rig"])
def test_bad_motion_gets_named_reasons(rig_pair, which):
    soma_path, rig_path, _ = rig_pair
    path = soma_path if which == "soma" else rig_path
    original = path.read_text()
    cases = [(dict(frame_time=0), records.BAD_FRAME_TIME, "Frame Time is 0"),
             (dict(frame_count=0), records.TOO_SHORT, "0 frame(s)"),
             (dict(nan_frame=7), records.NON_FINITE, "first frame 7")]
    for edit, reason, words in cases:
        path.write_text(original)
        _edit_motion(path, **edit)
        found, detail = _reason(path)
        assert found == reason and words in detail, (edit, found, detail)


def test_a_60_fps_soma_bvh_reads_as_its_30_fps_frames(rig_pair, tmp_path):
    soma_path, _, _ = rig_pair
    joints, rotations = _kimodo_clip()
    pelvis, doubled = _doubled_rate(joints, rotations)
    fast = _captioned(tmp_path / "soma" / "fast.bvh")
    doubled_joints = np.asarray(kinematics.joints_from_rotations(doubled, pelvis, skeleton.rest_joints()), np.float64)
    bvh.write_bvh(fast, doubled_joints, doubled, fps=60)
    clip, reference = bvh_reader.read_bvh(fast), bvh_reader.read_bvh(soma_path)
    assert clip.num_frames == reference.num_frames == 60
    assert np.abs(clip.joints - reference.joints).max() < 1e-3
