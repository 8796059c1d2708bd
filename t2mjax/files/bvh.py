"""BVH export and re-import of somaskel30 motion.

Axis letters: T frames, J joints (30).

What a written file holds:
- HIERARCHY: every somaskel30 joint as ROOT/JOINT in JOINT_NAMES order (a depth-first order of PARENTS),
  OFFSET = rest-pose offset from the parent (skeleton.bone_offsets), the root's OFFSET its rest position
  (zero for the shipped rest pose). Each leaf joint (eyes, jaw, finger ends, toes) keeps its own rotation
  channels and gets an End Site continuing its bone by half its length; End Sites are drawing aids for
  viewers, not joints.
- Channels: root `Xposition Yposition Zposition Zrotation Xrotation Yrotation`, others
  `Zrotation Xrotation Yrotation`, angles in degrees. The listed order is the multiplication order:
  R_local = Rz(z) @ Rx(x) @ Ry(y), acting on column vectors (scipy's intrinsic "ZXY").
- Root translation channels: the pelvis position minus the root OFFSET, so that OFFSET + channels = pelvis
  under either common reading of root offsets.
- Local rotations: R_local[j] = R_global[parent]^T @ R_global[j] (t2mjax.geometry.kinematics).

A BVH stores only the root position and rotations, so the other joints are whatever forward kinematics of the
rest offsets makes of them. For the shared clips FK reproduces posed_joints to 5.7e-7 m (float64), and joints
re-read from a written file match posed_joints to 2.1e-6 m (6 decimals of text, float32 kinematics); for positions that
disagree with their rotations (e.g. features whose positions and rot6d were predicted separately) it does not,
and write_bvh measures the difference and refuses above `tolerance_m` rather than change joints silently.

Reading takes any rig (parse_bvh, then local_transforms and chain_transforms): rotation channels in any order,
and position channels on non-root joints (6-channel rigs), which replace that joint's OFFSET.
"""

import dataclasses
import os

import numpy as np

from t2mjax.geometry import kinematics, skeleton
from t2mjax.core import staged_files

J = skeleton.NUM_JOINTS
ROTATION_CHANNELS = ("Zrotation", "Xrotation", "Yrotation")
POSITION_CHANNELS = ("Xposition", "Yposition", "Zposition")
UNIT_SCALE = {"m": 1.0, "cm": 100.0}
# A rotation further than this from orthonormal is a bug upstream, not something to decompose.
ROTATION_TOLERANCE = 1e-3
END_SITE_FRACTION = 0.5
_AXES = {"X": 0, "Y": 1, "Z": 2}


def children_of(parents):
    """Each joint's children, in joint order, from its parents list (-1 for a root)."""
    children = [[] for _ in parents]
    for joint, parent in enumerate(parents):
        if parent >= 0:
            children[parent].append(joint)
    return children


def _axis_rotation(axis, radians):
    """[..., 3, 3] rotation about one of X, Y, Z by `radians` [...] (right-handed, column vectors)."""
    cos, sin = np.cos(radians), np.sin(radians)
    zero, one = np.zeros_like(radians), np.ones_like(radians)
    if axis == "X":
        rows = [[one, zero, zero], [zero, cos, -sin], [zero, sin, cos]]
    elif axis == "Y":
        rows = [[cos, zero, sin], [zero, one, zero], [-sin, zero, cos]]
    else:
        rows = [[cos, -sin, zero], [sin, cos, zero], [zero, zero, one]]
    return np.stack([np.stack(row, axis=-1) for row in rows], axis=-2)


def matrix_to_zxy_degrees(rot_mats):
    """Euler angles [..., 3] = (z, x, y) in degrees with R = Rz(z) @ Rx(x) @ Ry(y).

    x is in [-90, 90]; at gimbal lock (|x| = 90) y is set to 0 and z carries the whole remaining turn.
    """
    rot_mats = np.asarray(rot_mats, np.float64)
    # R = Rz Rx Ry gives R[2,1] = sin x, R[0,1] = -sin z cos x, R[1,1] = cos z cos x,
    # R[2,0] = -cos x sin y, R[2,2] = cos x cos y; with y = 0, R[1,0] = sin z, R[0,0] = cos z.
    cos_x = np.hypot(rot_mats[..., 2, 0], rot_mats[..., 2, 2])
    x = np.arctan2(rot_mats[..., 2, 1], cos_x)  # arcsin loses half the digits near |x| = 90
    locked = cos_x < 1e-9
    z = np.where(locked, np.arctan2(rot_mats[..., 1, 0], rot_mats[..., 0, 0]),
                 np.arctan2(-rot_mats[..., 0, 1], rot_mats[..., 1, 1]))
    y = np.where(locked, 0.0, np.arctan2(-rot_mats[..., 2, 0], rot_mats[..., 2, 2]))
    return np.degrees(np.stack([z, x, y], axis=-1))


