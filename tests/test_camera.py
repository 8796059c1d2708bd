"""The side view's chase camera (t2mjax.files.camera): where it puts the body, from which side, and that it never jumps."""

import numpy as np
import pytest

from t2mjax.files import camera
from t2mjax.geometry import skeleton
from tests.conftest import CLIP_NAMES, EXAMPLES

SIZE = 480
FEET = list(skeleton.FOOT_JOINTS)


def walking(direction_deg=30.0, frames=150, speed=1.3, fps=30.0):
    """The rest pose carried along a straight line at `speed` m/s, turned to face its direction of travel."""
    rest = skeleton.rest_joints().astype(np.float64)
    rest[:, 1] -= rest[:, 1].min()
    heading = np.radians(direction_deg)  # psi: the angle of the ground direction (x, z) from +X
    travel = np.array([np.cos(heading), np.sin(heading)])
    yaw = np.pi / 2 - heading  # the rest pose faces +Z; this turns +Z onto `travel`
    turn = np.array([[np.cos(yaw), 0.0, np.sin(yaw)], [0.0, 1.0, 0.0], [-np.sin(yaw), 0.0, np.cos(yaw)]])
    pose = (rest - rest[skeleton.PELVIS] * [1, 0, 1]) @ turn.T
    steps = np.arange(frames)[:, None] * speed / fps * travel
    return pose[None] + np.stack([steps[:, 0], np.zeros(frames), steps[:, 1]], -1)[:, None], travel


@pytest.mark.parametrize("name", CLIP_NAMES)
def test_every_frame_of_the_shared_clips_shows_the_body_large_upright_and_centred(name):
    joints = np.load(EXAMPLES / name / "motion.npz")["posed_joints"].astype(np.float64)
    cameras = camera.follow(joints, SIZE)
    pixels = np.stack([cameras.project(t, joints[t])[0] for t in range(len(joints))])  # [T, J, 2]
    offset = pixels[:, skeleton.PELVIS] - SIZE / 2
    assert np.abs(offset[:, 0]).max() < 0.1 * SIZE, np.abs(offset[:, 0]).max()  # tracked across the frame
    # Tracked in height too (the look-at is mid body, a little below the pelvis), looser in a jump: the camera
    # keeps its height, so the ground does not bob.
    pelvis_height = joints[:, skeleton.PELVIS, 1]
    on_feet = np.abs(pelvis_height - np.median(pelvis_height)) < 0.2
    assert np.abs(offset[on_feet, 1]).max() < 0.15 * SIZE and np.abs(offset[:, 1]).max() < 0.3 * SIZE
    head_v, feet_v = pixels[:, camera.HEAD, 1], pixels[:, FEET, 1].max(1)
    assert np.all(head_v < feet_v)  # image v grows downwards: the head is above the feet
    standing = joints[:, camera.HEAD, 1] - joints[:, FEET, 1].min(1) > 0.8 * camera.body_height(joints)
    assert np.all((feet_v - head_v)[standing] > 0.4 * SIZE), (feet_v - head_v)[standing].min()
    assert pixels.min() > 0 and pixels.max() < SIZE  # the whole body inside the frame


