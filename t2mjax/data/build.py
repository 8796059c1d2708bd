"""`t2mjax data build`: SRC paths -> a built dataset, re-encoding only the sources whose hash changed.

Axis letters: T frames, C feature width.
Per source: hash its files; reuse the stored array when the clip id, reader, hash and ENCODING match the
previous index, else read, validate and encode it. A source that breaks a rule is skipped with a named
reason (records.REASONS) and listed in the index and the report; strict=True turns any skip into an
error before anything is written. Layout and rules: docs/DATA.md.
"""

import dataclasses
import hashlib
import pathlib
import tempfile

import numpy as np
import tqdm

from t2mjax.data import corpus_splits, encode, label_captions, mirror, records, stats, store
from t2mjax.data.readers import bandai, discover, humanml3d

# Part of every cache key: change it whenever the bytes an unchanged source encodes to would change.
ENCODING = "soma369: kimodo smoother with final pass (banded x-update), contacts by rule; hml263: as read"
MIRROR_SUFFIX = "@mirror"
DEFAULT_VAL_FRACTION = DEFAULT_TEST_FRACTION = 0.05


class DataBuildError(ValueError):
    """The build cannot go on (strict mode with skipped sources, an output folder that is not a dataset)."""


@dataclasses.dataclass
class BuildReport:
    out: pathlib.Path
    kind: str | None
    clips: int
    frames: int
    hours: float
    captions: int
    splits: dict
    encoded: list  # clip ids read (and encoded) in this build
    reused: list  # clip ids whose stored array was kept
    skipped: list  # {"source", "reason", "detail"}
    notes: list

    def summary_lines(self):
        lines = [f"dataset {self.out}: {self.clips} clips ({self.kind}), {self.frames} frames = {self.hours:.3f} h, "
                 f"{self.captions} captions; splits " + ", ".join(f"{k} {v}" for k, v in self.splits.items()),
                 f"this build: {len(self.encoded)} sources read and encoded, {len(self.reused)} reused unchanged, "
                 f"{len(self.skipped)} skipped"]
        lines += [f"  skipped {entry['source']}: {entry['reason']}: {entry['detail']}" for entry in self.skipped]
        lines += [f"  note: {note}" for note in self.notes]
        return lines


def hash_files(files):
    """sha256 over each file's name and bytes (names only, so a moved dataset keeps its hashes)."""
    digest = hashlib.sha256()
    for path in files:
        digest.update(pathlib.Path(path).name.encode() + b"\0")
        with open(path, "rb") as stream:
            for block in iter(lambda: stream.read(1 << 20), b""):
                digest.update(block)
        digest.update(b"\0")
    return digest.hexdigest()


def split_of(clip_id, val_fraction, test_fraction):
    """A fixed split from the clip id's hash, so adding clips never moves the others."""
    unit = int.from_bytes(hashlib.sha256(clip_id.encode()).digest()[:8], "big") / 2.0 ** 64
    return "val" if unit < val_fraction else "test" if unit < val_fraction + test_fraction else "train"


def _skip(source, error):
    return {"source": source.shown if not source.name else str(source.files[0]), "reason": error.reason,
            "detail": error.detail}


def _check_output(out):
    if out.exists() and not out.is_dir():
        raise DataBuildError(f"out: {out} exists and is not a folder")
    if (out / store.INDEX_FILE).is_file():
        try:
            index = store.read_index(out)
        except ValueError as error:
            raise DataBuildError(f"out: {error}; refusing to overwrite it") from None
        _check_writable(out)
        return index
    if out.is_dir() and any(out.iterdir()):
        raise DataBuildError(f"out: {out} is a non-empty folder without {store.INDEX_FILE}; refusing to write into it")
    _check_writable(out)
    return None


def _check_writable(out):
    """Write a probe file where `out` is (or will be created), so a read-only place fails before any source is read."""
    existing = out
    while not existing.exists() and existing != existing.parent:
        existing = existing.parent
    if not existing.is_dir():
        raise DataBuildError(f"out: cannot write the dataset to {out}: {existing} is not a folder")
    try:
        with tempfile.TemporaryFile(dir=existing):
            pass
    except OSError as error:
        raise DataBuildError(f"out: cannot write the dataset to {out}: {error.strerror or error}") from None


def _plan(sources, old_clips, out, skipped, progress):
    """Per unique source: (source, sha, key, previous clip entry to reuse or None, RawClip or None)."""
    plan, seen = [], set()
    for source in tqdm.tqdm(sources, desc="reading", unit="source", disable=not progress):
        if source.clip_id in seen:
            skipped.append({"source": source.shown, "reason": records.DUPLICATE_ID,
                            "detail": f"clip id {source.clip_id!r} is already taken by an earlier source"})
            continue
        seen.add(source.clip_id)
        sha = hash_files(source.files)
        key = hashlib.sha256(f"{ENCODING}|{source.reader}|{sha}".encode()).hexdigest()
        prior = old_clips.get(source.clip_id)
        if prior is not None and prior.get("key") == key and (out / prior["array"]).is_file():
            plan.append((source, sha, key, prior, None))
            continue
        try:
            plan.append((source, sha, key, None, discover.read_source(source)))
        except records.ClipSkipped as error:
            skipped.append(_skip(source, error))
    return plan


