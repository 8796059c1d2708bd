"""The 369-d per-frame motion features (somaskel30, 30 fps): the one home of their layout.

Axis letters: T frames, J joints (30). Every function takes leading batch axes [..., T, 369].
Conventions (../shared/docs/MOTION_FORMAT.md): metres, Y up, ground plane XZ, +Z forward at heading 0,
the character's left is +X in the rest pose; the heading theta has facing direction (x, z) = (sin θ, cos θ).

Contents: the layout slices and accessors; features_to_joints (decode, no integration) and encode_features
(joints + global rotations -> 369, with the root smoother of t2mjax.geometry.smoothing and the contact rule);
rot6d <-> matrix, heading, rotate_y / translate_xz, canonicalize / uncanonicalize; normalise / denormalise
and the 310 <-> 369 active-dims scatter; the root mode (absolute or per-frame delta dims 0:5).
Forward kinematics from rotations lives in t2mjax.geometry.kinematics.
"""

import enum

import jax.numpy as jnp
import numpy as np

from t2mjax.core import numerics
from t2mjax.geometry import angles, skeleton, smoothing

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
    return angles.theta_from_cos_sin(features[..., HEADING])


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
    return vectors / numerics.smooth_norm(vectors, eps, keepdims=True)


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


def encode_features(posed_joints, global_rot_mats, fps=30.0, root_xz=None):
    """369-d features [..., T, 369] from global joints [..., T, J, 3] and global rotations [..., T, J, 3, 3].

    Root x, z: the pelvis path through smoothing.smooth_root_xz (Kimodo's schedule), or `root_xz`
    [..., T, 2] when given (e.g. from smoothing.smooth_root_xz_padded); root y: the raw pelvis height;
    heading from the hips; local positions relative to the smoothed root's ground point; rot6d of the
    global rotations; velocities and contacts by the rules above. T >= 2.
    """
    posed_joints = jnp.asarray(posed_joints, jnp.float32)
    global_rot_mats = jnp.asarray(global_rot_mats, jnp.float32)
    if posed_joints.ndim < 3 or posed_joints.shape[-2:] != (J, 3):
        raise ValueError(f"posed_joints: expected shape [..., T, {J}, 3], got {posed_joints.shape}")
    if global_rot_mats.shape != posed_joints.shape[:-1] + (3, 3):
        raise ValueError(f"global_rot_mats: expected shape {posed_joints.shape[:-1] + (3, 3)} to match "
                         f"posed_joints, got {global_rot_mats.shape}")
    pelvis = posed_joints[..., skeleton.PELVIS, :]
    if root_xz is None:
        smoothed_xz = smoothing.smooth_root_xz(pelvis[..., (0, 2)])
    else:
        smoothed_xz = jnp.asarray(root_xz, jnp.float32)
        if smoothed_xz.shape != pelvis.shape[:-1] + (2,):
            raise ValueError(f"root_xz: expected shape {pelvis.shape[:-1] + (2,)} to match posed_joints, "
                             f"got {smoothed_xz.shape}")
    root_xyz = jnp.stack([smoothed_xz[..., 0], pelvis[..., 1], smoothed_xz[..., 1]], axis=-1)
    ground = root_xyz * jnp.array([1.0, 0.0, 1.0], jnp.float32)
    local = posed_joints - ground[..., None, :]
    return assemble(
        root_xyz,
        heading_from_joints(posed_joints),
        local,
        global_rot_mats,
        joint_velocities(posed_joints, fps),
        contact_labels(posed_joints, fps),
    )


def canonicalize(features):
    """Turn and shift each clip so that frame 0 has heading 0 and its root x, z at the origin.

    Returns (features_canon, yaw [...], offset_xz [..., 2]) with
    features_canon = translate_xz(rotate_y(features, yaw), offset_xz); uncanonicalize undoes it.
    """
    _check_features(features)
    yaw = -heading_angle(features)[..., 0]
    turned = rotate_y(features, yaw)
    offset_xz = -root(turned)[..., 0, :][..., (0, 2)]
    return translate_xz(turned, offset_xz), yaw, offset_xz


