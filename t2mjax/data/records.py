"""What a reader returns (RawClip, Segment) and why a source is skipped (ClipSkipped with a named reason).

Axis letters: T frames, J joints (30), C feature width.
"""

import dataclasses

import numpy as np

# Feature kinds a dataset can hold (one per dataset): Kimodo's 369-d SOMA-30 layout, HumanML3D's 263-d one.
SOMA369 = "soma369"
HML263 = "hml263"
FEATURE_WIDTH = {SOMA369: 369, HML263: 263}

# Skip reasons: each names one rule a source broke (docs/DATA.md lists them).
UNREADABLE = "unreadable"  # not a valid file of its format (corrupt zip/npy/json/bvh)
MISSING_KEY = "missing-key"  # a required array or meta field is absent
BAD_SHAPE = "bad-shape"  # arrays of the wrong rank or mismatched frame counts
WRONG_JOINT_COUNT = "wrong-joint-count"  # joints/rotations not over the 30 SOMA joints
WRONG_FEATURE_WIDTH = "wrong-feature-width"  # features not [T, 369] (or [T, 263] in a HumanML3D tree)
WRONG_SKELETON = "wrong-skeleton"  # BVH joint names or parents are not somaskel30's
WRONG_FPS = "wrong-fps"  # a BVH below 30 fps (resampling only drops or blends frames, it does not invent them)
UNKNOWN_UNITS = "unknown-units"  # BVH bone lengths match the rest pose neither in m nor in cm
NON_FINITE = "non-finite"  # NaN or inf frames
NOT_ROTATIONS = "not-rotations"  # global_rot_mats that are not rotation matrices
TOO_SHORT = "too-short"  # fewer than 2 frames
BAD_META = "bad-meta"  # meta.json / sidecar fields of the wrong type
MISSING_CAPTION = "missing-caption"  # no meta.json / sidecar / texts file
EMPTY_CAPTION = "empty-caption"  # a caption that is empty or whitespace
BAD_SEGMENTS = "bad-segments"  # multi-prompt durations that do not tile the clip
NOT_IN_SPLIT = "not-in-split"  # a HumanML3D clip listed in none of train/val/test.txt
DUPLICATE_ID = "duplicate-id"  # a second source with a clip id already taken
MIXED_KINDS = "mixed-kinds"  # a 263-d clip in a 369-d dataset or the other way round
BAD_FRAME_TIME = "bad-frame-time"  # a BVH Frame Time that is not a finite number > 0
UNMAPPED_RIG = "unmapped-rig"  # a BVH of another skeleton that no skeleton map matches
MAP_MISMATCH = "map-mismatch"  # the BVH's skeleton map names joints the file lacks
SYMLINK_LOOP = "symlink-loop"  # a link in a SRC folder that leads back into itself (or to itself)
REASONS = (UNREADABLE, MISSING_KEY, BAD_SHAPE, WRONG_JOINT_COUNT, WRONG_FEATURE_WIDTH, WRONG_SKELETON, WRONG_FPS,
           UNKNOWN_UNITS, NON_FINITE, NOT_ROTATIONS, TOO_SHORT, BAD_META, MISSING_CAPTION, EMPTY_CAPTION, BAD_SEGMENTS,
           NOT_IN_SPLIT, DUPLICATE_ID, MIXED_KINDS, BAD_FRAME_TIME, UNMAPPED_RIG, MAP_MISMATCH, SYMLINK_LOOP)

MIN_FRAMES = 2  # velocities need two frames


class ClipSkipped(Exception):
    """A source that cannot become a clip: `reason` is one of REASONS, `detail` says what was found."""

    def __init__(self, reason, detail):
        if reason not in REASONS:
            raise ValueError(f"reason: must be one of {REASONS}, got {reason!r}")
        super().__init__(f"{reason}: {detail}")
        self.reason, self.detail = reason, detail


@dataclasses.dataclass(frozen=True)
class Segment:
    """One caption and the frames [start, end) it describes; `tokens` is HumanML3D's POS string, if any."""

    text: str
    start: int
    end: int
    tokens: str = ""

    def to_json(self):
        out = {"text": self.text, "start": self.start, "end": self.end}
        return {**out, "tokens": self.tokens} if self.tokens else out

    @classmethod
    def from_json(cls, entry):
        return cls(entry["text"], int(entry["start"]), int(entry["end"]), entry.get("tokens", ""))


@dataclasses.dataclass
class RawClip:
    """A clip as read: either SOMA-30 joints [T, 30, 3] + global rotations [T, 30, 3, 3] (to be encoded) or
    features [T, C] of `kind`; captions as segments; `split` when the source says (HumanML3D), else None."""

    kind: str
    fps: float
    segments: tuple
    joints: np.ndarray | None = None
    rotations: np.ndarray | None = None
    features: np.ndarray | None = None
    split: str | None = None
    labels: dict | None = None  # a labelled corpus' clip labels (readers/bandai.py), kept in the index

    @property
    def num_frames(self):
        return len(self.features if self.features is not None else self.joints)
