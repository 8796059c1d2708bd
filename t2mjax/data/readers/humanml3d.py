"""The HumanML3D layout: new_joint_vecs/NAME.npy [T, 263], texts/NAME.txt, train/val/test.txt, Mean/Std.npy.

Axis letters: T frames (20 fps).
texts/NAME.txt: one caption per line, `caption#tokens#start#end`, start and end in seconds; 0#0 (or NaN)
means the whole clip, otherwise the caption describes frames [int(start * 20), int(end * 20)) as in
T2M-GPT's loader. The split of a clip is the split file that lists its name.
"""

import math

import numpy as np

from t2mjax.data import records
from t2mjax.data.readers import checks

FPS = 20.0
WIDTH = records.FEATURE_WIDTH[records.HML263]
FEATURES_DIR, TEXTS_DIR = "new_joint_vecs", "texts"
SPLITS = ("train", "val", "test")
STATS_FILES = ("Mean.npy", "Std.npy")


def is_tree(path):
    return path.is_dir() and (path / FEATURES_DIR).is_dir() and (path / TEXTS_DIR).is_dir()


def split_of_names(root):
    """name -> split from ROOT/{train,val,test}.txt; None when the tree has no split files."""
    found = [split for split in SPLITS if (root / f"{split}.txt").is_file()]
    if not found:
        return None
    names = {}
    for split in found:
        for line in (root / f"{split}.txt").read_text(encoding="utf-8").splitlines():
            if line.strip():
                names.setdefault(line.strip(), split)
    return names


def clip_files(root, name):
    return [p for p in (root / FEATURES_DIR / f"{name}.npy", root / TEXTS_DIR / f"{name}.txt") if p.is_file()]


def _seconds(text, where):
    try:
        value = float(text) if text.strip() else 0.0
    except ValueError:
        raise records.ClipSkipped(records.BAD_META, f"{where}: start/end must be seconds, got {text!r}") from None
    return 0.0 if math.isnan(value) else value


def parse_caption_line(line, num_frames, where):
    fields = line.split("#")
    if len(fields) < 4:
        raise records.ClipSkipped(records.BAD_META, f"{where}: expected caption#tokens#start#end, got {line!r}")
    caption, tokens = fields[0].strip(), fields[1].strip()
    start_s, end_s = _seconds(fields[2], where), _seconds(fields[3], where)
    if not caption:
        raise records.ClipSkipped(records.EMPTY_CAPTION, f"{where}: caption is empty")
    if start_s == 0.0 and end_s == 0.0:
        return records.Segment(caption, 0, num_frames, tokens)
    start, end = int(start_s * FPS), min(int(end_s * FPS), num_frames)
    if not 0 <= start < end:
        raise records.ClipSkipped(records.BAD_SEGMENTS, f"{where}: {start_s:g}-{end_s:g} s is not a span of the "
                                                        f"clip's {num_frames} frames")
    return records.Segment(caption, start, end, tokens)


def read_clip(root, name, split):
    features = checks.check_features(checks.load_npy(root / FEATURES_DIR / f"{name}.npy"), WIDTH,
                                     f"{FEATURES_DIR}/{name}.npy")
    text_path = root / TEXTS_DIR / f"{name}.txt"
    if not text_path.is_file():
        raise records.ClipSkipped(records.MISSING_CAPTION, f"{TEXTS_DIR}/{name}.txt does not exist")
    try:
        lines = text_path.read_text(encoding="utf-8").splitlines()
    except (OSError, UnicodeDecodeError) as error:
        raise records.ClipSkipped(records.UNREADABLE, f"{TEXTS_DIR}/{name}.txt: {error}") from None
    numbered = [(number, line) for number, line in enumerate(lines, 1) if line.strip()]
    if not numbered:
        raise records.ClipSkipped(records.EMPTY_CAPTION, f"{TEXTS_DIR}/{name}.txt has no caption lines")
    segments = tuple(parse_caption_line(line, len(features), f"{TEXTS_DIR}/{name}.txt:{number}")
                     for number, line in numbered)
    return records.RawClip(records.HML263, FPS, segments, features=features, split=split)


def read_stats(root):
    """(Mean [263], Std [263]) of the tree, or None when it ships none."""
    if not all((root / name).is_file() for name in STATS_FILES):
        return None
    mean, std = (np.asarray(np.load(root / name), np.float32) for name in STATS_FILES)
    return mean, std
