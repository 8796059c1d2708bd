"""The 369-d per-frame motion features (somaskel30, 30 fps): the one home of their layout.

Axis letters: T frames, J joints (30). Every function takes leading batch axes [..., T, 369].
Conventions (../shared/docs/MOTION_FORMAT.md): metres, Y up, ground plane XZ, +Z forward at heading 0,
the character's left is +X in the rest pose; the heading theta has facing direction (x, z) = (sin θ, cos θ).
"""

import jax.numpy as jnp

from t2mjax import skeleton

NUM_FEATURES = 369
J = skeleton.NUM_JOINTS

# The layout. MOTION_FORMAT.md is the source; a correction to it is a change here only.
ROOT = slice(0, 3)  # smoothed root x, z; y = raw pelvis height
HEADING = slice(3, 5)  # (cos θ, sin θ)
LOCAL_POSITIONS = slice(5, 5 + 3 * J)  # joint position minus the smoothed root's ground point
ROT6D = slice(LOCAL_POSITIONS.stop, LOCAL_POSITIONS.stop + 6 * J)  # global rotation, columns 0 and 1
VELOCITIES = slice(ROT6D.stop, ROT6D.stop + 3 * J)  # global linear velocity, m/s
CONTACTS = slice(VELOCITIES.stop, VELOCITIES.stop + 4)  # LeftFoot, LeftToeBase, RightFoot, RightToeBase
assert CONTACTS.stop == NUM_FEATURES


def _check_features(features):
    if features.shape[-1] != NUM_FEATURES:
        raise ValueError(f"features: last axis must be {NUM_FEATURES}, got shape {features.shape}")


def root(features):
    """Smoothed root [..., T, 3] (x, pelvis height y, z)."""
    _check_features(features)
    return features[..., ROOT]


def heading_angle(features):
    """Heading θ [..., T] in radians, from the stored (cos θ, sin θ)."""
    _check_features(features)
    cos_sin = features[..., HEADING]
    return jnp.arctan2(cos_sin[..., 1], cos_sin[..., 0])


def local_positions(features):
    """Joint positions relative to the smoothed root's ground point [..., T, J, 3]."""
    _check_features(features)
    return features[..., LOCAL_POSITIONS].reshape(features.shape[:-1] + (J, 3))


def global_rotations(features):
    """Global joint rotation matrices [..., T, J, 3, 3] from the stored 6D columns."""
    _check_features(features)
    return rot6d_to_matrix(features[..., ROT6D].reshape(features.shape[:-1] + (J, 6)))


def velocities(features):
    """Global joint linear velocities [..., T, J, 3], m/s."""
    _check_features(features)
    return features[..., VELOCITIES].reshape(features.shape[:-1] + (J, 3))


def contacts(features):
    """Foot contact channels [..., T, 4] as stored (0/1 labels, or model output before thresholding)."""
    _check_features(features)
    return features[..., CONTACTS]


def features_to_joints(features):
    """Global joint positions [..., T, J, 3]: local positions plus the smoothed root's ground point."""
    ground = root(features) * jnp.array([1.0, 0.0, 1.0], features.dtype)
    return local_positions(features) + ground[..., None, :]


def _normalize(vectors, eps=1e-8):
    return vectors / jnp.sqrt(jnp.sum(vectors * vectors, axis=-1, keepdims=True) + eps * eps)


def rot6d_to_matrix(rot6d):
    """[..., 6] -> [..., 3, 3]; columns x = n(a), z = n(x × b), y = z × x (MOTION_FORMAT.md)."""
    a, b = rot6d[..., :3], rot6d[..., 3:]
    x = _normalize(a)
    z = _normalize(jnp.cross(x, b))
    y = jnp.cross(z, x)
    return jnp.stack([x, y, z], axis=-1)


def matrix_to_rot6d(matrices):
    """[..., 3, 3] -> [..., 6]: column 0 then column 1."""
    return jnp.concatenate([matrices[..., :, 0], matrices[..., :, 1]], axis=-1)


def yaw_matrix(angle):
    """R_y(a) [..., 3, 3] = [[cos a, 0, sin a], [0, 1, 0], [-sin a, 0, cos a]]; turns heading θ into θ + a."""
    angle = jnp.asarray(angle)
    cos, sin = jnp.cos(angle), jnp.sin(angle)
    zero, one = jnp.zeros_like(angle), jnp.ones_like(angle)
    rows = [
        jnp.stack([cos, zero, sin], -1),
        jnp.stack([zero, one, zero], -1),
        jnp.stack([-sin, zero, cos], -1),
    ]
    return jnp.stack(rows, -2)


