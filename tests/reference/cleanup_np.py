"""Independent numpy reference of the cleanup's pin targets (docs/CLEANUP.md), one clip, span by span.

Written from the definition with explicit loops over spans, not from t2mjax.geometry.cleanup:
- a span is a maximal run of frames with contact > 0.5 (frames from valid_len on are ignored);
- its pinned frames are the span, the frame after it, and, for a one-frame span on the last valid frame, the
  frame before it unless that frame already follows an earlier span (velocities are forward differences and
  the last valid frame copies the previous one);
- excess = sum over the span's frames of max(speed - 0.15 m/s, 0) / fps, speed = fps |p[t+1] - p[t]| (the
  last valid frame copies the one before); pin = mean of the span's positions ("mean") or its first ("start");
- scale = max(exp(-excess / 1 mm), 1 - 0.5 m / max(D, 0.5 m)), D = the largest |p - pin| over pinned frames;
- pinned position q = pin + scale (p - pin).
"""

import numpy as np

CONTACT_SPEED, EXCESS_SCALE, MAX_CORRECTION = 0.15, 1e-3, 0.5


def contact_spans(contact):
    """[(first, last)] of the maximal runs of True in a 1-D bool array."""
    spans, start = [], None
    for frame, on in enumerate(contact):
        if on and start is None:
            start = frame
        if not on and start is not None:
            spans.append((start, frame - 1))
            start = None
    if start is not None:
        spans.append((start, len(contact) - 1))
    return spans


def pinned_frames(contact, valid_len):
    """For each span of contact [T] (bool, frames < valid_len): (span, list of pinned frames)."""
    contact = np.asarray(contact[:valid_len], bool)
    out = []
    for first, last in contact_spans(contact):
        frames = list(range(first, last + 1))
        if last + 1 < valid_len:
            frames.append(last + 1)
        elif first == valid_len - 1 and valid_len >= 2:
            claimed = valid_len >= 3 and contact[valid_len - 3]
            if not claimed:
                frames.insert(0, valid_len - 2)
        out.append(((first, last), frames))
    return out


def pinned_positions(positions, contact, valid_len, pin="mean", fps=30.0):
    """positions [T, 3] of one foot joint, contact [T] -> q [T, 3], NaN where the frame is not pinned."""
    positions = np.asarray(positions, np.float64)
    steps = np.linalg.norm(np.diff(positions[:valid_len], axis=0), axis=-1) * fps
    speed = np.concatenate([steps, steps[-1:]]) if valid_len >= 2 else np.zeros(1)
    q = np.full_like(positions, np.nan)
    for (first, last), frames in pinned_frames(contact, valid_len):
        excess = sum(max(speed[t] - CONTACT_SPEED, 0.0) for t in range(first, last + 1)) / fps
        target = positions[first:last + 1].mean(axis=0) if pin == "mean" else positions[first]
        reach = max(np.linalg.norm(positions[t] - target) for t in frames)
        scale = max(np.exp(-excess / EXCESS_SCALE), 1.0 - MAX_CORRECTION / max(reach, MAX_CORRECTION))
        for t in frames:
            q[t] = target + scale * (positions[t] - target)
    return q
