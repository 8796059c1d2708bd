"""Retargeting foreign BVH rigs onto SOMA-30 (docs/RETARGET.md).

Entry points:
- read_foreign_bvh(path) -> (posed_joints [T, 30, 3] metres, global_rot_mats [T, 30, 3, 3], fps = 30.0):
  parse a BVH of another skeleton, find the skeleton map that matches its joint names and retarget it
  (raises records.ClipSkipped: unmapped-rig, map-mismatch, too-short, bad-frame-time, non-finite, wrong-fps).
- retarget_parsed(parsed, path): the same on an already parsed file (t2mjax.files.bvh.parse_bvh); the BVH reader of
  `t2mjax data build` calls it for every BVH whose joints are not somaskel30's.
- skeleton_map.load_map / find_map: the map files; transfer.retarget(parsed, skeleton_map): the transfer itself.
"""

import pathlib

from t2mjax.data.readers import checks
from t2mjax.data.retarget import skeleton_map, transfer

FPS = transfer.TARGET_FPS


def retarget_parsed(parsed, path):
    """(posed_joints, global_rot_mats, fps) of a parsed foreign BVH; `path` locates user maps beside it."""
    checks.check_bvh_motion(parsed, pathlib.Path(path).name, FPS)
    joints, rotations = transfer.retarget(parsed, skeleton_map.find_map(parsed.names, path))
    return joints, rotations, FPS


def read_foreign_bvh(path):
    return retarget_parsed(checks.load_bvh(path), path)
