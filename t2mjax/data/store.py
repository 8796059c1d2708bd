"""The built dataset on disk: index.json, one .npy per clip under arrays/, stats under bones_stats/.

Axis letters: T frames, C feature width (369 or 263).
Layout and index schema: docs/DATA.md. MotionDataset is the random-access reader the loaders and trainers
use; each clip's array is memory-mapped on first access, so a worker process touches only what it reads.
"""

import json
import pathlib
import threading

import numpy as np

from t2mjax.core import staged_files
from t2mjax.data import records

FORMAT = "t2mjax-motion-dataset"
VERSION = 1
INDEX_FILE = "index.json"
ARRAYS_DIR = "arrays"
STATS_DIR = "bones_stats"
SPLITS = ("train", "val", "test")
# np.load parses the header with ast.literal_eval, which CPython 3.11 breaks under threads (gh-106905,
# "AST constructor recursion depth mismatch"); grain's reader threads open clips at once.
_OPEN_LOCK = threading.Lock()


def write_json_atomically(path, value):
    with staged_files.staged_file(path) as staging, open(staging, "w", encoding="utf-8") as stream:
        json.dump(value, stream, indent=1, ensure_ascii=False)
        stream.write("\n")


def read_index(directory):
    """The index dict of a built dataset (FileNotFoundError / ValueError when it is not one)."""
    path = pathlib.Path(directory) / INDEX_FILE
    if not path.is_file():
        raise FileNotFoundError(f"{directory}: no {INDEX_FILE} (not a dataset built by `t2mjax data build`)")
    try:
        index = json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as error:
        raise ValueError(f"{path}: not valid JSON ({error}); rebuild the dataset with `t2mjax data build`") from None
    if not isinstance(index, dict) or not isinstance(index.get("clips"), list):
        raise ValueError(f"{path}: expected an object with a 'clips' list (docs/DATA.md)")
    if index.get("format") != FORMAT or index.get("version") != VERSION:
        raise ValueError(f"{path}: format {index.get('format')!r} version {index.get('version')!r}; this reader "
                         f"reads {FORMAT!r} version {VERSION}")
    return index


class MotionDataset:
    """Random access to a built dataset: clip entries, features per clip, stats."""

    def __init__(self, directory):
        self.directory = pathlib.Path(directory).resolve()
        self.index = read_index(self.directory)
        self.kind = self.index["kind"]
        self.fps = float(self.index["fps"])
        self.feature_width = records.FEATURE_WIDTH[self.kind] if self.kind else 0
        self.clips = self.index["clips"]
        self._arrays = {}

    def __len__(self):
        return len(self.clips)

    def __repr__(self):
        return f"MotionDataset({str(self.directory)!r}, {len(self)} clips)"

    def position(self, clip_id):
        for position, clip in enumerate(self.clips):
            if clip["id"] == clip_id:
                return position
        raise KeyError(f"clip_id: {clip_id!r} is not in {self.directory}")

    def features(self, position):
        """[T, C] float32, memory-mapped (read-only)."""
        array = self._arrays.get(position)
        if array is None:
            clip = self.clips[position]
            path = self.directory / clip["array"]
            where = f"{self.directory}: clip {clip['id']!r}: {path}"
            try:
                with _OPEN_LOCK:
                    array = np.load(path, mmap_mode="r")
            except (OSError, ValueError, EOFError) as error:  # truncated, not an .npy, or pickled
                reason = "not an .npy array" if "pickle" in str(error) else str(error).strip() or type(error).__name__
                raise ValueError(f"{where}: cannot be read ({reason}); rebuild the dataset") from None
            if array.ndim != 2 or array.shape != (clip["frames"], self.feature_width or array.shape[1]):
                raise ValueError(f"{where}: shape {array.shape}, the index says ({clip['frames']}, "
                                 f"{self.feature_width}); rebuild the dataset")
            self._arrays[position] = array
        return array

    def segments(self, position):
        return tuple(records.Segment.from_json(entry) for entry in self.clips[position]["captions"])

    def positions(self, split=None, min_frames=1):
        """Positions of the clips in `split` (None: all) with at least `min_frames` frames."""
        if split is not None and split not in SPLITS:
            raise ValueError(f"split: must be one of {SPLITS} or None, got {split!r}")
        return [p for p, clip in enumerate(self.clips)
                if (split is None or clip["split"] == split) and clip["frames"] >= min_frames]

    def stats(self):
        """{'Mean', 'Std'[, 'ActiveDims', 'ConstFill']} from bones_stats/, or None when the build wrote none."""
        folder = self.directory / STATS_DIR
        names = ("Mean", "Std", "ActiveDims", "ConstFill")
        found = {name: np.load(folder / f"{name}.npy") for name in names if (folder / f"{name}.npy").is_file()}
        return found or None
