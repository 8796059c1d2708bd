"""Resampling local transforms to 30 fps (t2mjax/data/resample.py) against scipy's Slerp and numpy's interp."""

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from t2mjax.data import resample


def _motion(frames, joints=3, seed=0):
    rng = np.random.default_rng(seed)
    # A smooth random walk of rotations, so neighbouring frames are less than 180 degrees apart.
    steps = Rotation.from_rotvec(rng.normal(scale=0.2, size=(frames, joints, 3)).reshape(-1, 3)).as_matrix()
    steps = steps.reshape(frames, joints, 3, 3)
    rotations = np.empty((frames, joints, 3, 3))
    rotations[0] = steps[0]
    for t in range(1, frames):
        rotations[t] = rotations[t - 1] @ steps[t]
    return rotations, rng.normal(size=(frames, joints, 3))


def test_integer_ratios_keep_every_nth_frame():
    rotations, offsets = _motion(121)
    for fps, step in ((60.0, 2), (120.0, 4), (1 / 0.0333333, 1), (1 / 0.00833333, 4)):
        out_rot, out_off = resample.resample_local(rotations, offsets, fps, 30.0)
        assert np.array_equal(out_rot, rotations[::step]) and np.array_equal(out_off, offsets[::step])


def test_other_ratios_interpolate_like_scipy():
    rotations, offsets = _motion(51)
    out_rot, out_off = resample.resample_local(rotations, offsets, 50.0, 30.0)
    source_times = np.arange(51) / 50.0
    target_times = np.arange(len(out_rot)) / 30.0
    assert len(out_rot) == 31 and target_times[-1] <= source_times[-1]
    for joint in range(3):
        expected = Slerp(source_times, Rotation.from_matrix(rotations[:, joint]))(target_times).as_matrix()
        np.testing.assert_allclose(out_rot[:, joint], expected, atol=1e-9, rtol=0)
        for axis in range(3):
            np.testing.assert_allclose(out_off[:, joint, axis], np.interp(target_times, source_times,
                                                                          offsets[:, joint, axis]), atol=1e-12)


def test_slerp_takes_the_short_arc():
    start = np.eye(3)[None]
    end = Rotation.from_rotvec([[0, 0, np.radians(300)]]).as_matrix()  # the short way is -60 degrees
    half = resample.slerp(start, end, 0.5)
    np.testing.assert_allclose(Rotation.from_matrix(half).as_rotvec(), [[0, 0, np.radians(-30)]], atol=1e-12)
    np.testing.assert_allclose(resample.slerp(start, end, 0.0), start, atol=1e-12)
    np.testing.assert_allclose(resample.slerp(start, end, 1.0), end, atol=1e-12)
