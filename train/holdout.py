"""Which clips a body trainer learns from and which it holds out: the dataset's split, or clips named on the
command line (`--held-out ID[,ID]`).

With only a few clips the hash split may leave 'val' empty, or hold out a clip one wants to train on. A
`HeldOut` view of a built dataset marks the named clips and their mirrored copies 'val' and every other
clip 'train'; the loaders (t2mjax.data.loader) read it as they read the dataset itself, because their
sources address clips by position in the same index.
"""

from t2mjax.data import store

TRAIN, HELD_OUT = "train", "val"


def resolve(dataset, names):
    """Clip ids for `names`: full ids, or the last part of an id (e.g. '01_single_text_prompt')."""
    ids = [clip["id"] for clip in dataset.clips if clip.get("mirror_of") is None]
    resolved = []
    for name in names:
        matches = [clip_id for clip_id in ids if clip_id == name or clip_id.rsplit("/", 1)[-1] == name]
        if len(matches) != 1:
            found = "no clip" if not matches else f"{len(matches)} clips ({matches})"
            raise ValueError(f"held_out: {name!r} names {found} of {dataset.directory}; name one of {ids}")
        resolved.append(matches[0])
    return resolved


class HeldOut(store.MotionDataset):
    """A built dataset whose split is: `held_out` clips (ids or short names) and their mirrors 'val', the rest
    'train'. The stats stay the dataset's own (bones_stats of its hash split's train clips)."""

    def __init__(self, directory, held_out):
        super().__init__(directory)
        self.held_out = tuple(resolve(self, held_out))
        if not self.held_out:
            raise ValueError("held_out: name at least one clip")
        chosen = set(self.held_out)
        self.clips = [dict(clip, split=HELD_OUT if (clip["id"] in chosen or clip.get("mirror_of") in chosen)
                           else TRAIN) for clip in self.clips]
        self.index = dict(self.index, clips=self.clips)
        if not self.positions(TRAIN):
            raise ValueError(f"held_out: {list(self.held_out)} leave no clip of {self.directory} to train on")


def open_dataset(directory, held_out=None):
    """(dataset, description) for a trainer: the hash split, or a HeldOut view when clips are named."""
    if held_out:
        dataset = HeldOut(directory, held_out)
        rule = f"--held-out {','.join(dataset.held_out)} (and mirrored copies)"
    else:
        dataset = store.MotionDataset(directory)
        rule = "the dataset's hash split"
        if not dataset.positions(TRAIN):
            raise ValueError(f"dataset: {dataset.directory} has no 'train' clips; name held-out clips with "
                             "--held-out and train on the rest")
    return dataset, {"rule": rule, "train": ids(dataset, TRAIN), "held_out": ids(dataset, HELD_OUT)}


def ids(dataset, split):
    return [dataset.clips[position]["id"] for position in dataset.positions(split)]
