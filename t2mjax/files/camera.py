"""The chase camera of the side view: a pinhole camera per frame that follows the body from the side of its path.

Axis letters: T frames, J joints, N points or segments.

Pure numpy (no jax, no matplotlib), so `t2mjax.files.render` stays light to import and the geometry is testable on
its own. World: right-handed, Y up, metres; image: pixels, u to the right, v down, origin at the top left.

The camera looks at the smoothed pelvis (ground position smoothed over `FOLLOW_SIGMA_S`, at the body's mid
height) from `DISTANCE_M`, raised by `ELEVATION_DEG`, perpendicular to the path's axis of travel. That axis is
smoothed as a doubled angle (an axis, not a direction), so a body that turns back or walks backwards does not
swing the camera round; a body standing still is seen from the side of its hips' facing. The focal length is
set so that the clip's typical body height fills `BODY_FILL` of the frame height, whatever the body's size.
"""

import dataclasses

import numpy as np

from t2mjax.geometry import skeleton

FOLLOW_SIGMA_S = 0.3  # how closely the look-at point follows the pelvis
AXIS_SIGMA_S = 1.0  # how slowly the camera swings round when the path turns
DISTANCE_M = 4.0
ELEVATION_DEG = 12.0
BODY_FILL = 0.55  # body height / frame height at the look-at depth
NEAR_M = 0.1
MOVING_SPEED = 0.3  # m/s: above it the travel direction sets the camera's side, below it the hips' facing
HEAD = skeleton.JOINT_INDEX["Head"]