def _one_kind(plan, skipped):
    kinds = [prior["kind"] if prior is not None else raw.kind for _, _, _, prior, raw in plan]
    kind = kinds[0] if kinds else None
    kept = []
    for item, item_kind in zip(plan, kinds):
        if item_kind == kind:
            kept.append(item)
        else:
            skipped.append({"source": item[0].shown, "reason": records.MIXED_KINDS,
                            "detail": f"{item[0].clip_id} is {item_kind}; this dataset holds {kind} clips "
                                      f"(the first source's kind)"})
    return kind, kept


def _encode_new(plan, batch_size, progress):
    """key -> features for the new items; SOMA joints are encoded in padded batches."""
    features = {key: raw.features for _, _, key, prior, raw in plan if prior is None and raw.features is not None}
    to_encode = [(key, raw) for _, _, key, prior, raw in plan if prior is None and raw.features is None]
    with tqdm.tqdm(total=len(to_encode), desc="encoding", unit="clip", disable=not progress) as bar:
        clips = [(raw.joints, raw.rotations) for _, raw in to_encode]
        for done, count in encode.encode_clips(clips, batch_size):
            features.update({to_encode[index][0]: array for index, array in done.items()})
            bar.update(count)
    return features


def _clip_entry(clip_id, source, sha, key, array, frames, fps, segments, split, kind, labels, mirror_of=None):
    return {"id": clip_id, "source": source.shown, "reader": source.reader,
            "files": [pathlib.Path(f).name for f in source.files], "sha256": sha, "key": key, "kind": kind,
            "array": array, "frames": int(frames), "fps": fps, "captions": [s.to_json() for s in segments],
            "split": split, "labels": labels, "mirror_of": mirror_of}


def _labels(item):
    _, _, _, prior, raw = item
    return raw.labels if prior is None else prior.get("labels")


def _mirrored_labels(labels):
    return None if labels is None else {**labels, "content": label_captions.mirrored_content(labels["content"])}


def _store_clips(plan, new_features, out, kind, mirror_clips, val_fraction, test_fraction, labelled_splits):
    """Write the new arrays (and mirrored copies); (clip entries, ids encoded, ids reused)."""
    (out / store.ARRAYS_DIR).mkdir(parents=True, exist_ok=True)
    clips, encoded, reused = [], [], []
    for item in plan:
        source, sha, key, prior, raw = item
        labels = _labels(item)
        array = f"{store.ARRAYS_DIR}/{key[:32]}.npy"
        if prior is None:
            np.save(out / array, np.asarray(new_features[key], np.float32))
            segments, frames, fps = raw.segments, raw.num_frames, raw.fps
            encoded.append(source.clip_id)
        else:
            segments = tuple(records.Segment.from_json(c) for c in prior["captions"])
            frames, fps = prior["frames"], prior["fps"]
            if labels is not None:  # captions follow the current templates, not those of the earlier build
                segments = bandai.captions(labels, frames)
            reused.append(source.clip_id)
        split = source.split or labelled_splits.get(source.clip_id) or split_of(source.clip_id, val_fraction,
                                                                                  test_fraction)
        clips.append(_clip_entry(source.clip_id, source, sha, key, array, frames, fps, segments, split, kind,
                                 labels))
        if mirror_clips and kind == records.SOMA369:
            mirrored = f"{store.ARRAYS_DIR}/{key[:32]}-mirror.npy"
            if not (out / mirrored).is_file():
                np.save(out / mirrored, mirror.mirror_features(np.load(out / array)))
            flipped = tuple(dataclasses.replace(s, text=mirror.mirror_caption(s.text)) for s in segments)
            clips.append(_clip_entry(source.clip_id + MIRROR_SUFFIX, source, sha, key, mirrored, frames, fps,
                                     flipped, split, kind, _mirrored_labels(labels), mirror_of=source.clip_id))
    return clips, encoded, reused


