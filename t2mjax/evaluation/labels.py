"""Content and style labels of dataset clips, and the fixed-length windows the body evaluator reads.

Axis letters: T frames, N windows, W frames of a window.

Labels live in the dataset index (clip["labels"] = {"content", "style", "take", "actor"}; docs/DATA.md). A
clip without them cannot be judged by the evaluator: missing_labels() names each one, so that the caller can
say what is missing and still run the path metrics.
"""

import numpy as np

LABEL_FIELDS = ("content", "style")


def missing_labels(clip):
    """The LABEL_FIELDS that `clip` (an index entry) lacks, in order; () when it has them all."""
    labels = clip.get("labels") or {}
    return tuple(field for field in LABEL_FIELDS if not isinstance(labels.get(field), str) or not labels[field])


def require_labels(dataset, clip_ids, what="the body evaluator"):
    """{clip id: (content, style)} for `clip_ids` of `dataset`; a ValueError naming the clips without labels."""
    by_id = {clip["id"]: clip for clip in dataset.clips}
    found, lacking = {}, []
    for clip_id in dict.fromkeys(clip_ids):
        missing = missing_labels(by_id[clip_id])
        if missing:
            lacking.append(f"{clip_id!r} (no {' or '.join(missing)})")
        else:
            found[clip_id] = (by_id[clip_id]["labels"]["content"], by_id[clip_id]["labels"]["style"])
    if lacking:
        shown = ", ".join(lacking[:3]) + (f" and {len(lacking) - 3} more" if len(lacking) > 3 else "")
        raise ValueError(f"dataset {dataset.directory}: {len(lacking)} of {len(found) + len(lacking)} clips have no "
                         f"labels {list(LABEL_FIELDS)} in index.json ('labels'): {shown}; {what} needs a content "
                         f"and a style label per clip (a labelled corpus, e.g. Bandai-Namco-2: docs/DATA.md)")
    return found


def windows(features_T369, window, stride=None):
    """[N, W, 369] windows at starts 0, stride, ... (default stride W // 2), the last one ending at the clip's
    end; a clip shorter than W gives one window padded by holding its last frame (as the benchmark pads)."""
    features = np.asarray(features_T369, np.float32)
    if len(features) < window:
        return np.concatenate([features, np.repeat(features[-1:], window - len(features), 0)])[None]
    stride = stride or max(window // 2, 1)
    starts = list(range(0, len(features) - window + 1, stride))
    if starts[-1] != len(features) - window:
        starts.append(len(features) - window)
    return np.stack([features[start:start + window] for start in starts])


def clips_per_cell(dataset, split, count):
    """Ids of at most `count` clips of each content x style cell of `split` (None: all), mirrored copies out, in
    index order: a benchmark that keeps every cell with fewer cases. A ValueError names clips without labels."""
    positions = [p for p in dataset.positions(split, min_frames=2) if dataset.clips[p].get("mirror_of") is None]
    found = require_labels(dataset, [dataset.clips[p]["id"] for p in positions], "--per-cell")
    taken, chosen = {}, []
    for clip_id, cell in found.items():
        if taken.get(cell, 0) < count:
            taken[cell] = taken.get(cell, 0) + 1
            chosen.append(clip_id)
    return chosen
