"""BVH export: written text checked structurally and against scipy's Euler angles, and a round trip through
read_bvh against the shared clips' posed_joints (which are forward kinematics of the rest offsets and
global_rot_mats to 6e-7 m, so 1 mm is a loose bound)."""

import re

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from t2mjax.files import bvh
from t2mjax.geometry import skeleton
from tests.conftest import CLIP_NAMES, EXAMPLES

PARENTS = np.array(skeleton.PARENTS)
LEAVES = sorted(set(range(skeleton.NUM_JOINTS)) - set(skeleton.PARENTS))


def load_clip(name):
    data = np.load(EXAMPLES / name / "motion.npz")
    return data["posed_joints"].astype(np.float64), data["global_rot_mats"].astype(np.float64)


def shared_rest_offsets():
    rest = np.load(EXAMPLES / "somaskel30_rest_joints.npy").astype(np.float64)
    offsets = rest.copy()
    offsets[1:] -= rest[PARENTS[1:]]
    return offsets


def parse_text(path):
    """Independent structural reading: joint names, parents from brace nesting, offsets, channel counts,
    End Site owners, and the MOTION block as an array."""
    text = open(path).read()
    hierarchy, motion = text.split("MOTION\n")
    names, parents, offsets, channel_counts, end_site_owners = [], [], [], [], []
    stack = []  # joint index per open brace, None for an End Site
    pending = None
    for line in hierarchy.splitlines()[1:]:
        words = line.split()
        if words[0] in ("ROOT", "JOINT"):
            pending = words[1]
        elif words[:2] == ["End", "Site"]:
            pending = "End Site"
        elif words[0] == "{":
            if pending == "End Site":
                end_site_owners.append(stack[-1])
                stack.append(None)
            else:
                parents.append(stack[-1] if stack else -1)
                names.append(pending)
                stack.append(len(names) - 1)
        elif words[0] == "}":
            stack.pop()
        elif words[0] == "OFFSET" and stack[-1] is not None:
            offsets.append([float(v) for v in words[1:]])
        elif words[0] == "CHANNELS":
            channel_counts.append((int(words[1]), words[2:]))
    lines = motion.splitlines()
    frames = int(re.fullmatch(r"Frames: (\d+)", lines[0]).group(1))
    frame_time = float(re.fullmatch(r"Frame Time: (\S+)", lines[1]).group(1))
    values = np.array([[float(v) for v in line.split()] for line in lines[2:]])
    return names, parents, np.array(offsets), channel_counts, end_site_owners, frames, frame_time, values


def test_packaged_rest_pose_is_the_shared_one():
    np.testing.assert_array_equal(skeleton.rest_joints(), np.load(EXAMPLES / "somaskel30_rest_joints.npy"))


@pytest.mark.parametrize("units,scale", [("m", 1.0), ("cm", 100.0)])
def test_written_text_structure_and_angles(tmp_path, units, scale):
    joints, rotations = load_clip("06_root_waypoints")
    path = tmp_path / "clip.bvh"
    bvh.write_bvh(path, joints, rotations, fps=30, units=units)
    names, parents, offsets, channels, end_owners, frames, frame_time, values = parse_text(path)

    assert tuple(names) == skeleton.JOINT_NAMES
    assert tuple(parents) == skeleton.PARENTS
    np.testing.assert_allclose(offsets, shared_rest_offsets() * scale, atol=2e-6 * scale, rtol=0)
    assert sorted(end_owners) == LEAVES
    assert channels[0] == (6, ["Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation"])
    assert all(c == (3, ["Zrotation", "Xrotation", "Yrotation"]) for c in channels[1:])
    assert frames == len(joints) and values.shape == (len(joints), 3 + 3 * skeleton.NUM_JOINTS)
    assert frame_time == pytest.approx(1 / 30, abs=1e-9)

    np.testing.assert_allclose(values[:, :3], joints[:, 0] * scale, atol=2e-6 * scale, rtol=0)
    # Channel order Z X Y read as intrinsic "ZXY" by scipy: R = Rz @ Rx @ Ry.
    angles = values[:, 3:].reshape(-1, 3)
    local_from_text = Rotation.from_euler("ZXY", angles, degrees=True).as_matrix().reshape(rotations.shape)
    local = rotations.copy()
    local[:, 1:] = np.einsum("tjba,tjbc->tjac", rotations[:, PARENTS[1:]], rotations[:, 1:])
    np.testing.assert_allclose(local_from_text, local, atol=1e-4, rtol=0)


