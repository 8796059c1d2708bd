"""The engine's result type: one generated clip on the host."""

import dataclasses

import numpy as np


@dataclasses.dataclass(frozen=True)
class Clip:
    """One generated clip. Frames from valid_len on hold the last valid frame (the body ran out of travel)."""

    caption: str
    features: np.ndarray  # [T, 369] float32, absolute root layout, root on the controller path
    joints: np.ndarray  # [T, J, 3] global joint positions
    valid_len: int
    path: np.ndarray  # [T, 2] the controller's P
    head: np.ndarray  # [T] integrated travel heading (psi convention)
    delta: np.ndarray  # [T] yaw offset
    waypoints: np.ndarray  # [K, 3] (frame, x, z), the real ones only
    tokens: np.ndarray  # [N] body token ids
    follow_up_rounds: int  # cap-and-reinfer rounds this row took part in (summed over continued segments)
    # [T] the body frame shown at each frame, in the decode of `tokens` (token i covers body frames 4i .. 4i + 3):
    # how continue_clip knows which tokens the clip had consumed by a frame, and what Engine.refine reruns the
    # recompose from. None for a clip.npz written before tau was stored (outputs.load_clip).
    tau: np.ndarray
    notes: tuple = ()  # warnings recorded with the clip (e.g. a waypoint faster than the controller was trained on)
