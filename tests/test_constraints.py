import json

import numpy as np
import pytest

from t2mjax.geometry import constraints
from t2mjax.geometry.constraints import JOINT_ROOT_XZ, ROOT_XZ, ConstraintList
from tests.conftest import EXAMPLES

CARD_WAYPOINTS = [(0, 0.0, 0.0), (100, 1.5, 4.0), (199, 0.0, 8.0)]


def card_list(waypoints=CARD_WAYPOINTS):
    """Built exactly as the model card's inference snippet does."""
    cl = ConstraintList.empty()
    for fr, x, z in waypoints:
        cl = cl.append(int(fr), JOINT_ROOT_XZ, ROOT_XZ, np.array([x, z], np.float32))
    return cl


def test_card_api_builds_an_immutable_list():
    empty = ConstraintList.empty()
    one = empty.append(5, JOINT_ROOT_XZ, ROOT_XZ, np.array([1.0, 2.0]))
    assert len(empty) == 0 and len(one) == 1
    cl = card_list()
    assert cl.frames == (0, 100, 199)
    with pytest.raises(AttributeError):
        cl.items = ()


def test_to_arrays_sorts_by_frame_and_pads():
    cl = card_list([(199, 0.0, 8.0), (0, 0.0, 0.0), (100, 1.5, 4.0)])
    waypoints, mask = cl.to_arrays(T=200, max_waypoints=5)
    assert waypoints.dtype == np.float32 and waypoints.shape == (5, 3)
    assert mask.dtype == bool and mask.tolist() == [True, True, True, False, False]
    np.testing.assert_array_equal(waypoints[:3], np.array(CARD_WAYPOINTS, np.float32))
    np.testing.assert_array_equal(waypoints[3:], 0.0)


def test_exact_duplicate_is_kept_once():
    cl = card_list()
    assert cl.append(100, JOINT_ROOT_XZ, ROOT_XZ, np.array([1.5, 4.0])) is cl


def test_json_round_trip():
    cl = card_list([(3, 0.1234567891, -2.5), (0, 1e-9, 7.0)])
    text = cl.to_json()
    back = ConstraintList.from_json(text)
    assert back == cl
    assert json.loads(text)["schema"] == constraints.SCHEMA


def test_parse_waypoints_matches_the_card():
    assert constraints.parse_waypoints("0,0,0;100,1.5,4;199,0,8") == card_list()
    assert constraints.parse_waypoints(" 0, 0, 0 ; 100 ,1.5,4 ") == card_list(CARD_WAYPOINTS[:2])


