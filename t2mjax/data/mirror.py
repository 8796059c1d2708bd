"""Left/right mirroring of SOMA-30 motion (augmentation): x -> -x with Left*/Right* joints swapped.

Axis letters: T frames, J joints (30).
With M = diag(-1, 1, 1): positions p -> M p[swap], rotations R -> M R[swap] M, velocities like positions,
the heading theta -> -theta, contact channels (LeftFoot, LeftToeBase, RightFoot, RightToeBase) swapped
left for right, and "left"/"right" swapped in captions. On 369-d features every output column is one
input column times +1 or -1, so mirror_features(mirror_features(x)) == x bit for bit. Works on numpy and
JAX arrays alike.
"""

import re

import numpy as np

from t2mjax.geometry import motion, skeleton

J = skeleton.NUM_JOINTS
AXIS_SIGNS = np.array([-1.0, 1.0, 1.0])  # the diagonal of M


def _joint_swap():
    swap = np.arange(J)
    for index, name in enumerate(skeleton.JOINT_NAMES):
        for side, other in (("Left", "Right"), ("Right", "Left")):
            if name.startswith(side):
                swap[index] = skeleton.JOINT_INDEX[other + name[len(side):]]
    return swap


JOINT_SWAP = _joint_swap()  # joint j of the mirrored clip is joint JOINT_SWAP[j] of the original, reflected
CONTACT_SWAP = np.array([2, 3, 0, 1])  # over the contact channels' FOOT_JOINTS order


def _feature_map():
    """(source column [369], sign [369]): mirrored[..., c] = sign[c] * features[..., source[c]]."""
    source, sign = np.arange(motion.NUM_FEATURES), np.ones(motion.NUM_FEATURES)
    sign[motion.ROOT] = AXIS_SIGNS
    sign[motion.HEADING] = (1.0, -1.0)  # (cos, sin) of -theta
    rot_signs = np.concatenate([AXIS_SIGNS * AXIS_SIGNS[0], AXIS_SIGNS * AXIS_SIGNS[1]])  # (M R M)[i, c] sign
    for block, width, signs in ((motion.LOCAL_POSITIONS, 3, AXIS_SIGNS), (motion.ROT6D, 6, rot_signs),
                                (motion.VELOCITIES, 3, AXIS_SIGNS)):
        for joint in range(J):
            columns = block.start + width * joint + np.arange(width)
            source[columns] = block.start + width * JOINT_SWAP[joint] + np.arange(width)
            sign[columns] = signs
    source[motion.CONTACTS] = motion.CONTACTS.start + CONTACT_SWAP
    return source, sign


FEATURE_SOURCE, FEATURE_SIGN = _feature_map()
assert np.array_equal(FEATURE_SOURCE[FEATURE_SOURCE], np.arange(motion.NUM_FEATURES))  # an involution


def mirror_joints(joints):
    """[..., J, 3] global (or local) positions or velocities."""
    return joints[..., JOINT_SWAP, :] * AXIS_SIGNS.astype(np.float32)


def mirror_rotations(rotations):
    """[..., J, 3, 3] global rotations: M R[swap] M."""
    signs = (AXIS_SIGNS[:, None] * AXIS_SIGNS[None, :]).astype(np.float32)
    return rotations[..., JOINT_SWAP, :, :] * signs


def mirror_features(features):
    """[..., 369] features of the mirrored clip (module docstring)."""
    if features.shape[-1] != motion.NUM_FEATURES:
        raise ValueError(f"features: last axis must be {motion.NUM_FEATURES}, got shape {features.shape}")
    return features[..., FEATURE_SOURCE] * FEATURE_SIGN.astype(np.float32)


_SIDE_WORDS = {"left": "right", "right": "left", "clockwise": "counterclockwise",
               "counterclockwise": "clockwise", "counter-clockwise": "clockwise", "anticlockwise": "clockwise",
               "anti-clockwise": "clockwise"}
# Whole words only (also leftward(s), rightmost, left-hand): "leftover" or "rightly" stay.
_SIDE_PATTERN = re.compile(r"\b(counter-clockwise|anti-clockwise|counterclockwise|anticlockwise|clockwise|left|right)"
                           r"(wards?|most)?\b", re.IGNORECASE)


def _same_case(word, like):
    if like.isupper():
        return word.upper()
    return word.capitalize() if like[0].isupper() else word


def mirror_caption(text):
    """Swap left and right (and clockwise / counterclockwise) in a caption, keeping each word's case."""
    def swap(match):
        side, suffix = match.group(1), match.group(2) or ""
        return _same_case(_SIDE_WORDS[side.lower()], side) + suffix
    return _SIDE_PATTERN.sub(swap, text)
