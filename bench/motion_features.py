"""Per-clip figures of the 369-d encoder on the 8 shared clips (the numbers quoted in issue 2's note).

    .venv/bin/python -m bench.motion_features
"""

import pathlib

import jax
import numpy as np

from t2mjax.geometry import kinematics, motion, skeleton

EXAMPLES = pathlib.Path(__file__).resolve().parents[2] / "shared" / "data" / "kimodo-soma30-examples"


def main():
    rest = np.load(EXAMPLES / "somaskel30_rest_joints.npy")
    print(f"rest-pose heading: {float(motion.heading_from_joints(rest)):.6f} rad")
    encode = jax.jit(motion.encode_features)
    fk = jax.jit(kinematics.joints_from_rotations)
    print(f"{'clip':24s} {'T':>4s} {'decode m':>9s} {'rot6d':>9s} {'FK m':>9s} {'root-pelvis max/mean m':>23s} "
          f"{'contacts agree':>15s} {'all 4 agree':>12s}")
    for clip in sorted(p for p in EXAMPLES.glob("0*") if (p / "motion.npz").exists()):
        data = np.load(clip / "motion.npz")
        joints, rotations, stored = data["posed_joints"], data["global_rot_mats"], data["foot_contacts"]
        features = np.asarray(encode(joints, rotations))
        decode = np.abs(np.asarray(motion.features_to_joints(features)) - joints).max()
        rot6d = np.abs(np.asarray(motion.global_rotations(features)) - rotations).max()
        fk_error = np.abs(np.asarray(fk(rotations, joints[:, skeleton.PELVIS], rest)) - joints).max()
        distance = np.linalg.norm(features[:, (0, 2)] - joints[:, skeleton.PELVIS][:, (0, 2)], axis=1)
        agree = motion.contacts(features).astype(bool) == stored
        print(f"{clip.name:24s} {len(joints):4d} {decode:9.2e} {rot6d:9.2e} {fk_error:9.2e} "
              f"{distance.max():11.4f} / {distance.mean():.4f} {agree.mean():15.3f} {agree.all(1).mean():12.3f}")


if __name__ == "__main__":
    main()