@dataclasses.dataclass(frozen=True)
class Camera:
    """Per-frame pinhole cameras: eye, right, up, forward [T, 3] (an orthonormal frame), focal (pixels),
    centre (u, v) of the principal point."""
    eye: np.ndarray
    right: np.ndarray
    up: np.ndarray
    forward: np.ndarray
    focal: float
    centre: tuple

    def to_camera(self, t, points):
        """Camera coordinates [..., 3] (x right, y up, z depth along forward) of world points [..., 3] at frame t."""
        offset = np.asarray(points, np.float64) - self.eye[t]
        return np.stack([offset @ self.right[t], offset @ self.up[t], offset @ self.forward[t]], -1)

    def to_image(self, camera_points):
        """Pixels (u, v) [..., 2] of camera-coordinate points [..., 3] in front of the camera (depth > 0)."""
        depth = camera_points[..., 2]
        return np.stack([self.centre[0] + self.focal * camera_points[..., 0] / depth,
                         self.centre[1] - self.focal * camera_points[..., 1] / depth], -1)

    def project(self, t, points):
        """(pixels [..., 2], depth [...]) of world points [..., 3] at frame t; pixels are only meaningful where
        depth > NEAR_M."""
        camera_points = self.to_camera(t, points)
        depth = camera_points[..., 2]
        safe = np.where(depth > NEAR_M, depth, NEAR_M)[..., None]
        return self.to_image(np.concatenate([camera_points[..., :2], safe], -1)), depth

    def project_segments(self, t, starts, ends):
        """World segments [N, 3] -> (pixel segments [M, 2, 2], kept [M] indices into N, mean depth [M]): each cut
        at the near plane, so a ground line that passes under the camera ends at the image's edge, not behind it."""
        a, b = self.to_camera(t, starts), self.to_camera(t, ends)
        keep = (a[:, 2] > NEAR_M) | (b[:, 2] > NEAR_M)
        kept = np.flatnonzero(keep)
        a, b = a[keep], b[keep]
        # Move the end that lies behind the near plane along the segment onto it.
        span = b[:, 2] - a[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            cut = np.where(np.abs(span) > 0, (NEAR_M - a[:, 2]) / span, 0.0)[:, None]
        on_plane = a + cut * (b - a)
        a = np.where((a[:, 2] <= NEAR_M)[:, None], on_plane, a)
        b = np.where((b[:, 2] <= NEAR_M)[:, None], on_plane, b)
        depth = 0.5 * (a[:, 2] + b[:, 2])
        return np.stack([self.to_image(a), self.to_image(b)], 1), kept, depth


def gaussian_smooth(values, sigma):
    """values [T, ...] seen through a Gaussian of `sigma` frames. The ends are padded by odd reflection
    (2 v[0] - v[k]), so a path at constant velocity comes back unchanged up to its last frame."""
    values = np.asarray(values, np.float64)
    frames = values.shape[0]
    if frames < 2 or sigma <= 0:
        return values.copy()
    radius = max(1, int(round(3 * sigma)))
    offsets = np.arange(-radius, radius + 1)
    weights = np.exp(-0.5 * (offsets / sigma) ** 2)
    weights /= weights.sum()
    index = np.arange(frames)[:, None] + offsets[None, :]  # [T, window]
    before, after = index < 0, index > frames - 1
    mirrored = np.where(before, -index, np.where(after, 2 * (frames - 1) - index, index))
    mirrored = np.clip(mirrored, 0, frames - 1)  # a window wider than the clip reflects only once
    samples = values[mirrored]
    samples = np.where(before[..., None] if values.ndim > 1 else before, 2 * values[0] - samples, samples)
    samples = np.where(after[..., None] if values.ndim > 1 else after, 2 * values[-1] - samples, samples)
    return np.tensordot(samples, weights, axes=([1], [0]))


def body_height(joints_TJ3):
    """The clip's typical standing height (m): the median over frames of head height above the lowest foot
    joint, floored at 0.5 m so that a collapsed or tiny test body still gets a usable framing."""
    feet = joints_TJ3[:, list(skeleton.FOOT_JOINTS), 1].min(1)
    return max(float(np.median(joints_TJ3[:, HEAD, 1] - feet)), 0.5)


def _travel_axis(joints_TJ3, fps):
    """Unit ground directions [T, 2] (x, z) along which the body travels, smoothed as an axis and signed
    continuously from the first frame, which points the way the body first moves (or faces)."""
    ground = joints_TJ3[:, skeleton.PELVIS][:, [0, 2]].astype(np.float64)
    velocity = np.gradient(ground, axis=0) * fps if len(ground) > 1 else np.zeros_like(ground)
    hips = joints_TJ3[:, skeleton.LEFT_HIP][:, [0, 2]] - joints_TJ3[:, skeleton.RIGHT_HIP][:, [0, 2]]
    facing = np.stack([-hips[:, 1], hips[:, 0]], -1)  # +X is the left at heading 0 (facing +Z)
    facing /= np.maximum(np.linalg.norm(facing, axis=-1, keepdims=True), 1e-9)
    speed = np.linalg.norm(velocity, axis=-1, keepdims=True)
    moving = np.clip(speed / MOVING_SPEED, 0.0, 1.0)
    travel = velocity / np.maximum(speed, 1e-9)
    blended = moving * travel + (1.0 - moving) * facing

    def doubled(direction):  # an axis as the unit vector of twice its angle: d and -d are the same axis
        angle = np.arctan2(direction[:, 1], direction[:, 0])
        return np.stack([np.cos(2 * angle), np.sin(2 * angle)], -1)

    weight = np.maximum(moving, 0.05)  # a still body's facing counts, but less than a walk
    axis = gaussian_smooth(weight * doubled(blended), AXIS_SIGMA_S * fps)
    half = 0.5 * np.arctan2(axis[:, 1], axis[:, 0])
    direction = np.stack([np.cos(half), np.sin(half)], -1)
    reference = blended[0] if np.linalg.norm(blended[0]) > 1e-6 else direction[0]
    sign = 1.0 if direction[0] @ reference >= 0 else -1.0
    for t in range(len(direction)):  # pick, frame by frame, the sign closer to the previous frame's
        direction[t] *= sign
        if t + 1 < len(direction):
            sign = 1.0 if direction[t + 1] @ direction[t] >= 0 else -1.0
    return direction


def follow(joints_TJ3, size, fps=30.0):
    """The chase camera [T] of a clip joints [T, J, 3] for square frames of `size` pixels."""
    joints_TJ3 = np.asarray(joints_TJ3, np.float64)
    height = body_height(joints_TJ3)
    ground = gaussian_smooth(joints_TJ3[:, skeleton.PELVIS][:, [0, 2]], FOLLOW_SIGMA_S * fps)
    floor = float(np.median(joints_TJ3[:, list(skeleton.FOOT_JOINTS), 1].min(1)))
    target = np.stack([ground[:, 0], np.full(len(ground), floor + 0.5 * height), ground[:, 1]], -1)
    direction = _travel_axis(joints_TJ3, fps)
    # On the body's right (-X when travelling along +Z), so the travel direction points to the image's right.
    right_of_travel = np.stack([-direction[:, 1], np.zeros(len(direction)), direction[:, 0]], -1)
    elevation = np.radians(ELEVATION_DEG)
    eye = target + DISTANCE_M * (np.cos(elevation) * right_of_travel + np.sin(elevation) * np.array([0.0, 1.0, 0.0]))
    forward = target - eye
    forward /= np.linalg.norm(forward, axis=-1, keepdims=True)
    right = np.cross(forward, [0.0, 1.0, 0.0])
    right /= np.linalg.norm(right, axis=-1, keepdims=True)
    up = np.cross(right, forward)
    focal = BODY_FILL * size * DISTANCE_M / height
    return Camera(eye=eye, right=right, up=up, forward=forward, focal=float(focal), centre=(size / 2, size / 2))
