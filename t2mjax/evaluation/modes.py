"""The five published waypoint modes: which frames of a clip get a root target (docs/EVALUATION.md, "Modes").

Every mode constrains frame 0 (the start, as Kimodo's own root2d examples do) and then:
- single_keyframe: one frame in [T/2, T-1];
- multi_keyframe: 2-4 distinct frames in [10, T-1];
- sparse_trajectory: every s frames, s in [20, 45], plus the last frame;
- dense_trajectory: every s frames, s in [4, 10], plus the last frame;
- full_trajectory: every frame.
The controller trainer samples its waypoints from these same functions (train/waypoints.py), so the benchmark
asks for what the controller was trained to follow.
"""

import numpy as np

MODES = ("single_keyframe", "multi_keyframe", "sparse_trajectory", "dense_trajectory", "full_trajectory")
STRIDES = {"sparse_trajectory": (20, 45), "dense_trajectory": (4, 10)}  # inclusive frame strides
MULTI_COUNT = (2, 4)  # inclusive number of keyframes after frame 0
MULTI_FIRST = 10  # multi keyframes are drawn from [MULTI_FIRST, T-1]


def check_modes(modes):
    """A tuple of known mode names (in the order given, no repeats); ValueError naming the unknown ones."""
    modes = tuple(modes)
    unknown = [mode for mode in modes if mode not in MODES]
    if unknown or not modes:
        raise ValueError(f"modes: unknown mode(s) {unknown}; choose from {list(MODES)}" if unknown
                         else f"modes: give at least one of {list(MODES)}")
    if len(set(modes)) != len(modes):
        raise ValueError(f"modes: each mode at most once, got {list(modes)}")
    return modes


def sample_frames(rng, T, mode):
    """Sorted distinct constrained frames (int64 [n], frame 0 first) of one clip of T >= 2 frames."""
    if T < 2:
        raise ValueError(f"T: waypoint modes need at least 2 frames, got {T}")
    if mode == "single_keyframe":
        later = [int(rng.integers(T // 2, T))]
    elif mode == "multi_keyframe":
        candidates = np.arange(min(MULTI_FIRST, T - 1), T)
        count = min(len(candidates), int(rng.integers(MULTI_COUNT[0], MULTI_COUNT[1] + 1)))
        later = rng.choice(candidates, size=count, replace=False).tolist()
    elif mode in STRIDES:
        low, high = STRIDES[mode]
        stride = int(rng.integers(low, high + 1))
        later = list(range(stride, T, stride)) + [T - 1]
    elif mode == "full_trajectory":
        later = list(range(1, T))
    else:
        raise ValueError(f"mode: unknown waypoint mode {mode!r}; expected one of {list(MODES)}")
    return np.array(sorted({0, *(int(frame) for frame in later if 0 < frame < T)}), np.int64)