def _write_stats(out, kind, clips, plan, notes):
    folder = out / store.STATS_DIR
    folder.mkdir(exist_ok=True)
    for stale in folder.glob("*.npy"):
        stale.unlink()
    train = [clip for clip in clips if clip["split"] == "train"]
    if not train:
        notes.append("stats: no train clips, so no bones_stats were written")
        return
    arrays = (np.load(out / clip["array"], mmap_mode="r") for clip in train)
    trees = {source.path for source, *_ in plan if source.reader == discover.HUMANML3D}
    shipped = humanml3d.read_stats(next(iter(trees))) if kind == records.HML263 and len(trees) == 1 else None
    if kind == records.SOMA369:
        values, frames = stats.bones_stats(arrays)
        notes.append(f"stats: bones_stats from {len(train)} train clips ({frames} frames), {stats.NUM_ACTIVE} active "
                     f"dims (all but the quietest joint velocities)")
    elif shipped is not None:
        values = {"Mean": shipped[0], "Std": shipped[1]}
        notes.append("stats: Mean/Std copied from the HumanML3D tree")
    else:
        values, frames = stats.plain_stats(arrays)
        notes.append(f"stats: Mean/Std from {len(train)} train clips ({frames} frames)")
    for name, value in values.items():
        np.save(folder / f"{name}.npy", value)


def _label_cells(clips):
    """content -> style -> clip count, over the labelled clips (a mirrored copy counts under its own labels)."""
    cells = {}
    for clip in clips:
        if clip.get("labels"):
            styles = cells.setdefault(clip["labels"]["content"], {})
            styles[clip["labels"]["style"]] = styles.get(clip["labels"]["style"], 0) + 1
    return cells


def build_dataset(paths, out, *, strict=False, mirror_clips=False, val_fraction=DEFAULT_VAL_FRACTION,
                  test_fraction=DEFAULT_TEST_FRACTION, batch_size=encode.BATCH_SIZE, progress=False,
                  split_rule=corpus_splits.TAKES, held_out_actor=corpus_splits.DEFAULT_HELD_OUT_ACTOR):
    """Build (or update) the dataset at `out` from the SRC `paths`; returns a BuildReport.

    Labelled corpus clips get the `split_rule` split (corpus_splits); other clips the clip-id hash split."""
    if not (0 <= val_fraction and 0 <= test_fraction and val_fraction + test_fraction < 1):
        raise ValueError(f"val_fraction, test_fraction: must be >= 0 with a sum < 1, got {val_fraction}, "
                         f"{test_fraction}")
    if split_rule not in corpus_splits.RULES:
        raise ValueError(f"split_rule: must be one of {corpus_splits.RULES}, got {split_rule!r}")
    out = pathlib.Path(out)
    old = _check_output(out)
    old_clips = {clip["id"]: clip for clip in old["clips"] if clip["mirror_of"] is None} if old else {}
    with tempfile.TemporaryDirectory(prefix="t2mjax-unpack-") as scratch:  # archive SRCs, until they are read
        sources, skipped = discover.find_sources(paths, exclude=out, scratch=scratch)
        plan = _plan(sources, old_clips, out, skipped, progress)
    kind, plan = _one_kind(plan, skipped)
    if strict and skipped:
        listing = "; ".join(f"{e['source']}: {e['reason']}: {e['detail']}" for e in skipped)
        raise DataBuildError(f"--strict: {len(skipped)} source(s) would be skipped: {listing}")
    labelled = {item[0].clip_id: _labels(item) for item in plan if _labels(item) is not None}
    labelled_splits = corpus_splits.corpus_split(labelled, split_rule, val_fraction, test_fraction, held_out_actor)
    new_features = _encode_new(plan, batch_size, progress)

    clips, encoded, reused = _store_clips(plan, new_features, out, kind, mirror_clips, val_fraction, test_fraction,
                                          labelled_splits)
    notes = []
    if mirror_clips and kind == records.HML263:
        notes.append("mirror: 263-d clips are not mirrored here (HumanML3D ships its mirrored copies as M*.npy)")
    _write_stats(out, kind, clips, plan, notes)

    frames = sum(clip["frames"] for clip in clips)
    fps = clips[0]["fps"] if clips else 0.0
    splits = {split: sum(clip["split"] == split for clip in clips) for split in store.SPLITS}
    summary = {"clips": len(clips), "frames": frames, "hours": frames / fps / 3600 if fps else 0.0,
               "captions": sum(len(clip["captions"]) for clip in clips), "splits": splits,
               "skipped": len(skipped)}
    if labelled:
        summary["label_cells"] = _label_cells(clips)
        notes.append(f"splits: {len(labelled)} labelled corpus clips split by {split_rule} (docs/DATA.md)")
    index = {"format": store.FORMAT, "version": store.VERSION, "encoding": ENCODING, "kind": kind, "fps": fps,
             "mirror": bool(mirror_clips), "summary": summary, "clips": clips, "skipped": skipped,
             "notes": notes}
    store.write_json_atomically(out / store.INDEX_FILE, index)
    referenced = {out / clip["array"] for clip in clips}
    for stale in (out / store.ARRAYS_DIR).glob("*.npy"):
        if stale not in referenced:
            stale.unlink()
    return BuildReport(out, kind, len(clips), frames, summary["hours"], summary["captions"], splits, encoded,
                       reused, skipped, notes)