def test_stack_arrays():
    lists = [card_list(), card_list(CARD_WAYPOINTS[:1])]
    waypoints, mask = constraints.stack_arrays(lists, T=[200, 10], max_waypoints=4)
    assert waypoints.shape == (2, 4, 3) and mask.shape == (2, 4)
    assert mask.sum(axis=1).tolist() == [3, 1]
    np.testing.assert_array_equal(waypoints[1, 0], [0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match=r"constraint_lists\[1\].*outside \[0, T-1\] = \[0, 9\]"):
        constraints.stack_arrays([card_list(), card_list()], T=[200, 10], max_waypoints=4)


def append_one(frame=0, joint=JOINT_ROOT_XZ, kind=ROOT_XZ, value=(0.0, 0.0)):
    return ConstraintList.empty().append(frame, joint, kind, value)


@pytest.mark.parametrize(
    "build, message",
    [
        (lambda: append_one(frame=-1), r"constraints\[0\]: frame -1 is negative"),
        (lambda: append_one(frame=2.0), r"constraints\[0\]: frame must be an integer"),
        (lambda: append_one(frame=True), r"constraints\[0\]: frame must be an integer"),
        (lambda: append_one(value=(np.nan, 0.0)), r"constraints\[0\]: target must be finite"),
        (lambda: append_one(value=(0.0, np.inf)), r"constraints\[0\]: target must be finite"),
        (lambda: append_one(value=(1.0, 2.0, 3.0)), r"constraints\[0\]: target must have shape \(2,\)"),
        (lambda: append_one(value=np.zeros((1, 2))), r"constraints\[0\]: target must have shape \(2,\)"),
        (lambda: append_one(value="ab"), r"constraints\[0\]: target must be numeric"),
        (lambda: append_one(kind="root_xyz"), r"constraints\[0\]: unknown kind 'root_xyz'"),
        (lambda: append_one(joint="LeftHand"), r"constraints\[0\]: unknown joint 'LeftHand'"),
        (
            lambda: card_list().append(100, JOINT_ROOT_XZ, ROOT_XZ, (1.5, 4.5)),
            r"constraints\[3\]: frame 100 already has target \[1.5, 4.0\] \(constraints\[1\]\).*two different",
        ),
        (lambda: card_list().to_arrays(T=199, max_waypoints=8), r"frame 199 is outside \[0, T-1\] = \[0, 198\]"),
        (lambda: card_list().to_arrays(T=0, max_waypoints=8), r"T: clip length must be an integer >= 1"),
        (lambda: card_list().to_arrays(T=200, max_waypoints=2), r"3 waypoints is more than max_waypoints = 2"),
        (lambda: card_list().to_arrays(T=200, max_waypoints=0), r"max_waypoints: must be an integer >= 1"),
    ],
)
def test_bad_input_names_field_and_rule(build, message):
    with pytest.raises(ValueError, match=message):
        build()


@pytest.mark.parametrize(
    "text, message",
    [
        ("", r"waypoints: expected 'frame,x,z;"),
        ("0,0", r"waypoints\[0\]: expected 'frame,x,z', got '0,0'"),
        ("0,0,0;;5,1,1", r"waypoints\[1\]: expected 'frame,x,z'"),
        ("0,0,0;1.5,1,1", r"waypoints\[1\]: frame must be an integer, got '1.5'"),
        ("0,a,0", r"waypoints\[0\]: x and z must be numbers"),
        ("0,nan,0", r"waypoints\[0\]: x and z must be finite"),
        ("-3,0,0", r"waypoints: constraints\[0\]: frame -3 is negative"),
        ("4,0,0;4,1,0", r"waypoints: constraints\[1\]: frame 4 already has target"),
    ],
)
def test_parse_waypoints_errors(text, message):
    with pytest.raises(ValueError, match=message):
        constraints.parse_waypoints(text)


@pytest.mark.parametrize(
    "payload, message",
    [
        ("{", r"constraints json: not valid JSON"),
        ('{"schema": "other", "constraints": []}', r"constraints json: schema must be 't2mjax.constraints/1'"),
        ('{"schema": "t2mjax.constraints/1", "constraints": {}}', r"'constraints' must be a list"),
        (
            '{"schema": "t2mjax.constraints/1", "constraints": [{"frame": 0, "value": [0, 0]}]}',
            r"constraints\[0\]: expected keys \['frame', 'joint', 'kind', 'value'\]",
        ),
        (
            '{"schema": "t2mjax.constraints/1", "constraints": '
            '[{"frame": 0, "joint": "root", "kind": "spin", "value": [0, 0]}]}',
            r"constraints\[0\]: unknown kind 'spin'",
        ),
    ],
)
def test_from_json_errors(payload, message):
    with pytest.raises(ValueError, match=message):
        ConstraintList.from_json(payload)


def motion_length(clip):
    return len(np.load(EXAMPLES / clip / "motion.npz")["posed_joints"])


def test_load_root_waypoints_file():
    path = EXAMPLES / "06_root_waypoints" / "constraints.json"
    loaded = constraints.load_kimodo_constraints(path, T=motion_length("06_root_waypoints"))
    raw = json.loads(path.read_text())[0]
    assert loaded.other == ()
    waypoints, mask = loaded.root2d.to_arrays(T=181, max_waypoints=4)
    assert mask.tolist() == [True, True, True, False]
    np.testing.assert_array_equal(waypoints[:3, 0], raw["frame_indices"])
    np.testing.assert_allclose(waypoints[:3, 1:], raw["smooth_root_2d"], atol=1e-7, rtol=0)


@pytest.mark.parametrize(
    "clip, root2d_count, other_types",
    [
        ("03_full_body_keyframes", 0, ("fullbody",)),
        ("04_ee_constraint", 0, ("right-foot", "left-foot", "left-hand", "right-hand")),
        ("05_root_path", 300, ()),
        ("06_root_waypoints", 3, ()),
        ("07_mixed_constraints", 152, ("fullbody",)),
    ],
)
def test_load_every_shared_file_reports_what_it_does_not_follow(clip, root2d_count, other_types):
    T = motion_length(clip)
    loaded = constraints.load_kimodo_constraints(EXAMPLES / clip / "constraints.json", T=T)
    assert len(loaded.root2d) == root2d_count
    assert loaded.other_types == other_types
    raw = json.loads((EXAMPLES / clip / "constraints.json").read_text())
    assert list(loaded.other) == [entry for entry in raw if entry["type"] != "root2d"]
    if root2d_count:
        _, mask = loaded.root2d.to_arrays(T, max_waypoints=T)
        assert mask.sum() == root2d_count


@pytest.mark.parametrize(
    "entries, message",
    [
        ({"type": "root2d"}, r"constraints.json: expected a list of entries"),
        ([{"frame_indices": [0]}], r"constraints.json\[0\]: every entry needs a string 'type'"),
        (
            [{"type": "root2d", "frame_indices": [0, 1], "smooth_root_2d": [[0, 0]]}],
            r"constraints.json\[0\]: 'frame_indices' has 2 entries but 'smooth_root_2d' has 1",
        ),
        (
            [{"type": "root2d", "frame_indices": [0, 1], "smooth_root_2d": [[0, 0], [0, None]]}],
            r"constraints.json\[0\].frame_indices\[1\]: constraints\[1\]: target must be finite",
        ),
        (
            [
                {"type": "root2d", "frame_indices": [4], "smooth_root_2d": [[0, 0]]},
                {"type": "root2d", "frame_indices": [4], "smooth_root_2d": [[1, 0]]},
            ],
            r"constraints.json\[1\].frame_indices\[0\]: .*frame 4 already has target",
        ),
    ],
)
def test_kimodo_format_errors(entries, message):
    with pytest.raises(ValueError, match=message):
        constraints.parse_kimodo_constraints(entries)


def test_kimodo_frames_checked_against_T():
    entries = [{"type": "root2d", "frame_indices": [0, 50], "smooth_root_2d": [[0, 0], [1, 1]]}]
    with pytest.raises(ValueError, match=r"frame 50 is outside \[0, T-1\] = \[0, 49\]"):
        constraints.parse_kimodo_constraints(entries, T=50)