def _check_rotation_matrices(rot_mats, name):
    gram_error = np.abs(np.einsum("...ki,...kl->...il", rot_mats, rot_mats) - np.eye(3)).max(axis=(-2, -1))
    determinant = np.linalg.det(rot_mats)
    bad = (gram_error > ROTATION_TOLERANCE) | (determinant <= 0)
    if bad.any():
        frame, joint = np.argwhere(bad)[0]
        raise ValueError(
            f"{name}: frame {frame} joint {skeleton.JOINT_NAMES[joint]} is not a rotation "
            f"(max |R^T R - I| = {gram_error[frame, joint]:.3g}, allowed {ROTATION_TOLERANCE}; "
            f"det = {determinant[frame, joint]:.3g}, must be > 0)")


def _validated_inputs(joints, global_rot_mats, fps, units, rest_joints):
    joints = np.asarray(joints, np.float64)
    global_rot_mats = np.asarray(global_rot_mats, np.float64)
    if joints.ndim != 3 or joints.shape[1:] != (J, 3) or joints.shape[0] < 1:
        raise ValueError(f"joints: expected shape [T >= 1, {J}, 3], got {joints.shape}")
    if global_rot_mats.shape != (joints.shape[0], J, 3, 3):
        raise ValueError(f"global_rot_mats: expected shape [{joints.shape[0]}, {J}, 3, 3] (T from joints), "
                         f"got {global_rot_mats.shape}")
    for name, array in (("joints", joints), ("global_rot_mats", global_rot_mats)):
        if not np.isfinite(array).all():
            frame = int(np.argwhere(~np.isfinite(array))[0][0])
            raise ValueError(f"{name}: non-finite value at frame {frame}")
    _check_rotation_matrices(global_rot_mats, "global_rot_mats")
    if not (isinstance(fps, (int, float, np.integer, np.floating)) and np.isfinite(fps) and fps > 0):
        raise ValueError(f"fps: must be a finite number > 0, got {fps!r}")
    if units not in UNIT_SCALE:
        raise ValueError(f"units: must be one of {sorted(UNIT_SCALE)}, got {units!r}")
    rest_joints = skeleton.rest_joints() if rest_joints is None else rest_joints
    rest_joints = np.asarray(rest_joints, np.float64)
    if rest_joints.shape != (J, 3) or not np.isfinite(rest_joints).all():
        raise ValueError(f"rest_joints: expected finite values of shape ({J}, 3), got shape {rest_joints.shape}")
    return joints, global_rot_mats, rest_joints


def _numbers(values):
    # Adding 0.0 after rounding turns -0.0 into 0.0, so tiny negatives do not print as "-0.000000".
    return " ".join(f"{v:.6f}" for v in np.round(np.asarray(values, np.float64), 6) + 0.0)


def _hierarchy_lines(offsets, parents, names):
    children = children_of(parents)
    lines = ["HIERARCHY"]

    def emit(joint, depth):
        pad = "\t" * depth
        keyword = "ROOT" if parents[joint] < 0 else "JOINT"
        channels = (POSITION_CHANNELS + ROTATION_CHANNELS) if parents[joint] < 0 else ROTATION_CHANNELS
        lines.append(f"{pad}{keyword} {names[joint]}")
        lines.append(pad + "{")
        lines.append(pad + "\tOFFSET " + _numbers(offsets[joint]))
        lines.append(pad + f"\tCHANNELS {len(channels)} " + " ".join(channels))
        for child in children[joint]:
            emit(child, depth + 1)
        if not children[joint]:
            end = offsets[joint] * END_SITE_FRACTION
            lines.extend([pad + "\tEnd Site", pad + "\t{",
                          pad + "\t\tOFFSET " + _numbers(end), pad + "\t}"])
        lines.append(pad + "}")

    emit(parents.index(-1), 0)
    return lines