def uncanonicalize(features_canon, yaw, offset_xz):
    """The inverse of canonicalize: rotate_y(translate_xz(features_canon, -offset_xz), -yaw)."""
    return rotate_y(translate_xz(features_canon, -jnp.asarray(offset_xz)), -jnp.asarray(yaw))


# Normalisation with the bundle's stats and the 310 <-> 369 active-dims scatter.

def _check_stats_shape(features, mean, std):
    for name, stat in (("mean", mean), ("std", std)):
        if stat.shape != features.shape[-1:]:
            raise ValueError(f"{name}: expected shape ({features.shape[-1]},) to match the features' last axis, "
                             f"got {stat.shape}")


def normalise(features, mean, std):
    """(features - mean) / std over the last axis (369 or the 310 active dims)."""
    features, mean, std = jnp.asarray(features), jnp.asarray(mean), jnp.asarray(std)
    _check_stats_shape(features, mean, std)
    return (features - mean) / std


def denormalise(features, mean, std):
    """features * std + mean: the inverse of normalise."""
    features, mean, std = jnp.asarray(features), jnp.asarray(mean), jnp.asarray(std)
    _check_stats_shape(features, mean, std)
    return features * std + mean




def check_active_dims(active_dims):
    """ActiveDims.npy as an int array: 1-D, unique indices in [0, 369). Returns (active, inactive ascending)."""
    active = np.asarray(active_dims)
    if active.ndim != 1 or active.size == 0:
        raise ValueError(f"active_dims: expected a non-empty 1-D index array, got shape {active.shape}")
    if not np.issubdtype(active.dtype, np.integer):
        if not np.all(np.isfinite(active)) or np.any(active != np.round(active)):
            raise ValueError(f"active_dims: entries must be integers, got dtype {active.dtype}")
        active = active.astype(np.int64)
    if active.min() < 0 or active.max() >= NUM_FEATURES:
        raise ValueError(f"active_dims: indices must lie in [0, {NUM_FEATURES - 1}], got range "
                         f"[{active.min()}, {active.max()}]")
    values, counts = np.unique(active, return_counts=True)
    if np.any(counts > 1):
        raise ValueError(f"active_dims: indices must be unique; repeated: {values[counts > 1][:10].tolist()}")
    inactive = np.setdiff1d(np.arange(NUM_FEATURES), active)
    return active, inactive


def expand_active(f310, active_dims, const_fill):
    """Scatter the active dims [..., A] back into [..., 369]; the inactive dims (ascending) get const_fill."""
    active, inactive = check_active_dims(active_dims)
    f310 = jnp.asarray(f310)
    if f310.shape[-1] != active.size:
        raise ValueError(f"f310: last axis must equal len(active_dims) = {active.size}, got shape {f310.shape}")
    const_fill = jnp.asarray(const_fill, f310.dtype)
    if const_fill.shape != (inactive.size,):
        raise ValueError(f"const_fill: expected shape ({inactive.size},) = 369 - len(active_dims), "
                         f"got {const_fill.shape}")
    full = jnp.zeros(f310.shape[:-1] + (NUM_FEATURES,), f310.dtype)
    full = full.at[..., active].set(f310)
    return full.at[..., inactive].set(jnp.broadcast_to(const_fill, f310.shape[:-1] + const_fill.shape))


def reduce_active(f369, active_dims):
    """The active dims [..., A] of [..., 369], in the order of active_dims."""
    active, _ = check_active_dims(active_dims)
    f369 = jnp.asarray(f369)
    _check_features(f369)
    return f369[..., active]


# Root mode: how dims 0:5 are stored (MOTION_FORMAT.md, last paragraph).

class RootMode(str, enum.Enum):
    """'absolute' (Kimodo): dims 0:5 as in the table above.

    'delta': dims 0:5 as per-frame changes, every other dim unchanged. Frame 0 holds the absolute values.
    For t >= 1: dims 0 and 2 hold the world-frame displacement of the smoothed root, x[t] - x[t-1] and
    z[t] - z[t-1] (m per frame, not m/s); dim 1 keeps the absolute root height y[t]; dims 3:5 hold
    (cos d, sin d) with d = θ[t] − θ[t-1] the heading change, wrapped to [−π, π) (angles.wrap_angle).
    """

    ABSOLUTE = "absolute"
    DELTA = "delta"


