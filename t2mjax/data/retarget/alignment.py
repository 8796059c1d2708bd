"""Rest-pose alignment: the rotation each driving source joint has when the source stands in SOMA's rest pose.

Axis letters: J joints. Everything is in SOMA's world axes (the map's `to_soma` applied).
No source pose is assumed to be a T-pose. In the source's zero pose (every rotation identity) each joint's
local frame is the world frame, so a bone's zero-pose direction is its local direction. The alignment Q[j] of
the source joint driving SOMA joint j is the rotation that takes
- the zero-pose direction from that joint to each driven SOMA descendant's source (found through rigid and
  interpolated joints) onto the same bone in SOMA's rest pose, and
- each local axis the map declares onto its declared SOMA direction.
With two or more such bones (pelvis, chest) Q is their least-squares fit (Kabsch); otherwise the first bone (or
declared axis) is matched exactly and the next non-parallel direction fixes the twist about it. SOMA's global
rotation is then R_soma[j] = R_source[j] @ Q[j]^T: the source's rotation away from SOMA's rest pose.
"""

import numpy as np

from t2mjax.files import bvh as bvh_io
from t2mjax.geometry import skeleton

PARALLEL = 1e-3  # |sin| of the angle below which two directions cannot fix a twist


_CHILDREN = bvh_io.children_of(skeleton.PARENTS)


def driven_descendants(skeleton_map, joint):
    """SOMA joints below `joint` that a source drives, reached through rigid and interpolated joints only."""
    found = []
    for child in _CHILDREN[joint]:
        if skeleton.JOINT_NAMES[child] in skeleton_map.sources:
            found.append(child)
        else:
            found += driven_descendants(skeleton_map, child)
    return found


def _unit(vector):
    return vector / np.linalg.norm(vector)


def _kabsch(sources, targets):
    """The rotation R minimising sum |R s - t|^2 over unit direction pairs."""
    covariance = sum(np.outer(_unit(s), _unit(t)) for s, t in zip(sources, targets))
    u, _, vt = np.linalg.svd(covariance)
    sign = np.sign(np.linalg.det(vt.T @ u.T))
    return vt.T @ np.diag([1.0, 1.0, sign]) @ u.T


def _not_parallel(first, second):
    return np.linalg.norm(np.cross(_unit(first), _unit(second))) > PARALLEL


def _spans_two_directions(vectors):
    """True when some vector is not parallel to the first: then the bones alone fix the whole rotation."""
    return any(_not_parallel(vectors[0], v) for v in vectors[1:])


def _frame(first, second):
    e1 = _unit(first)
    e2 = _unit(second - (second @ e1) * e1)
    return np.stack([e1, e2, np.cross(e1, e2)], axis=1)


def _two_directions(sources, targets, where):
    """First pair matched exactly, the first later pair not parallel to it fixes the twist."""
    for index in range(1, len(sources)):
        if _not_parallel(sources[0], sources[index]) and _not_parallel(targets[0], targets[index]):
            return _frame(targets[0], targets[index]) @ _frame(sources[0], sources[index]).T
    raise ValueError(f"{where}: one direction cannot fix a rotation; declare (another) non-parallel local "
                     f"axis in its 'axes' (docs/RETARGET.md)")


def rest_alignment(skeleton_map, zero_pose, names):
    """{SOMA joint index: Q [3, 3]} for every driven SOMA joint.

    zero_pose [J_source, 3]: the source joints with every rotation identity, in SOMA axes (any unit);
    names: the source joint names in that order.
    """
    index = {name: position for position, name in enumerate(names)}
    rest = skeleton.rest_joints().astype(np.float64)
    alignment = {}
    for soma_name, source_name in skeleton_map.sources.items():
        joint = skeleton.JOINT_INDEX[soma_name]
        where = f"{skeleton_map.path}: joints.{soma_name}"
        sources, targets = [], []
        for descendant in driven_descendants(skeleton_map, joint):
            descendant_source = skeleton_map.sources[skeleton.JOINT_NAMES[descendant]]
            bone = zero_pose[index[descendant_source]] - zero_pose[index[source_name]]
            if np.linalg.norm(bone) > 1e-9:
                sources.append(bone)
                targets.append(rest[descendant] - rest[joint])
        bones_fix_it = _spans_two_directions(sources)
        for local, soma in skeleton_map.axes[soma_name]:
            sources.append(skeleton_map.to_soma @ local)
            targets.append(soma)
        if bones_fix_it:
            alignment[joint] = _kabsch(sources, targets)
        else:
            alignment[joint] = _two_directions(sources, targets, where)
    return alignment