def write_bvh(path, joints, global_rot_mats, fps=30, units="m", rest_joints=None, tolerance_m=1e-3, replace=True):
    """Write a somaskel30 motion as BVH; returns the largest joint deviation in metres of what was written.

    joints [T, 30, 3] and global_rot_mats [T, 30, 3, 3] are world positions (m) and rotations (column
    vectors), as in the shared clips' posed_joints / global_rot_mats. units scales offsets and root
    positions ('m' or 'cm'). rest_joints [30, 3] (m) defaults to the shipped somaskel30 rest pose.
    The file encodes the root position and the rotations only; the returned deviation is
    max |FK(rest offsets, rotations) - joints|, and above tolerance_m (pass None to accept any) the file is
    not written and a ValueError names the frame and joint.
    """
    joints, global_rot_mats, rest_joints = _validated_inputs(joints, global_rot_mats, fps, units, rest_joints)
    encoded = np.asarray(kinematics.joints_from_rotations(global_rot_mats, joints[:, 0], rest_joints), np.float64)
    error = np.linalg.norm(encoded - joints, axis=-1)
    deviation = float(error.max())
    if tolerance_m is not None and deviation > tolerance_m:
        frame, joint = np.unravel_index(int(error.argmax()), error.shape)
        raise ValueError(
            f"joints: the BVH (root position + rotations on the rest skeleton) would move joint "
            f"{skeleton.JOINT_NAMES[joint]} at frame {frame} by {deviation:.4g} m, above tolerance_m = "
            f"{tolerance_m} m; joints and global_rot_mats disagree (pass tolerance_m=None to export the "
            f"rotation-driven pose anyway)")

    scale = UNIT_SCALE[units]
    parents = list(skeleton.PARENTS)
    offsets = skeleton.bone_offsets(rest_joints).astype(np.float64) * scale
    offsets[0] = rest_joints[0] * scale
    local = np.asarray(kinematics.local_rotations(global_rot_mats), np.float64)
    angles = matrix_to_zxy_degrees(local)  # [T, J, 3], joints in JOINT_NAMES order = hierarchy order
    root_channels = joints[:, 0] * scale - offsets[0]
    rows = np.concatenate([root_channels, angles.reshape(len(joints), -1)], axis=1)

    lines = _hierarchy_lines(offsets, parents, skeleton.JOINT_NAMES)
    lines += ["MOTION", f"Frames: {len(joints)}", f"Frame Time: {1.0 / fps:.9f}"]
    lines += [_numbers(row) for row in rows]
    path = os.path.abspath(path)
    staging = staged_files.staging_path(path)
    try:
        staging.write_text("\n".join(lines) + "\n")
    except OSError as error:  # a full disk: one line naming the file, no partial file left
        staging.unlink(missing_ok=True)
        raise ValueError(f"{path}: could not write the BVH ({error.strerror or type(error).__name__})") from None
    staged_files.commit(staging, path, replace=replace)
    return deviation


class _Tokens:
    """Whitespace tokens of a BVH file with their line numbers, for error messages."""

    def __init__(self, path):
        self.path = str(path)
        with open(path) as stream:
            self.items = [(token, number) for number, line in enumerate(stream, 1) for token in line.split()]
        self.position = 0

    def next(self, what):
        if self.position >= len(self.items):
            raise ValueError(f"{self.path}: file ends where {what} was expected")
        token, _ = self.items[self.position]
        self.position += 1
        return token

    def expect(self, word):
        token = self.next(repr(word))
        if token != word:
            raise ValueError(f"{self.path}:{self.line()}: expected {word!r}, got {token!r}")

    def number(self, what, kind=float):
        token = self.next(what)
        try:
            return kind(token)
        except ValueError:
            raise ValueError(f"{self.path}:{self.line()}: {what} must be a number, got {token!r}") from None

    def line(self):
        return self.items[self.position - 1][1]


def _parse_hierarchy(tokens):
    names, parents, offsets, channels = [], [], [], []
    tokens.expect("HIERARCHY")
    tokens.expect("ROOT")

    def joint(parent):
        index = len(names)
        names.append(tokens.next("a joint name"))
        parents.append(parent)
        tokens.expect("{")
        tokens.expect("OFFSET")
        offsets.append([tokens.number("OFFSET") for _ in range(3)])
        tokens.expect("CHANNELS")
        count = tokens.number("the channel count", int)
        own = [tokens.next("a channel name") for _ in range(count)]
        for channel in own:
            if channel not in POSITION_CHANNELS + ROTATION_CHANNELS:
                raise ValueError(f"{tokens.path}:{tokens.line()}: unknown channel {channel!r}")
        channels.append(own)
        while True:
            word = tokens.next("JOINT, End Site or '}'")
            if word == "}":
                return
            if word == "JOINT":
                joint(index)
            elif word == "End":
                tokens.expect("Site")
                tokens.expect("{")
                tokens.expect("OFFSET")
                [tokens.number("End Site OFFSET") for _ in range(3)]
                tokens.expect("}")
            else:
                raise ValueError(f"{tokens.path}:{tokens.line()}: expected JOINT, End Site or '}}', got {word!r}")

    joint(-1)
    return names, parents, np.array(offsets, np.float64), channels