def heading_from_joints(joints):
    """Heading θ [..., T] from global joints [..., T, J, 3]: θ = atan2(d_z, −d_x), d = p(RightLeg) − p(LeftLeg)."""
    across = joints[..., skeleton.RIGHT_HIP, :] - joints[..., skeleton.LEFT_HIP, :]
    return jnp.arctan2(across[..., 2], -across[..., 0])


def rotate_y(features, angle):
    """Yaw the whole clip by `angle` about +Y through the world origin.

    `angle` is a scalar, one angle per clip [...], or one per frame [..., T]. Positions, velocities and the
    root rotate as 3-vectors, global rotations are left-multiplied by R_y, the heading gains `angle`,
    contacts are untouched.
    """
    _check_features(features)
    angle = jnp.asarray(angle, features.dtype)
    frame_shape = features.shape[:-1]
    if angle.ndim < len(frame_shape):  # one angle per clip: repeat it over frames
        angle = jnp.broadcast_to(angle[..., None], frame_shape)
    rot = yaw_matrix(angle)  # [..., T, 3, 3]
    rotated_root = jnp.einsum("...ij,...j->...i", rot, root(features))
    rotated_local = jnp.einsum("...ij,...kj->...ki", rot, local_positions(features))
    rotated_rot = jnp.einsum("...ij,...kjl->...kil", rot, global_rotations(features))
    rotated_vel = jnp.einsum("...ij,...kj->...ki", rot, velocities(features))
    theta = heading_angle(features) + angle
    return assemble(rotated_root, theta, rotated_local, rotated_rot, rotated_vel, contacts(features))


def translate_xz(features, offset_xz):
    """Shift the clip on the ground by offset_xz [..., 2] (or [..., T, 2]); only the root moves."""
    _check_features(features)
    offset_xz = jnp.asarray(offset_xz, features.dtype)
    if offset_xz.ndim < features.ndim:
        offset_xz = offset_xz[..., None, :]
    shift = jnp.stack([offset_xz[..., 0], jnp.zeros_like(offset_xz[..., 0]), offset_xz[..., 1]], -1)
    return features.at[..., ROOT].add(shift)


def assemble(root_xyz, theta, local, rotations, joint_velocities, foot_contacts):
    """Pack the parts back into [..., T, 369]; `rotations` are matrices [..., T, J, 3, 3]."""
    lead = root_xyz.shape[:-1]
    heading = jnp.stack([jnp.cos(theta), jnp.sin(theta)], -1)
    parts = [
        root_xyz,
        heading,
        local.reshape(lead + (3 * J,)),
        matrix_to_rot6d(rotations).reshape(lead + (6 * J,)),
        joint_velocities.reshape(lead + (3 * J,)),
        foot_contacts,
    ]
    return jnp.concatenate([jnp.asarray(p, root_xyz.dtype) for p in parts], axis=-1)


# Foot-contact label rule (MOTION_FORMAT.md); encode_features and the metrics both use it.
CONTACT_SPEED = 0.15  # m/s
CONTACT_HEIGHT = 0.10  # m


def joint_velocities(joints, fps=30.0):
    """fps x (p[t+1] − p[t]) [..., T, J, 3]; the last frame copies the previous one (T >= 2)."""
    if joints.shape[-3] < 2:
        raise ValueError(f"joints: need at least 2 frames for velocities, got shape {joints.shape}")
    forward = (joints[..., 1:, :, :] - joints[..., :-1, :, :]) * fps
    return jnp.concatenate([forward, forward[..., -1:, :, :]], axis=-3)


def contact_labels(joints, fps=30.0):
    """0/1 contacts [..., T, 4] for the FOOT_JOINTS: speed < 0.15 m/s and height < 0.10 m."""
    feet = joints[..., skeleton.FOOT_JOINTS, :]
    speed = jnp.linalg.norm(joint_velocities(joints, fps)[..., skeleton.FOOT_JOINTS, :], axis=-1)
    return ((speed < CONTACT_SPEED) & (feet[..., 1] < CONTACT_HEIGHT)).astype(joints.dtype)
