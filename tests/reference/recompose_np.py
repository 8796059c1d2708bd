"""Independent numpy reference of the recompose (../shared/docs/SYSTEM.md, Recompose), one clip, frame by frame.

Written from the spec and MOTION_FORMAT.md's table, not from t2mjax: the 369 layout is spelled out here,
the inverse arc length is np.interp, rot6d is re-orthonormalised by Gram-Schmidt, the yaw is written out.
The two t2mjax choices that the spec leaves open are restated here as part of the definition:
- a step's length is sqrt(|d|^2 + f^2) - f with f = 1e-6 m (t2mjax.warp.STEP_FLOOR), and the time term is
  eps_time per frame;
- frames past the body's travel (s_c > s_b[-1]) repeat the last valid frame; the valid part's velocities are
  fps x forward differences with the last valid frame copying the one before (zero for a single frame).
Used as a parity oracle (tests/test_warp.py) and by bench/recompose.py.
"""

import numpy as np

ROOT, HEADING, LOCAL, ROT6D, VEL, CONTACT = (slice(0, 3), slice(3, 5), slice(5, 95), slice(95, 275),
                                             slice(275, 365), slice(365, 369))
JOINTS = 30


def _arc_length(points, eps_time, step_floor):
    gaps = np.diff(points, axis=0)
    lengths = np.sqrt(gaps[:, 0] ** 2 + gaps[:, 1] ** 2 + step_floor ** 2) - step_floor
    return np.concatenate([[0.0], np.cumsum(lengths)]) + eps_time * np.arange(len(points))


def _gram_schmidt(six):
    """[30, 6] -> [30, 3, 3]: x = a/|a|, z = (x cross b)/|.|, y = z cross x, columns [x y z]."""
    a, b = six[:, :3], six[:, 3:]
    x = a / np.linalg.norm(a, axis=1, keepdims=True)
    z = np.cross(x, b)
    z /= np.linalg.norm(z, axis=1, keepdims=True)
    y = np.cross(z, x)
    return np.stack([x, y, z], axis=2)


def recompose_reference(body, path, head, delta, face_sign=-1.0, eps_time=1e-3, step_floor=1e-6, fps=30.0):
    """body [Tb, 369], path [T, 2], head [T], delta [T] -> (out [T, 369] float64, valid_len int)."""
    body = np.asarray(body, np.float64)
    path = np.asarray(path, np.float64)
    head = np.asarray(head, np.float64)
    delta = np.asarray(delta, np.float64)
    body_frames, frames = len(body), len(path)

    s_body = _arc_length(body[:, [0, 2]], eps_time, step_floor)
    s_ctrl = _arc_length(path, eps_time, step_floor)
    tau = np.interp(s_ctrl, s_body, np.arange(body_frames, dtype=np.float64))
    valid_len = int(np.sum(s_ctrl <= s_body[-1]))

    out = np.zeros((frames, 369))
    joints = np.zeros((frames, JOINTS, 3))
    for t in range(valid_len):
        i = min(int(np.floor(tau[t])), body_frames - 2)
        w = tau[t] - i
        row = (1.0 - w) * body[i] + w * body[i + 1]

        cos_sin = row[HEADING] / np.linalg.norm(row[HEADING])
        body_theta = np.arctan2(cos_sin[1], cos_sin[0])
        target = (np.pi / 2 - head[t]) + face_sign * delta[t]
        a = target - body_theta
        yaw = np.array([[np.cos(a), 0.0, np.sin(a)], [0.0, 1.0, 0.0], [-np.sin(a), 0.0, np.cos(a)]])

        local = row[LOCAL].reshape(JOINTS, 3) @ yaw.T
        rotations = yaw[None] @ _gram_schmidt(row[ROT6D].reshape(JOINTS, 6))
        out[t, 0] = path[t, 0]
        out[t, 1] = row[1]
        out[t, 2] = path[t, 1]
        out[t, 3] = np.cos(target)
        out[t, 4] = np.sin(target)
        out[t, LOCAL] = local.reshape(-1)
        out[t, ROT6D] = np.concatenate([rotations[:, :, 0], rotations[:, :, 1]], axis=1).reshape(-1)
        out[t, CONTACT] = (row[CONTACT] > 0.5).astype(np.float64)
        joints[t] = local + np.array([path[t, 0], 0.0, path[t, 1]])

    velocities = np.zeros((frames, JOINTS, 3))
    if valid_len >= 2:
        velocities[: valid_len - 1] = fps * (joints[1:valid_len] - joints[: valid_len - 1])
        velocities[valid_len - 1] = velocities[valid_len - 2]
    out[:valid_len, VEL] = velocities[:valid_len].reshape(valid_len, -1)
    out[valid_len:] = out[valid_len - 1]
    return out, valid_len
