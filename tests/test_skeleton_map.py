"""Skeleton map files (docs/RETARGET.md): what a bad map is told, and interpolated and rigid joints."""

import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation, Slerp

from t2mjax.geometry import skeleton
from t2mjax.data.readers import bvh as bvh_reader
from t2mjax.data.retarget import skeleton_map
from tests import retarget_rig
from tests.test_retarget import _doubled_rate, _kimodo_clip


def _write(tmp_path, data):
    path = tmp_path / "rig.skeleton-map.json"
    path.write_text(json.dumps(data))
    return path


def test_the_shipped_map_loads():
    rig_map = skeleton_map.load_map(skeleton_map.SHIPPED_DIR / "bandai-namco-2.skeleton-map.json")
    # Every joint but joint_Root drives one; the jaw, eyes, finger ends, Spine1 and Neck2 are rigid.
    assert rig_map.units_per_metre == 100 and len(rig_map.sources) == 21 and len(rig_map.rigid) == 9
    assert "joint_Root" not in rig_map.source_joints()


@pytest.mark.parametrize("change, message", [
    (lambda m: m["joints"].pop("LeftEye"), r"joints: must have one entry per SOMA-30 joint; missing \['LeftEye'\]"),
    (lambda m: m.update(units="furlong"), r"units: must be one of"),
    (lambda m: m.update(axes={"left": "+X", "up": "+Y", "forward": "-Z"}), r"axes: .*right-handed"),
    (lambda m: m.update(ground="floating"), r"ground: must be one of"),
    (lambda m: m["joints"]["Head"].update(axes={"+Q": "+Y"}), r"joints.Head.axes: must be one of"),
    (lambda m: m["joints"].update(Neck2={"between": ["Head", "Neck1"], "weight": 0.5}),
     r"joints.Neck2.between: must be \[a SOMA ancestor, a SOMA descendant\]"),
    (lambda m: m["joints"].update(Neck2={"between": ["Neck1", "Head"], "weight": 1.5}), r"joints.Neck2.weight"),
    (lambda m: m["joints"].update(Hips={"rigid": True}), r"joints.Hips: the pelvis must be driven"),
    (lambda m: m["joints"].update(Jaw={"source": "pelvis"}), r"drive several"),
    (lambda m: m["joints"].update(Jaw={"rigid": True, "source": "jaw"}),
     r"joints.Jaw: must be an object with exactly one"),
])
def test_a_bad_map_names_the_field_and_the_rule(tmp_path, change, message):
    data = retarget_rig.skeleton_map(retarget_rig.joint_orients())
    change(data)
    with pytest.raises(ValueError, match=message):
        skeleton_map.load_map(_write(tmp_path, data))


def _rig_clip(tmp_path, edit_map, same_orient=()):
    joints, rotations = _kimodo_clip(frames=20)
    orients = retarget_rig.joint_orients()
    for joint, like in same_orient:
        orients[joint] = orients[like]
    data = retarget_rig.skeleton_map(orients)
    edit_map(data)
    _write(tmp_path, data)
    pelvis, doubled = _doubled_rate(joints, rotations)
    retarget_rig.write_rig_bvh(tmp_path / "clip.bvh", pelvis, doubled, 60, orients)
    (tmp_path / "clip.txt").write_text("a person moves\n")
    return bvh_reader.read_bvh(tmp_path / "clip.bvh"), rotations


def test_interpolated_and_rigid_joints(tmp_path):
    def edit(data):
        data["joints"]["Spine2"] = {"between": ["Spine1", "Chest"], "weight": 0.25}
        data["joints"]["Neck2"] = {"rigid": True}

    index = skeleton.JOINT_INDEX
    # A joint the map skips must not turn its bone in the zero pose, or the zero pose says nothing of that bone.
    clip, rotations = _rig_clip(tmp_path, edit, same_orient=[(index["Spine2"], index["Spine1"])])
    for t in (0, 9, 19):
        expected = Slerp([0, 1], Rotation.from_matrix(rotations[t, [index["Spine1"], index["Chest"]]]))(0.25)
        np.testing.assert_allclose(clip.rotations[t, index["Spine2"]], expected.as_matrix(), atol=1e-5)
    np.testing.assert_allclose(clip.rotations[:, index["Neck2"]], clip.rotations[:, index["Neck1"]], atol=1e-6)
    for name in ("Spine1", "Chest"):
        np.testing.assert_allclose(clip.rotations[:, index[name]], rotations[:, index[name]], atol=1e-5)


def test_a_leaf_with_one_declared_axis_is_refused(tmp_path):
    def edit(data):
        first = next(iter(data["joints"]["LeftEye"]["axes"]))
        data["joints"]["LeftEye"]["axes"] = {first: data["joints"]["LeftEye"]["axes"][first]}

    with pytest.raises(ValueError, match=r"joints.LeftEye: one direction cannot fix a rotation"):
        _rig_clip(tmp_path, edit)
