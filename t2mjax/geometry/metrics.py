"""Motion metrics of the published comparison (../shared/docs/MOTION_FORMAT.md, "Metrics").

Axis letters: T frames, J joints (30), K waypoints (padded, with a mask), C contact channels (4).
Everything is jnp, takes leading batch axes and is jittable (except root_error_summary, which takes a ragged
list of per-clip errors). Foot skate and the other speed-based metrics have finite gradients with respect to
the joints (also for a planted foot), so they can be optimised.

Inputs: global joints [..., T, J, 3] (metres, Y up; from `motion.features_to_joints`), predicted contacts
[..., T, 4] (the 369 contact channels, thresholded at 0.5), headings in radians (the 369 convention or any
one convention shared by both arguments), waypoints as `ConstraintList.to_arrays` gives them:
[..., K, 3] rows (frame, x, z) plus a mask [..., K].
Units are SI (metres, m/s) except where the published definition fixes them: angles in degrees (the tables'
heading error and jitter), body liveliness in mm/frame. Each function says which.
An empty selection (no constrained frame, no contact, no toe on the floor) gives 0, not NaN, so that a batch
mean and its gradient stay finite.
`valid_len` [...] (optional, int) marks clips padded to a common length: only their first valid_len frames
count, and the speed-based metrics use the valid_len - 1 steps inside them (Kimodo's length rule).
"""

import jax.numpy as jnp

from t2mjax.geometry import angles, motion, skeleton
from t2mjax.core.numerics import masked_mean, safe_norm

ACCURACY_RADIUS = 0.10  # m, "Acc <= 10 cm"
FAIL_RADII = (0.20, 0.50)  # m: OmniControl's and GMD's trajectory / location error thresholds
TOE_FLOOR_HEIGHT = 0.05  # m
SKATE_SPEED = 0.2  # m/s
CONTACT_THRESHOLD = 0.5
STUCK_LIVELINESS = 5.0  # mm/frame


# ---------------------------------------------------------------- path following


def path_errors(path_xz, waypoints):
    """Distance (m) [..., K] between path_xz [..., T, 2] at each waypoint's frame and its (x, z) target.

    Padded rows give a meaningless value; combine with the mask.
    """
    frames = jnp.clip(waypoints[..., 0].astype(jnp.int32), 0, path_xz.shape[-2] - 1)
    at_frames = jnp.take_along_axis(path_xz, frames[..., None], axis=-2)
    return safe_norm(at_frames - waypoints[..., 1:3])


def root_errors(joints, waypoints):
    """Pelvis-to-target ground distance (m) [..., K] at the waypoint frames (pelvis = joint 0, not the
    smoothed root: that is why ground truth itself scores a few cm)."""
    return path_errors(joints[..., skeleton.PELVIS, :][..., [0, 2]], waypoints)


def root_error_2d(joints, waypoints, mask):
    """2D root error (m) [...]: mean over constrained frames of |pelvis(x, z) - target(x, z)|."""
    return masked_mean(root_errors(joints, waypoints), mask, axis=-1)


def root_accuracy(joints, waypoints, mask, radius=ACCURACY_RADIUS):
    """Fraction [...] of constrained frames with the pelvis within `radius` (m) of the target."""
    return masked_mean((root_errors(joints, waypoints) <= radius).astype(joints.dtype), mask, axis=-1)


def root_error_summary(clip_errors):
    """Dataset figures from per-clip error vectors (each [K_i], metres, constrained frames only).

    Returns {"root_error_m": mean of per-clip means, "acc_10cm": fraction of all constrained frames within
    0.10 m, "p95_m": 95th percentile of the per-clip means}.
    """
    clip_errors = [jnp.asarray(errors).reshape(-1) for errors in clip_errors]
    if not clip_errors or any(errors.size == 0 for errors in clip_errors):
        raise ValueError("clip_errors: need at least one clip, each with at least one constrained frame")
    clip_means = jnp.stack([jnp.mean(errors) for errors in clip_errors])
    every_frame = jnp.concatenate(clip_errors)
    return {
        "root_error_m": jnp.mean(clip_means),
        "acc_10cm": jnp.mean((every_frame <= ACCURACY_RADIUS).astype(every_frame.dtype)),
        "p95_m": jnp.percentile(clip_means, 95.0),
    }


def trajectory_error(joints, waypoints, mask, threshold=FAIL_RADII[1]):
    """OmniControl's trajectory error (strict) [...]: 1 where any constrained frame has the pelvis farther than
    `threshold` (m) from its target, else 0; averaged over clips it is the share of failed clips."""
    far = (root_errors(joints, waypoints) > threshold) & mask
    return jnp.any(far, axis=-1).astype(joints.dtype)


def location_error(joints, waypoints, mask, threshold=FAIL_RADII[1]):
    """OmniControl's location error [...]: the fraction of constrained frames with the pelvis farther than
    `threshold` (m) from its target."""
    return masked_mean((root_errors(joints, waypoints) > threshold).astype(joints.dtype), mask, axis=-1)


