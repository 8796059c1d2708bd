"""Forward kinematics on somaskel30 and global <-> local (parent-relative) joint rotations.

Axis letters: T frames, J joints (30). Leading batch axes [..., T, J, 3, 3] everywhere.

Convention of the shared data (verified on the 8 kimodo-soma30 clips: max error 5.6e-7 m in float64 and
9.5e-7 m with this float32 code; tests/test_kinematics.py, bench/motion_features.py): a child joint sits at its parent plus the PARENT's global rotation applied
to the rest-pose offset, p[j] = p[parent] + R_global[parent] @ (rest[j] - rest[parent]). The joint's own
rotation therefore orients its children, and the rotations of leaf joints (eyes, finger ends, toes' tips)
do not move any position.
Local rotations: R_global[j] = R_global[parent] @ R_local[j]; the root's local rotation is its global one.
fit_bone_lengths puts joint positions back on the rest pose's bone lengths (every decoded body, docs/PIPELINE.md).
"""

import jax.numpy as jnp
import numpy as np

from t2mjax.geometry import skeleton

J = skeleton.NUM_JOINTS
_PARENTS = np.array(skeleton.PARENTS)


def _bone_chains():
    """[J, J-1] 0/1: entry (j, b-1) is 1 when bone b (joint b's link to its parent) lies between j and the root."""
    chains = np.zeros((J, J - 1), np.float32)
    for joint in range(1, J):
        chains[joint] = chains[_PARENTS[joint]]
        chains[joint, joint - 1] = 1.0
    return chains


_BONE_CHAINS = _bone_chains()


def _check_rotations(rotations, name):
    if rotations.shape[-3:] != (J, 3, 3):
        raise ValueError(f"{name}: expected shape [..., {J}, 3, 3], got {rotations.shape}")


def _rest_bones(rest_joints):
    """[J-1, 3] rest-pose vector of each bone, joint j minus its parent (j = 1..29): the traceable twin of
    skeleton.bone_offsets, so the rest pose can be a jit argument."""
    return rest_joints[1:] - rest_joints[_PARENTS[1:]]


def joints_from_rotations(global_rot_mats, root_position, rest_joints):
    """Global joint positions [..., T, J, 3] from global rotations [..., T, J, 3, 3], the pelvis position
    [..., T, 3] and the rest pose [J, 3] (somaskel30_rest_joints.npy)."""
    global_rot_mats = jnp.asarray(global_rot_mats)
    _check_rotations(global_rot_mats, "global_rot_mats")
    root_position = jnp.asarray(root_position, global_rot_mats.dtype)
    if root_position.shape != global_rot_mats.shape[:-3] + (3,):
        raise ValueError(f"root_position: expected shape {global_rot_mats.shape[:-3] + (3,)}, "
                         f"got {root_position.shape}")
    rest_joints = jnp.asarray(rest_joints, global_rot_mats.dtype)
    if rest_joints.shape != (J, 3):
        raise ValueError(f"rest_joints: expected shape ({J}, 3), got {rest_joints.shape}")
    # Each bone's world-space vector; positions are then sums along the chain to the root.
    parent_rotations = global_rot_mats[..., _PARENTS[1:], :, :]
    bones = jnp.einsum("...jab,jb->...ja", parent_rotations, _rest_bones(rest_joints))
    chains = jnp.asarray(_BONE_CHAINS, global_rot_mats.dtype)
    return root_position[..., None, :] + jnp.einsum("jb,...bc->...jc", chains, bones)


def fit_bone_lengths(joints, rest_joints):
    """Joints [..., J, 3] with every bone (joint minus parent) at the rest pose's length and its own direction,
    the root where it was: the one pose on the skeleton with the input's bone directions. Length errors add up
    along a chain, so a foot moves by the sum of its leg bones' errors. A bone shorter than 1e-6 m has no
    direction and takes the rest pose's (not turned with the body); gradients stay finite there."""
    joints = jnp.asarray(joints)
    joints = joints.astype(jnp.result_type(joints.dtype, jnp.float32))
    if joints.shape[-2:] != (J, 3):
        raise ValueError(f"joints: expected shape [..., {J}, 3], got {joints.shape}")
    offsets = _rest_bones(jnp.asarray(rest_joints, joints.dtype))
    rest_lengths = jnp.sqrt(jnp.sum(offsets * offsets, axis=-1))
    bones = joints[..., 1:, :] - joints[..., _PARENTS[1:], :]
    squared = jnp.sum(bones * bones, axis=-1, keepdims=True)
    has_direction = squared > 1e-12
    # The inner where keeps the square root's gradient finite on the bones it does not use.
    length = jnp.sqrt(jnp.where(has_direction, squared, 1.0))
    fitted = jnp.where(has_direction, bones * (rest_lengths[:, None] / length), offsets)
    chains = jnp.asarray(_BONE_CHAINS, joints.dtype)
    return joints[..., :1, :] + jnp.einsum("jb,...bc->...jc", chains, fitted)


def local_rotations(global_rot_mats):
    """Parent-relative rotations [..., J, 3, 3]: R_local[j] = R_global[parent]^T @ R_global[j]."""
    global_rot_mats = jnp.asarray(global_rot_mats)
    _check_rotations(global_rot_mats, "global_rot_mats")
    parent_rotations = global_rot_mats[..., _PARENTS[1:], :, :]
    children = jnp.einsum("...jba,...jbc->...jac", parent_rotations, global_rot_mats[..., 1:, :, :])
    return jnp.concatenate([global_rot_mats[..., :1, :, :], children], axis=-3)


def global_rotations(local_rot_mats):
    """World rotations [..., J, 3, 3] from parent-relative ones (inverse of local_rotations)."""
    local_rot_mats = jnp.asarray(local_rot_mats)
    _check_rotations(local_rot_mats, "local_rot_mats")
    world = [local_rot_mats[..., 0, :, :]]
    for joint in range(1, J):
        world.append(world[_PARENTS[joint]] @ local_rot_mats[..., joint, :, :])
    return jnp.stack(world, axis=-3)
