"""Numpy foot metrics for one clip, written from ../shared/docs/MOTION_FORMAT.md ("Metrics"), for tests that
score many clips of different lengths (t2mjax.geometry.metrics would compile once per length).

Velocities: fps x (p[t+1] - p[t]), the last frame copying the previous one; foot joints LeftFoot,
LeftToeBase, RightFoot, RightToeBase (24, 25, 28, 29); contacts above 0.5 count as predicted.
"""

import numpy as np

FOOT_JOINTS = (24, 25, 28, 29)
CONTACT_SPEED, CONTACT_HEIGHT = 0.15, 0.10


def foot_speeds(joints, fps=30.0):
    """[T, 4] speeds (m/s) of the foot joints of global joints [T, 30, 3] (T >= 2)."""
    feet = np.asarray(joints, np.float64)[:, FOOT_JOINTS]
    steps = np.linalg.norm(np.diff(feet, axis=0), axis=-1) * fps
    return np.concatenate([steps, steps[-1:]], axis=0)


def foot_skate(joints, contacts, fps=30.0):
    """Mean foot-joint speed (m/s) over the (frame, joint) pairs in predicted contact; 0 without any."""
    in_contact = np.asarray(contacts) > 0.5
    speeds = foot_speeds(joints, fps)
    return float(speeds[in_contact].mean()) if in_contact.any() else 0.0


def contact_consistency(joints, contacts, fps=30.0):
    """1 - XOR rate between predicted contacts and the label rule (speed < 0.15 m/s, height < 0.10 m),
    over the 4 channels and the first T - 1 frames."""
    feet = np.asarray(joints)[:, FOOT_JOINTS]
    labels = (foot_speeds(joints, fps) < CONTACT_SPEED) & (feet[..., 1] < CONTACT_HEIGHT)
    predicted = np.asarray(contacts) > 0.5
    return float(1.0 - np.mean(labels[:-1] != predicted[:-1]))