def average_error(joints, waypoints, mask):
    """OmniControl's average error (m) [...]: the mean target distance over constrained frames. With 2D pelvis
    targets it is the same mean as root_error_2d (OmniControl measures 3D joints; here only x, z are given)."""
    return root_error_2d(joints, waypoints, mask)


def waypoint_error(path_xz, waypoints, mask):
    """Controller waypoint error (m) [...]: mean distance of the rollout path [..., T, 2] at waypoint frames."""
    return masked_mean(path_errors(path_xz, waypoints), mask, axis=-1)


def up_to_last_waypoint(waypoints, mask, num_frames):
    """[..., T] bool: the frames t <= the last constrained frame (none when no row is valid)."""
    last = jnp.max(jnp.where(mask, waypoints[..., 0], -1.0), axis=-1)
    return jnp.arange(num_frames) <= last[..., None]


def path_error(path_xz, reference_xz, waypoints, mask):
    """Path error (m) [...]: mean distance between path_xz and reference_xz [..., T, 2] over the frames up to
    the last constrained frame (frame 0 included): how far the path strays between its targets (in the
    single-keyframe mode, all the way to the keyframe)."""
    span = up_to_last_waypoint(waypoints, mask, path_xz.shape[-2])
    return masked_mean(safe_norm(path_xz - reference_xz), span, axis=-1)


def path_deviation(path_xz, reference_xz, valid_len=None):
    """Mean distance (m) [...] between two ground paths [..., T, 2] over all frames (the first valid_len with
    valid_len): how far a refined path strays from the one it started from."""
    distance = safe_norm(path_xz - reference_xz)
    return masked_mean(distance, _frames(distance.shape[-1], valid_len, steps=False), axis=-1)


def timing_deviation(tau, reference_tau, valid_len=None):
    """Mean |tau - reference_tau| (body frames) [...] over all frames (the first valid_len with valid_len);
    tau [..., T] the body frame shown at each frame: how far a refined timing strays from the original."""
    change = jnp.abs(tau - reference_tau)
    return masked_mean(change, _frames(change.shape[-1], valid_len, steps=False), axis=-1)


def root_jerk(joints, fps=30.0, valid_len=None):
    """Mean pelvis jerk magnitude (m/s^3) [...]: |third difference| x fps^3 over the T-3 windows of four
    frames (those inside the first valid_len frames with valid_len); 0 for fewer than 4 frames."""
    pelvis = joints[..., skeleton.PELVIS, :]
    if pelvis.shape[-2] < 4:
        return jnp.zeros(pelvis.shape[:-2], pelvis.dtype)
    jerk = safe_norm(jnp.diff(pelvis, n=3, axis=-2)) * fps**3
    windows = _frames(pelvis.shape[-2], valid_len, steps=False)[..., 3:]  # window t..t+3 valid iff t+3 valid
    return masked_mean(jerk, windows, axis=-1)


# ---------------------------------------------------------------- feet


def _speeds(joints, joint_indices, fps):
    """Per-frame speed (m/s) [..., T, len(joint_indices)], velocity as in the 369 (last frame copied)."""
    return safe_norm(motion.joint_velocities(joints, fps)[..., joint_indices, :])


def _frames(num_frames, valid_len, steps):
    """[..., T] bool: True on frames t < valid_len (steps=False) or on the steps t -> t+1 inside them
    (steps=True: t < valid_len - 1); all True (steps: all but the last) without valid_len."""
    frame = jnp.arange(num_frames)
    if valid_len is None:
        return frame < num_frames - 1 if steps else frame < num_frames
    return frame < jnp.asarray(valid_len)[..., None] - (1 if steps else 0)


def foot_skate(joints, predicted_contacts, fps=30.0, valid_len=None):
    """Kimodo "Skate" (m/s; tables print cm/s) [...]: mean speed of the 4 foot joints over the frames
    where the model predicts contact (channel > 0.5), each (frame, foot joint) pair counted once.
    With valid_len, frames t < valid_len - 1 (their forward step stays in the clip)."""
    in_contact = predicted_contacts > CONTACT_THRESHOLD
    if valid_len is not None:
        in_contact = in_contact & _frames(joints.shape[-3], valid_len, steps=True)[..., None]
    return masked_mean(_speeds(joints, skeleton.FOOT_JOINTS, fps), in_contact, axis=(-2, -1))


def foot_skate_from_height(joints, fps=30.0, height=TOE_FLOOR_HEIGHT, valid_len=None):
    """Mean toe speed (m/s) [...] over the frames where that toe is below `height` (m)
    (with valid_len, frames t < valid_len - 1)."""
    on_floor = joints[..., skeleton.TOE_JOINTS, 1] < height
    if valid_len is not None:
        on_floor = on_floor & _frames(joints.shape[-3], valid_len, steps=True)[..., None]
    return masked_mean(_speeds(joints, skeleton.TOE_JOINTS, fps), on_floor, axis=(-2, -1))