def test_a_point_projects_by_the_pinhole_formula():
    # A camera at (-4, 1, 0) looking along +X: right is +Z, up is +Y.
    fixed = camera.Camera(eye=np.array([[-4.0, 1.0, 0.0]]), right=np.array([[0.0, 0.0, 1.0]]),
                          up=np.array([[0.0, 1.0, 0.0]]), forward=np.array([[1.0, 0.0, 0.0]]), focal=500.0,
                          centre=(240.0, 240.0))
    pixels, depth = fixed.project(0, np.array([[0.0, 2.0, 0.5], [-4.0 + 2.0, 1.0, 0.0]]))
    np.testing.assert_allclose(depth, [4.0, 2.0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(pixels, [[240 + 500 * 0.5 / 4, 240 - 500 * 1.0 / 4], [240, 240]], rtol=0, atol=1e-9)


def test_a_segment_through_the_near_plane_is_cut_on_it():
    fixed = camera.Camera(eye=np.zeros((1, 3)), right=np.array([[1.0, 0, 0]]), up=np.array([[0, 1.0, 0]]),
                          forward=np.array([[0, 0, 1.0]]), focal=100.0, centre=(50.0, 50.0))
    starts = np.array([[1.0, -1.0, 2.0], [0.0, 0.0, -1.0]])
    ends = np.array([[1.0, -1.0, -2.0], [0.0, 0.0, -3.0]])  # the second lies wholly behind the camera
    segments, kept, depth = fixed.project_segments(0, starts, ends)
    assert kept.tolist() == [0] and segments.shape == (1, 2, 2)
    np.testing.assert_allclose(segments[0, 0], [50 + 100 * 1 / 2, 50 + 100 * 1 / 2], rtol=0, atol=1e-9)
    cut = [50 + 100 * 1 / camera.NEAR_M, 50 + 100 * 1 / camera.NEAR_M]  # (1, -1, NEAR_M) on the segment
    np.testing.assert_allclose(segments[0, 1], cut, rtol=0, atol=1e-6)
    np.testing.assert_allclose(depth, [(2.0 + camera.NEAR_M) / 2], rtol=0, atol=1e-12)


@pytest.mark.parametrize("direction_deg", [0.0, 90.0, 210.0])
def test_the_camera_looks_at_a_straight_walk_from_its_side(direction_deg):
    joints, travel = walking(direction_deg)
    cameras = camera.follow(joints, SIZE)
    travel_3d = np.array([travel[0], 0.0, travel[1]])
    np.testing.assert_allclose(cameras.right @ travel_3d, 1.0, rtol=0, atol=1e-6)  # walks to the image's right
    assert np.abs(cameras.forward @ travel_3d).max() < 1e-6  # looks across the path, not along it
    to_body = joints[:, skeleton.PELVIS] - cameras.eye
    ground_distance = np.linalg.norm(to_body[:, [0, 2]], axis=-1)
    np.testing.assert_allclose(ground_distance, camera.DISTANCE_M * np.cos(np.radians(camera.ELEVATION_DEG)),
                               rtol=0, atol=1e-6)  # constant velocity: the smoothing does not lag it
    assert np.all(cameras.up[:, 1] > 0.9)  # upright


def turning_then_back(fps=30.0):
    """A walk that curves through 90 degrees, stops, and walks back the way it came (a reversal)."""
    angle = np.concatenate([np.zeros(40), np.linspace(0, np.pi / 2, 60), np.full(40, np.pi / 2)])
    step = 1.3 / fps * np.stack([np.cos(angle), np.sin(angle)], -1)
    step = np.concatenate([step, np.zeros((20, 2)), -step[::-1]])
    ground = np.cumsum(step, 0)
    rest = skeleton.rest_joints().astype(np.float64)
    rest[:, 1] -= rest[:, 1].min()
    rest -= rest[skeleton.PELVIS] * [1, 0, 1]
    return rest[None] + np.stack([ground[:, 0], np.zeros(len(ground)), ground[:, 1]], -1)[:, None]


def test_the_camera_follows_turns_and_reversals_without_jumps():
    joints = turning_then_back()
    cameras = camera.follow(joints, SIZE)
    azimuth = np.degrees(np.unwrap(np.arctan2(cameras.forward[:, 2], cameras.forward[:, 0])))
    assert np.abs(np.diff(azimuth)).max() < 3.0, np.abs(np.diff(azimuth)).max()  # degrees per frame
    assert np.linalg.norm(np.diff(cameras.eye, axis=0), axis=-1).max() < 0.25  # metres per frame
    assert abs(azimuth[-1] - azimuth[0]) < 15.0  # walking back the same way keeps the camera on its side


def test_smoothing_keeps_a_constant_velocity_path_and_bounds_a_step():
    line = np.stack([np.linspace(0, 3, 50), np.linspace(1, -2, 50)], -1)
    np.testing.assert_allclose(camera.gaussian_smooth(line, 12.0), line, rtol=0, atol=1e-9)
    step = np.where(np.arange(60) < 30, 0.0, 1.0)
    smooth = camera.gaussian_smooth(step, 5.0)
    assert np.all(np.diff(smooth) >= -1e-12) and 0.0 <= smooth.min() and smooth.max() <= 1.0
    assert 0.1 < smooth[27] < 0.5 < smooth[32] < 0.9
