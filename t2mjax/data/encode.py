"""Batched 369-d encoding for dataset builds: one compiled shape per padded length, not per clip length.

Axis letters: B clips, T frames, J joints (30).
Clips are grouped by the smoother's level strides and padded to a few lengths per power of two
(padded_length); smoothing.smooth_root_xz_padded gives each row its own schedule. The joints past a clip's
end continue its last step, so the last frame's velocity (and contact) is the one encode_features copies.
Result: motion.encode_features of each clip to float32 rounding (tests/test_data_encode.py).
"""

import functools
import math

import jax
import numpy as np

from t2mjax.geometry import motion, skeleton, smoothing

BATCH_SIZE = 16
BAND_BYTES = 64 * 2**20  # cap on one level's x-update bands per batch (rows x T_pad x band width x 4 bytes)


def padded_length(num_frames):
    """T_pad > T: T + 1 rounded up to a multiple of max(2^(floor(log2 T) - 2), 16), i.e. 4 shapes per octave."""
    step = max(2 ** (int(math.floor(math.log2(num_frames))) - 2), 16)
    return -(-(num_frames + 1) // step) * step


@functools.partial(jax.jit, static_argnames=("strides",))
def _encode_padded(joints_BTJ3, rotations_BTJ33, lengths_B, matrices, strides):
    pelvis_xz = joints_BTJ3[:, :, skeleton.PELVIS][..., (0, 2)]
    root_xz = smoothing.smooth_root_xz_padded(pelvis_xz, lengths_B, strides, matrices)
    return motion.encode_features(joints_BTJ3, rotations_BTJ33, root_xz=root_xz)


_encode_one = jax.jit(motion.encode_features)


def _pad(joints, rotations, padded_frames):
    extra = padded_frames - len(joints)
    step = joints[-1] - joints[-2]
    tail = joints[-1] + step * np.minimum(np.arange(1, extra + 1), 1)[:, None, None]
    return (np.concatenate([joints, tail.astype(joints.dtype)]),
            np.concatenate([rotations, np.repeat(rotations[-1:], extra, axis=0)]))


def _encode_group(clips, indices, padded_frames, batch_size):
    out = {}
    rows = max(1, min(batch_size, BAND_BYTES // (4 * padded_frames * smoothing.X_UPDATE_BAND)))
    rows = min(rows, len(indices))  # a group smaller than a batch is not padded with copies of its clips
    for first in range(0, len(indices), rows):
        chunk = indices[first:first + rows]
        batch = chunk + [chunk[0]] * (rows - len(chunk))  # a full batch keeps the compiled shape
        lengths = np.array([len(clips[i][0]) for i in batch])
        padded = [_pad(*clips[i], padded_frames) for i in batch]
        strides, matrices = smoothing.padded_level_matrices(lengths, padded_frames)
        features = _encode_padded(np.stack([p[0] for p in padded]), np.stack([p[1] for p in padded]), lengths,
                                  tuple(m.astype(np.float32) for m in matrices), strides=strides)
        features = np.asarray(features)
        for row, index in enumerate(chunk):
            out[index] = features[row, :lengths[row]]
        yield out, len(chunk)
        out = {}


def encode_clips(clips, batch_size=BATCH_SIZE):
    """Yield (index -> features [T, 369] float32, clips done) for clips = [(joints [T, 30, 3], global
    rotations [T, 30, 3, 3]), ...], batch by batch (a progress bar can follow the counts)."""
    groups = {}
    for index, (joints, _) in enumerate(clips):
        if len(joints) < smoothing._MIN_LEVEL_FRAMES:
            yield {index: np.asarray(_encode_one(*clips[index]))}, 1
            continue
        key = (smoothing.level_strides(len(joints)), padded_length(len(joints)))
        groups.setdefault(key, []).append(index)
    for (_, padded_frames), indices in sorted(groups.items(), key=lambda item: item[0][1]):
        # Similar lengths share level sizes, so their x-update matrices come from the cache.
        indices = sorted(indices, key=lambda index: len(clips[index][0]))
        yield from _encode_group(clips, indices, padded_frames, batch_size)