@dataclasses.dataclass(frozen=True)
class ParsedBvh:
    """A BVH file as written: hierarchy, per-joint channel names, MOTION values [T, channels] (T may be 0)
    and the frame time as read (may be 0: the caller decides what is valid)."""

    path: str
    names: tuple
    parents: tuple
    offsets: np.ndarray
    channels: tuple
    motion: np.ndarray
    frame_time: float


def parse_bvh(path):
    """Parse a BVH file without judging its frame count or frame time (ValueError on malformed text)."""
    tokens = _Tokens(path)
    names, parents, offsets, channels = _parse_hierarchy(tokens)
    tokens.expect("MOTION")
    tokens.expect("Frames:")
    frame_count = tokens.number("Frames", int)
    tokens.expect("Frame")
    tokens.expect("Time:")
    frame_time = tokens.number("Frame Time")
    if frame_count < 0:
        raise ValueError(f"{tokens.path}: Frames must be >= 0, got {frame_count}")
    width = sum(len(c) for c in channels)
    values = tokens.items[tokens.position:]
    if len(values) != frame_count * width:
        raise ValueError(f"{tokens.path}: MOTION holds {len(values)} values, expected Frames x channels = "
                         f"{frame_count} x {width}")
    try:
        motion = np.array([float(token) for token, _ in values], np.float64).reshape(frame_count, width)
    except ValueError as error:
        raise ValueError(f"{tokens.path}: MOTION: {error}") from None
    return ParsedBvh(tokens.path, tuple(names), tuple(parents), offsets, tuple(tuple(c) for c in channels), motion,
                     frame_time)


def local_transforms(parsed):
    """(local_rot_mats [T, J, 3, 3], local_offsets [T, J, 3]) of a parsed file, in its own units.

    A non-root joint's position channels (6-channel rigs) replace its OFFSET axis by axis, so its offset may
    change per frame; the root's offset is OFFSET + its position channels. Rotation channels multiply in the
    order listed.
    """
    frame_count, joint_count = len(parsed.motion), len(parsed.names)
    local = np.empty((frame_count, joint_count, 3, 3))
    offsets = np.empty((frame_count, joint_count, 3))
    column = 0
    for index, own in enumerate(parsed.channels):
        rotation = np.broadcast_to(np.eye(3), (frame_count, 3, 3))
        is_root = parsed.parents[index] < 0
        position = np.zeros((frame_count, 3)) if is_root else np.tile(parsed.offsets[index], (frame_count, 1))
        for channel in own:
            value = parsed.motion[:, column]
            column += 1
            if channel in POSITION_CHANNELS:
                position[:, _AXES[channel[0]]] = value
            else:
                rotation = rotation @ _axis_rotation(channel[0], np.radians(value))
        local[:, index] = rotation
        offsets[:, index] = parsed.offsets[index] + position if is_root else position
    return local, offsets


def chain_transforms(local_rot_mats, local_offsets, parents):
    """(joints [T, J, 3], global_rot_mats [T, J, 3, 3]): each joint at parent + R_global[parent] @ offset,
    the root at its offset; parents must precede their children (as in a BVH hierarchy)."""
    joints = np.empty(local_offsets.shape)
    world = np.empty(local_rot_mats.shape)
    for index, parent in enumerate(parents):
        if parent < 0:
            joints[:, index] = local_offsets[:, index]
            world[:, index] = local_rot_mats[:, index]
        else:
            joints[:, index] = joints[:, parent] + np.einsum("tab,tb->ta", world[:, parent], local_offsets[:, index])
            world[:, index] = world[:, parent] @ local_rot_mats[:, index]
    return joints, world


def read_bvh(path):
    """Read a BVH file: (joints [T, J, 3], local_rot_mats [T, J, 3, 3], names, parents, fps).

    Positions are in the file's own units (what write_bvh's `units` chose); forward kinematics as
    local_transforms and chain_transforms say. End Sites are parsed and not returned.
    """
    parsed = parse_bvh(path)
    if len(parsed.motion) < 1 or not parsed.frame_time > 0:
        raise ValueError(f"{parsed.path}: Frames must be >= 1 and Frame Time > 0, got {len(parsed.motion)}, "
                         f"{parsed.frame_time}")
    local, offsets = local_transforms(parsed)
    joints, _ = chain_transforms(local, offsets, parsed.parents)
    return joints, local, parsed.names, parsed.parents, round(1.0 / parsed.frame_time, 6)