def skate_ratio(joints, fps=30.0, height=TOE_FLOOR_HEIGHT, speed=SKATE_SPEED, valid_len=None):
    """Fraction [...] of toe-on-floor steps (toe below `height` at t and t+1) whose toe speed
    fps x |p[t+1] - p[t]| exceeds `speed` (m/s). Over the T-1 steps (valid_len - 1 with valid_len), both toes."""
    toes = joints[..., skeleton.TOE_JOINTS, :]
    on_floor = (toes[..., :-1, :, 1] < height) & (toes[..., 1:, :, 1] < height)
    if valid_len is not None:
        on_floor = on_floor & _frames(joints.shape[-3], valid_len, steps=True)[..., :-1, None]
    step_speed = safe_norm(toes[..., 1:, :, :] - toes[..., :-1, :, :]) * fps
    return masked_mean((step_speed > speed).astype(joints.dtype), on_floor, axis=(-2, -1))


def contact_consistency(joints, predicted_contacts, fps=30.0, valid_len=None):
    """1 - XOR rate [...] between predicted contacts (> 0.5) and the label rule (motion.contact_labels)
    applied to the joints, over 4 channels and the first T-1 frames (the last frame's velocity is a copy);
    with valid_len, the first valid_len - 1 frames."""
    labels = motion.contact_labels(joints, fps) > CONTACT_THRESHOLD
    predicted = predicted_contacts > CONTACT_THRESHOLD
    disagree = jnp.logical_xor(labels, predicted).astype(joints.dtype)
    counted = _frames(joints.shape[-3], valid_len, steps=True)[..., None]
    return 1.0 - masked_mean(disagree, counted, axis=(-2, -1))


# ---------------------------------------------------------------- heading


def heading_error(predicted_heading, target_heading, valid_len=None):
    """Mean |wrapped angle difference| (degrees) [...] over all frames (the first valid_len with valid_len);
    headings [..., T] in radians."""
    difference = jnp.abs(angles.wrap_angle(predicted_heading - target_heading))
    if valid_len is None:
        return jnp.degrees(jnp.mean(difference, axis=-1))
    return jnp.degrees(masked_mean(difference, _frames(difference.shape[-1], valid_len, steps=False), axis=-1))


def jitter(heading, valid_len=None):
    """Mean |frame-to-frame heading change| (degrees per frame) [...]; heading [..., T] radians, T >= 2
    (with valid_len, the valid_len - 1 steps inside the clip)."""
    if heading.shape[-1] < 2:
        raise ValueError(f"heading: jitter needs at least 2 frames, got shape {heading.shape}")
    change = jnp.abs(angles.wrap_angle(jnp.diff(heading, axis=-1)))
    if valid_len is None:
        return jnp.degrees(jnp.mean(change, axis=-1))
    return jnp.degrees(masked_mean(change, _frames(heading.shape[-1], valid_len, steps=True)[..., :-1], axis=-1))


# ---------------------------------------------------------------- body


def body_liveliness(joints):
    """Mean root-relative joint speed (mm/frame) [...]: |Δ(p_j - p_pelvis)| per frame step, averaged over
    the T-1 steps and the 29 non-pelvis joints (the pelvis is 0 by construction). Translation only, so a
    rigid turn in place still counts as movement."""
    if joints.shape[-3] < 2:
        raise ValueError(f"joints: liveliness needs at least 2 frames, got shape {joints.shape}")
    relative = joints - joints[..., skeleton.PELVIS : skeleton.PELVIS + 1, :]
    others = [j for j in range(skeleton.NUM_JOINTS) if j != skeleton.PELVIS]
    steps = safe_norm(relative[..., 1:, others, :] - relative[..., :-1, others, :])
    return 1000.0 * jnp.mean(steps, axis=(-2, -1))


def is_stuck(joints, threshold=STUCK_LIVELINESS):
    """True [...] where body liveliness is below `threshold` mm/frame (a held pose)."""
    return body_liveliness(joints) < threshold


# ---------------------------------------------------------------- one clip, all at once


def clip_metrics(features, waypoints=None, mask=None, fps=30.0):
    """Every per-clip metric of a [..., T, 369] motion, as a dict of [...] arrays (units in the keys).

    With waypoints/mask (ConstraintList.to_arrays), the root error and accuracy are included.
    """
    if (waypoints is None) != (mask is None):
        raise ValueError("waypoints, mask: give both (ConstraintList.to_arrays) or neither")
    joints = motion.features_to_joints(features)
    contacts = motion.contacts(features)
    result = {
        "foot_skate_mps": foot_skate(joints, contacts, fps),
        "foot_skate_from_height_mps": foot_skate_from_height(joints, fps),
        "skate_ratio": skate_ratio(joints, fps),
        "contact_consistency": contact_consistency(joints, contacts, fps),
        "liveliness_mm_per_frame": body_liveliness(joints),
        "stuck": is_stuck(joints),
        "heading_jitter_deg_per_frame": jitter(motion.heading_angle(features)),
    }
    if waypoints is not None:
        result["root_error_m"] = root_error_2d(joints, waypoints, mask)
        result["root_acc_10cm"] = root_accuracy(joints, waypoints, mask)
    return result