# Absolute root x/z std over a dataset is metres (~1.4 m); a per-frame delta's is centimetres.
ROOT_MODE_STD_THRESHOLD = 0.3  # m
_ROOT_X, _ROOT_Y, _ROOT_Z = ROOT.start, ROOT.start + 1, ROOT.start + 2


def detect_root_mode(std, active_dims=None):
    """(RootMode, reason) read off Std.npy: root x/z std above 0.3 m means absolute, below means delta.

    `std` is 369-long, or as long as `active_dims` (then root x and z must both be active).
    """
    std = np.asarray(std, np.float64)
    if std.ndim != 1:
        raise ValueError(f"std: expected a 1-D array, got shape {std.shape}")
    if std.size == NUM_FEATURES:
        x_std, z_std = std[_ROOT_X], std[_ROOT_Z]
    elif active_dims is not None:
        active, _ = check_active_dims(active_dims)
        if std.size != active.size:
            raise ValueError(f"std: length {std.size} matches neither {NUM_FEATURES} nor len(active_dims) = "
                             f"{active.size}")
        position = {int(dim): i for i, dim in enumerate(active)}
        if _ROOT_X not in position or _ROOT_Z not in position:
            raise ValueError("active_dims: root x (dim 0) and z (dim 2) must both be active to read the root mode")
        x_std, z_std = std[position[_ROOT_X]], std[position[_ROOT_Z]]
    else:
        raise ValueError(f"std: length {std.size} is not {NUM_FEATURES}; pass active_dims for a reduced std")
    below = [value < ROOT_MODE_STD_THRESHOLD for value in (x_std, z_std)]
    if below[0] != below[1]:
        raise ValueError(f"std: root x std {x_std:.4f} m and z std {z_std:.4f} m disagree about the root mode "
                         f"(threshold {ROOT_MODE_STD_THRESHOLD} m)")
    mode = RootMode.DELTA if below[0] else RootMode.ABSOLUTE
    relation = "<" if below[0] else ">="
    kind = "per-frame deltas" if below[0] else "absolute positions"
    reason = (f"Std.npy root x/z std = {x_std:.4f}/{z_std:.4f} m {relation} {ROOT_MODE_STD_THRESHOLD} m: "
              f"dims 0:5 are {kind} (root mode '{mode.value}')")
    return mode, reason


def from_absolute(features, mode):
    """Absolute-layout features -> the layout of `mode` (identity for 'absolute')."""
    mode = RootMode(mode)
    _check_features(features)
    if mode is RootMode.ABSOLUTE:
        return features
    features = jnp.asarray(features)
    ground = features[..., (_ROOT_X, _ROOT_Z)]
    ground_delta = jnp.concatenate([ground[..., :1, :], ground[..., 1:, :] - ground[..., :-1, :]], axis=-2)
    theta = heading_angle(features)
    turn = jnp.concatenate([theta[..., :1], angles.wrap_angle(theta[..., 1:] - theta[..., :-1])], axis=-1)
    features = features.at[..., _ROOT_X].set(ground_delta[..., 0]).at[..., _ROOT_Z].set(ground_delta[..., 1])
    return features.at[..., HEADING].set(jnp.stack([jnp.cos(turn), jnp.sin(turn)], axis=-1))


def to_absolute(features, mode):
    """Features in the layout of `mode` -> the absolute layout (identity for 'absolute')."""
    mode = RootMode(mode)
    _check_features(features)
    if mode is RootMode.ABSOLUTE:
        return features
    features = jnp.asarray(features)
    ground = jnp.cumsum(features[..., (_ROOT_X, _ROOT_Z)], axis=-2)
    theta = jnp.cumsum(angles.theta_from_cos_sin(features[..., HEADING]), axis=-1)
    features = features.at[..., _ROOT_X].set(ground[..., 0]).at[..., _ROOT_Z].set(ground[..., 1])
    return features.at[..., HEADING].set(jnp.stack([jnp.cos(theta), jnp.sin(theta)], axis=-1))
