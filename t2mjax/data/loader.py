"""grain pipelines over a built dataset: one loader, the trainer picks the transforms.

Axis letters: B batch, T frames, A active dims, N tokens.
make_loader: clips of a split -> seeded shuffle (a new order each epoch) -> repeat -> the transforms ->
batches of B (formed before any worker split, so the batches do not depend on worker_count) ->
optionally worker processes (mp_prefetch). iter(loader) has get_state() / set_state(state) (a small
JSON-able dict), and grain.checkpoint.CheckpointSave / CheckpointRestore put that state in an orbax
checkpoint, so a resumed run sees the batches an uninterrupted one would. Presets: vq_loader,
gpt_loader, controller_loader.
"""

import grain
import numpy as np

from t2mjax.data import records, store, transforms

PAD_ID_OFFSET, END_ID_OFFSET = 1, 0  # T2M-GPT: END = nb_code, PAD = nb_code + 1


class ClipSource(grain.sources.RandomAccessDataSource):
    """Random access to the clips at `positions` of a built dataset (opened lazily in each process)."""

    def __init__(self, directory, positions):
        self.directory = str(directory)
        self.positions = [int(p) for p in positions]
        self._dataset = None

    def __len__(self):
        return len(self.positions)

    def __repr__(self):  # grain compares it when restoring a DataLoader state
        return f"ClipSource({self.directory!r}, {len(self.positions)} clips)"

    def __getstate__(self):
        return {"directory": self.directory, "positions": self.positions, "_dataset": None}

    def __getitem__(self, index):
        if self._dataset is None:
            self._dataset = store.MotionDataset(self.directory)
        position = self.positions[index]
        clip = self._dataset.clips[position]
        segments = np.array([[c["start"], c["end"]] for c in clip["captions"]], np.int64).reshape(-1, 2)
        return {"features": self._dataset.features(position), "clip": position, "clip_id": clip["id"],
                "segments": segments, "captions": tuple(c["text"] for c in clip["captions"])}


def _dataset(dataset):
    return dataset if isinstance(dataset, store.MotionDataset) else store.MotionDataset(dataset)


def make_loader(dataset, element_transforms, *, batch_size, seed, split="train", min_frames=1, num_epochs=None,
                worker_count=0, worker_buffer_size=2, drop_remainder=True):
    """A grain IterDataset of batches; `dataset` is a MotionDataset or its folder.

    element_transforms: grain Map / RandomMap transforms applied in order to each source record (see
    t2mjax.data.transforms); their output must have fixed shapes to batch. num_epochs=None repeats forever.
    """
    dataset = _dataset(dataset)
    positions = dataset.positions(split, min_frames)
    if not positions:
        raise ValueError(f"split: {dataset.directory} has no {split!r} clips with at least {min_frames} frames")
    if not isinstance(batch_size, int) or batch_size < 1:
        raise ValueError(f"batch_size: must be an integer >= 1, got {batch_size!r}")
    pipeline = grain.MapDataset.source(ClipSource(dataset.directory, positions)).seed(seed).shuffle()
    pipeline = pipeline.repeat(num_epochs)
    for transform in element_transforms:
        if isinstance(transform, grain.transforms.RandomMap):
            pipeline = pipeline.random_map(transform)
        else:
            pipeline = pipeline.map(transform)
    loader = pipeline.batch(batch_size, drop_remainder=drop_remainder).to_iter_dataset()
    if worker_count:
        options = grain.MultiprocessingOptions(num_workers=worker_count, per_worker_buffer_size=worker_buffer_size)
        loader = loader.mp_prefetch(options)
    return loader


def vq_loader(dataset, *, window=64, batch_size=256, seed=0, stats=None, split="train", **options):
    """Batches {"features" [B, window, A] normalised active dims (all dims for 263-d data), "clip", "start",
    "caption"}; stats default to the dataset's bones_stats (T2M-GPT: 64-frame windows, batch 256)."""
    dataset = _dataset(dataset)
    stats = dataset.stats() if stats is None else stats
    if stats is None:
        raise ValueError(f"stats: {dataset.directory} has no bones_stats; pass stats={{'Mean', 'Std', ...}}")
    normalise = transforms.Normalise(stats["Mean"], stats["Std"], stats.get("ActiveDims"))
    return make_loader(dataset, [transforms.RandomWindow(window), normalise], batch_size=batch_size, seed=seed,
                       split=split, min_frames=window, **options)


def controller_loader(dataset, *, window, batch_size, seed=0, split="train", **options):
    """Batches {"path" [B, window, 2], "facing" [B, window], "caption" [B], "clip", "start"} of 369-d clips."""
    dataset = _dataset(dataset)
    if dataset.kind != records.SOMA369:
        raise ValueError(f"dataset: the controller needs {records.SOMA369} clips, {dataset.directory} holds "
                         f"{dataset.kind}")
    return make_loader(dataset, [transforms.RandomWindow(window), transforms.ControllerTargets()],
                       batch_size=batch_size, seed=seed, split=split, min_frames=window, **options)


def gpt_loader(dataset, tokens_by_clip, *, nb_code=512, block_size=51, batch_size=128, seed=0, split="train",
               frames_per_token=4, **options):
    """Batches {"ids" [B, block_size], "length" [B], "has_end" [B], "caption" [B], "clip"} from the VQ token
    ids of each clip (token_rows); END = nb_code, PAD = nb_code + 1 as in T2M-GPT."""
    row = transforms.TokenRow(tokens_by_clip, block_size, nb_code + END_ID_OFFSET, nb_code + PAD_ID_OFFSET,
                              frames_per_token)
    return make_loader(dataset, [row], batch_size=batch_size, seed=seed, split=split,
                       min_frames=frames_per_token, **options)


def token_rows(dataset, encode_fn, *, split="train", frames_per_token=4, seed=0):
    """{clip id: token ids [N]} with ids = encode_fn(features [T', C]) over a crop of T' = T // 4 * 4 frames
    at a random offset (T2M-GPT pre-tokenises once per motion). encode_fn is the trainer's (normalise,
    VQ encode); the crop offset is < frames_per_token, so segment frames map to tokens by // 4."""
    dataset = _dataset(dataset)
    rng = np.random.default_rng(seed)
    rows = {}
    for position in dataset.positions(split, frames_per_token):
        features = dataset.features(position)
        usable = len(features) // frames_per_token * frames_per_token
        offset = int(rng.integers(len(features) - usable + 1))
        rows[dataset.clips[position]["id"]] = np.asarray(encode_fn(np.asarray(features[offset:offset + usable])))
    return rows