@pytest.mark.slow
@pytest.mark.parametrize("units,scale", [("m", 1.0), ("cm", 100.0)])
def test_round_trip_on_shared_clips(tmp_path, units, scale):
    assert len(CLIP_NAMES) == 8
    for name in CLIP_NAMES:
        joints, rotations = load_clip(name)
        path = tmp_path / f"{name}.bvh"
        deviation = bvh.write_bvh(path, joints, rotations, fps=30, units=units)
        assert deviation < 1e-5, name
        read_joints, local, names, parents, fps = bvh.read_bvh(path)
        assert names == skeleton.JOINT_NAMES and parents == skeleton.PARENTS and fps == 30.0
        np.testing.assert_allclose(read_joints / scale, joints, atol=1e-3, rtol=0, err_msg=name)
        world = local.copy()
        for joint in range(1, skeleton.NUM_JOINTS):
            world[:, joint] = world[:, PARENTS[joint]] @ local[:, joint]
        np.testing.assert_allclose(world, rotations, atol=1e-4, rtol=0, err_msg=name)


def test_euler_extraction_including_gimbal_lock():
    rng = np.random.default_rng(0)
    angles = np.concatenate([
        rng.uniform([-180, -89, -180], [180, 89, 180], size=(200, 3)),
        [[30, 90, 40], [-70, -90, 10], [0, 90, 0], [180, 0, -180]],
    ])
    matrices = Rotation.from_euler("ZXY", angles, degrees=True).as_matrix()
    recovered = bvh.matrix_to_zxy_degrees(matrices)
    np.testing.assert_allclose(Rotation.from_euler("ZXY", recovered, degrees=True).as_matrix(), matrices,
                               atol=1e-9, rtol=0)


def test_inconsistent_joints_are_refused_or_reported(tmp_path):
    joints, rotations = load_clip("08_stylized_text")
    moved = joints.copy()
    moved[10, skeleton.JOINT_INDEX["LeftHand"]] += [0.0, 0.05, 0.0]
    path = tmp_path / "moved.bvh"
    with pytest.raises(ValueError, match=r"joints: .*LeftHand at frame 10 .*tolerance_m"):
        bvh.write_bvh(path, moved, rotations)
    assert not path.exists()
    deviation = bvh.write_bvh(path, moved, rotations, tolerance_m=None)
    assert deviation == pytest.approx(0.05, abs=1e-5)
    np.testing.assert_allclose(bvh.read_bvh(path)[0], joints, atol=1e-3, rtol=0)


def test_bad_input_names_the_field(tmp_path):
    joints, rotations = load_clip("08_stylized_text")
    joints, rotations = joints[:5], rotations[:5]
    path = tmp_path / "bad.bvh"
    cases = [
        (dict(joints=joints[:, :29]), r"joints: expected shape"),
        (dict(global_rot_mats=rotations[:4]), r"global_rot_mats: expected shape \[5, 30, 3, 3\]"),
        (dict(global_rot_mats=rotations * 2.0), r"global_rot_mats: frame 0 joint Hips is not a rotation"),
        (dict(global_rot_mats=-rotations), r"global_rot_mats: .*det"),
        (dict(joints=np.where(np.arange(5)[:, None, None] == 3, np.nan, joints)), r"joints: non-finite value at frame 3"),
        (dict(fps=0), r"fps: must be a finite number > 0"),
        (dict(units="mm"), r"units: must be one of \['cm', 'm'\]"),
        (dict(rest_joints=np.zeros((29, 3))), r"rest_joints: expected"),
    ]
    for change, message in cases:
        arguments = dict(joints=joints, global_rot_mats=rotations, fps=30, units="m") | change
        with pytest.raises(ValueError, match=message):
            bvh.write_bvh(path, **arguments)
    assert not path.exists()


def test_reader_reports_truncated_motion(tmp_path):
    joints, rotations = load_clip("08_stylized_text")
    path = tmp_path / "clip.bvh"
    bvh.write_bvh(path, joints[:3], rotations[:3])
    text = path.read_text().splitlines()
    path.write_text("\n".join(text[:-1]) + "\n")
    with pytest.raises(ValueError, match=r"MOTION holds .* expected Frames x channels = 3 x 93"):
        bvh.read_bvh(path)


def test_position_channels_of_a_child_replace_its_offset(tmp_path):
    """6-channel joints (the Bandai-Namco rig): a child's position channels are its offset, not added to it."""
    path = tmp_path / "six.bvh"
    path.write_text("\n".join([
        "HIERARCHY", "ROOT world", "{", "OFFSET 1 0 0", "CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation",
        "JOINT pelvis", "{", "OFFSET 50 60 70", "CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation",
        "JOINT spine", "{", "OFFSET 0 10 0", "CHANNELS 3 Zrotation Xrotation Yrotation",
        "End Site", "{", "OFFSET 0 0 0", "}", "}", "}", "}",
        "MOTION", "Frames: 1", "Frame Time: 0.0166667",
        "2 0 0 90 0 0  0 5 0 0 0 0  0 0 0"]) + "\n")
    joints, _, names, parents, fps = bvh.read_bvh(path)
    assert names == ("world", "pelvis", "spine") and parents == (-1, 0, 1) and abs(fps - 60) < 1e-3
    # world at OFFSET + channels = (3, 0, 0), turned 90 deg about Z; pelvis 5 along the world's local Y = -X.
    np.testing.assert_allclose(joints[0], [[3, 0, 0], [-2, 0, 0], [-12, 0, 0]], atol=1e-9)
