"""The demo's 3D scene: ground grid (XZ, Y up), the skeleton of the current frame, the clip's path, waypoint
spheres. Only this file touches viser's scene API; the app hands it numpy arrays.

Axis letters: T frames, J joints (30), K waypoints. Scene node names:
    /ground                 the XZ grid (clicks on it fill the manual waypoint's x, z)
    /skeleton/bones         one segment per bone, child -> skeleton.PARENTS[child] (29)
    /skeleton/joints        one point per joint (30)
    /path                   the clip's root path, one segment per pair of consecutive frames (T - 1)
    /waypoints/<k>          one sphere per waypoint: red = preset, green = manual / trajectory builder
"""

import numpy as np

from t2mjax.geometry import skeleton

PRESET_RED = (220, 38, 38)
MANUAL_GREEN = (34, 170, 68)
BONE_COLOUR = (30, 30, 40)
JOINT_COLOUR = (40, 90, 200)
PATH_COLOURS = {"controller": (240, 140, 20), "model": (60, 120, 230), "mixed": (150, 90, 200)}
WAYPOINT_RADIUS = 0.07
BONE_THICKNESS = 0.03
JOINT_SIZE = 0.06
PATH_THICKNESS = 0.025
PATH_HEIGHT = 0.01  # lifts the path off the grid so that it is not z-fighting with it
GROUND_SIZE = 40.0

_CHILDREN = np.flatnonzero(np.array(skeleton.PARENTS) >= 0)
_PARENTS_OF_CHILDREN = np.array(skeleton.PARENTS)[_CHILDREN]
NUM_BONES = len(_CHILDREN)


def bone_segments(joints_J3):
    """[NUM_BONES, 2, 3]: (child, parent) positions of every bone."""
    joints_J3 = np.asarray(joints_J3, np.float32)
    return np.stack([joints_J3[_CHILDREN], joints_J3[_PARENTS_OF_CHILDREN]], axis=1)


def path_segments(path_T2, height=PATH_HEIGHT):
    """[T - 1, 2, 3] ground segments between consecutive (x, z) points, at y = height."""
    path_T2 = np.asarray(path_T2, np.float32)
    points = np.stack([path_T2[:, 0], np.full(len(path_T2), height, np.float32), path_T2[:, 1]], axis=1)
    return np.stack([points[:-1], points[1:]], axis=1)


def ground_hit(ray_origin, ray_direction):
    """(x, z) where a ray meets the ground plane y = 0, or None when it points away from it."""
    origin = np.asarray(ray_origin, np.float64)
    direction = np.asarray(ray_direction, np.float64)
    if not (np.all(np.isfinite(origin)) and np.all(np.isfinite(direction))) or abs(direction[1]) < 1e-9:
        return None
    distance = -origin[1] / direction[1]
    if distance < 0:
        return None
    hit = origin + distance * direction
    return float(hit[0]), float(hit[2])


class SceneView:
    """Owns the scene nodes of one viser server (server.scene)."""

    def __init__(self, scene):
        self.scene = scene
        scene.set_up_direction("+y")
        self.ground = scene.add_grid("/ground", width=GROUND_SIZE, height=GROUND_SIZE, plane="xz", cell_size=0.5,
                                     section_size=1.0)
        rest = np.zeros((skeleton.NUM_JOINTS, 3), np.float32)
        self.bones = scene.add_line_segments("/skeleton/bones", bone_segments(rest), BONE_COLOUR,
                                             thickness=BONE_THICKNESS, visible=False)
        self.joints = scene.add_point_cloud("/skeleton/joints", rest, JOINT_COLOUR, point_size=JOINT_SIZE,
                                            point_shape="circle", precision="float32", visible=False)
        self.path = None
        self.waypoint_spheres = []
        self.clip_joints = None

    # ------------------------------------------------------------------ clip

    def show_clip(self, joints_TJ3, path_T2, path_kind):
        """Replace the clip: its path drawn in full, the skeleton at frame 0."""
        self.clip_joints = np.asarray(joints_TJ3, np.float32)
        if self.path is not None:
            self.path.remove()
            self.path = None
        if len(path_T2) >= 2:
            self.path = self.scene.add_line_segments("/path", path_segments(path_T2), PATH_COLOURS[path_kind],
                                                     thickness=PATH_THICKNESS)
        self.show_frame(0)

    def show_frame(self, frame):
        if self.clip_joints is None:
            return
        frame = int(np.clip(frame, 0, len(self.clip_joints) - 1))
        pose = self.clip_joints[frame]
        self.bones.points = bone_segments(pose)
        self.joints.points = pose
        self.bones.visible = True
        self.joints.visible = True

    # ------------------------------------------------------------------ waypoints

    def show_waypoints(self, rows, colours):
        """One sphere per waypoint row (frame, x, z) with its RGB colour; replaces the previous spheres."""
        for sphere in self.waypoint_spheres:
            sphere.remove()
        self.waypoint_spheres = []
        for index, ((_, x, z), colour) in enumerate(zip(rows, colours)):
            self.waypoint_spheres.append(self.scene.add_icosphere(
                f"/waypoints/{index}", radius=WAYPOINT_RADIUS, color=colour, subdivisions=2,
                position=(float(x), WAYPOINT_RADIUS, float(z))))


def camera_pose(path_T2, joints_J3=None):
    """(position, look_at) of a camera beside and above the clip, aimed between the path's centre and the
    skeleton (when given), close enough that the skeleton is not a speck."""
    path_T2 = np.asarray(path_T2, np.float64)
    low, high = path_T2.min(0), path_T2.max(0)
    centre = (low + high) / 2
    extent = max(float(np.max(high - low)), 3.0)
    target = np.array([centre[0], 0.5, centre[1]])
    if joints_J3 is not None:
        target = 0.3 * target + 0.7 * np.asarray(joints_J3, np.float64).mean(0)
    position = target + np.array([0.5 * extent, 0.4 * extent, -0.4 * extent])
    return position, target
