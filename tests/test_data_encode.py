"""Batched padded encoding for builds equals motion.encode_features clip by clip, short clips included."""

import jax
import numpy as np
import pytest

from t2mjax.geometry import motion
from t2mjax.data import encode

LENGTHS = (2, 3, 4, 5, 33, 47)


@pytest.mark.slow
def test_encode_clips_equals_encode_features(examples_dir):
    data = np.load(examples_dir / "07_mixed_constraints" / "motion.npz")
    clips = [(data["posed_joints"][7:7 + n], data["global_rot_mats"][7:7 + n]) for n in LENGTHS]
    out, counted = {}, 0
    for done, count in encode.encode_clips(clips, batch_size=3):
        out.update(done)
        counted += count
    assert sorted(out) == list(range(len(LENGTHS))) and counted == len(LENGTHS)
    single = jax.jit(motion.encode_features)
    for index, (joints, rotations) in enumerate(clips):
        expected = np.asarray(single(joints, rotations))
        assert out[index].shape == expected.shape and out[index].dtype == np.float32
        np.testing.assert_allclose(out[index], expected, atol=1e-4, rtol=0, err_msg=f"T = {len(joints)}")
        np.testing.assert_array_equal(motion.contacts(out[index]), motion.contacts(expected))


def test_padded_length_leaves_room_and_little_waste():
    for frames in (3, 15, 16, 100, 127, 128, 300, 1000, 4095):
        padded = encode.padded_length(frames)
        assert frames < padded <= max(frames * 1.25 + 1, frames + 16), (frames, padded)
    assert len({encode.padded_length(n) for n in range(256, 512)}) == 4  # four shapes per octave
