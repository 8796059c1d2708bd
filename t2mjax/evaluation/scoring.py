"""Every benchmark metric of a chunk of cases in one jittable call (definitions: docs/EVALUATION.md, "Metrics").

Axis letters: B rows, F frames (bucket), K waypoints.

Targets are scored on the delivered clip's first T frames (held frames included: a clip that stopped short is
scored where it stands); the body's own quality (foot skate, skate ratio, contact consistency, jitter) on its
valid frames only (Kimodo's length rule), so that held frames, which do not move, do not dilute it.
"""

import jax.numpy as jnp

from t2mjax.geometry import metrics, motion

# name -> (table label, format); the order of the report's columns.
METRICS = {
    "root_error_cm": ("root err cm", "{:.2f}"),
    "acc_10cm": ("acc <= 10 cm", "{:.3f}"),
    "foot_skate_mps": ("skate m/s (contact channel)", "{:.3f}"),
    "foot_skate_from_height_mps": ("skate m/s (toe height)", "{:.3f}"),  # never reads the channel the system writes
    "skate_ratio": ("skate ratio", "{:.3f}"),
    "contact_consistency": ("contact: channel vs joints", "{:.3f}"),
    "traj_fail_20cm": ("traj err 20 cm", "{:.3f}"),
    "traj_fail_50cm": ("traj err 50 cm", "{:.3f}"),
    "loc_fail_50cm": ("loc err 50 cm", "{:.3f}"),
    "avg_error_m": ("avg err m", "{:.4f}"),
    "heading_error_deg": ("heading err deg", "{:.2f}"),
    "jitter_deg_per_frame": ("jitter deg/frame", "{:.3f}"),
    "waypoint_error_cm": ("waypoint err cm", "{:.2f}"),
    "path_error_cm": ("path err cm", "{:.1f}"),
    "valid_fraction": ("valid", "{:.3f}"),
}
EXTRA = ("loc_fail_20cm", "constrained_frames")  # in the per-case lines only


def score(features_BF, valid_B, frames_B, waypoints_BK3, mask_BK, gt_heading_BF, gt_path_BF2, fps=30.0):
    """{metric: [B]} (METRICS and EXTRA) plus "errors_m" [B, K]: the pelvis-target distance at each waypoint row.

    gt_path_BF2: the window's own smoothed root (x, z), the reference of the path error."""
    joints = motion.features_to_joints(features_BF)
    root_BF2 = motion.root(features_BF)[..., (0, 2)]
    contacts = motion.contacts(features_BF)
    heading = motion.heading_angle(features_BF)
    mask = mask_BK
    near, far = metrics.FAIL_RADII  # 20 and 50 cm
    return {
        "root_error_cm": 100.0 * metrics.root_error_2d(joints, waypoints_BK3, mask),
        "acc_10cm": metrics.root_accuracy(joints, waypoints_BK3, mask),
        "foot_skate_mps": metrics.foot_skate(joints, contacts, fps, valid_len=valid_B),
        "skate_ratio": metrics.skate_ratio(joints, fps, valid_len=valid_B),
        "contact_consistency": metrics.contact_consistency(joints, contacts, fps, valid_len=valid_B),
        "traj_fail_20cm": metrics.trajectory_error(joints, waypoints_BK3, mask, near),
        "traj_fail_50cm": metrics.trajectory_error(joints, waypoints_BK3, mask, far),
        "loc_fail_50cm": metrics.location_error(joints, waypoints_BK3, mask, far),
        "avg_error_m": metrics.average_error(joints, waypoints_BK3, mask),
        "heading_error_deg": metrics.heading_error(heading, gt_heading_BF, valid_len=frames_B),
        "jitter_deg_per_frame": metrics.jitter(heading, valid_len=valid_B),
        "waypoint_error_cm": 100.0 * metrics.waypoint_error(root_BF2, waypoints_BK3, mask & (waypoints_BK3[..., 0] > 0)),
        "path_error_cm": 100.0 * metrics.path_error(root_BF2, gt_path_BF2, waypoints_BK3, mask),
        "valid_fraction": valid_B.astype(features_BF.dtype) / frames_B.astype(features_BF.dtype),
        "foot_skate_from_height_mps": metrics.foot_skate_from_height(joints, fps, valid_len=valid_B),
        "loc_fail_20cm": metrics.location_error(joints, waypoints_BK3, mask, near),
        "constrained_frames": jnp.sum(mask, axis=-1),
        "errors_m": metrics.root_errors(joints, waypoints_BK3),
    }
