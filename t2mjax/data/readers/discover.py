"""Which reader owns each file or folder under the build's SRC paths, and the clip id each source gets.

A folder is a HumanML3D tree (new_joint_vecs/ + texts/: one source per clip), a Kimodo clip folder
(motion.npz), a Bandai-Namco-2 corpus folder (cfg/ + data/: one source per BVH), or a folder to walk: .npy,
.npz and .bvh files are sources; caption sidecars (.json, .txt), hidden files and other files are not. A tar
archive SRC is unpacked into a scratch folder and walked. Clip ids are "<SRC name>/<path below SRC without
suffix>" ("<name>" when SRC is the clip itself; "bandai-namco-2/<stem>" for corpus clips), so they do not
depend on where the data lives. A link that leads back into the folders being walked (or to itself) is a
SYMLINK_LOOP, listed, not followed.
"""

import dataclasses
import pathlib
import tempfile

from t2mjax.data import records
from t2mjax.data.readers import archive, bandai, bvh, checks, features, humanml3d, kimodo

KIMODO_FOLDER, FEATURES_NPY, SOMA_NPZ, BVH, HUMANML3D = "kimodo-folder", "npy", "npz", "bvh", "humanml3d"
BANDAI = bandai.CORPUS
FILE_READERS = {".npy": FEATURES_NPY, ".npz": SOMA_NPZ, ".bvh": BVH}


@dataclasses.dataclass(frozen=True)
class Source:
    """One clip's origin: `files` are what its hash covers; HumanML3D sources carry the tree root, the
    clip name and the split its split files give; `origin` names a file inside an archive SRC."""

    clip_id: str
    reader: str
    path: pathlib.Path
    files: tuple
    name: str = ""
    split: str | None = None
    origin: str = ""

    @property
    def shown(self):
        """Where the source came from, as the index and the report name it."""
        return self.origin or str(self.path)


def _file_source(path, clip_id):
    return Source(clip_id, FILE_READERS[path.suffix.lower()], path, tuple([path] + checks.sidecar_files(path)))


def _tree_sources(root, base, skipped):
    splits = humanml3d.split_of_names(root)
    sources = []
    for features_file in sorted((root / humanml3d.FEATURES_DIR).glob("*.npy")):
        name = features_file.stem
        split = None if splits is None else splits.get(name)
        if splits is not None and split is None:
            skipped.append({"source": str(features_file), "reason": records.NOT_IN_SPLIT,
                            "detail": f"{name} is listed in none of {', '.join(humanml3d.SPLITS)}.txt"})
            continue
        sources.append(Source(f"{base}/{name}", HUMANML3D, root, tuple(humanml3d.clip_files(root, name)), name, split))
    return sources


def _corpus_sources(folder):
    return [Source(f"{bandai.CORPUS}/{path.stem}", BANDAI, path, bandai.clip_files(path))
            for path in bandai.clip_paths(folder)]


def _loop(entry, ancestors, skipped):
    """True (and listed as skipped) when `entry` is a link that leads back to itself or to a folder it lies in."""
    if not entry.is_symlink():
        return False
    try:
        target = entry.resolve(strict=True)
    except FileNotFoundError:
        return False  # a dangling link is no source, as any other non-source file
    except (RuntimeError, OSError) as error:  # links that point at themselves or at each other
        skipped.append({"source": str(entry), "reason": records.SYMLINK_LOOP,
                        "detail": f"{entry} is a link that never reaches a file or folder ({error})"})
        return True
    if target.is_dir() and target in ancestors:
        skipped.append({"source": str(entry), "reason": records.SYMLINK_LOOP,
                        "detail": f"{entry} links back to {target}, a folder it lies in; not followed"})
        return True
    return False


def _walk(folder, base, prefix, skipped, exclude, ancestors=frozenset()):
    if humanml3d.is_tree(folder):
        return _tree_sources(folder, base if not prefix else f"{base}/{prefix}", skipped)
    if kimodo.is_clip_folder(folder):
        clip_id = f"{base}/{prefix}" if prefix else base
        return [Source(clip_id, KIMODO_FOLDER, folder, tuple(kimodo.folder_files(folder)))]
    if bandai.is_corpus_folder(folder):
        return _corpus_sources(folder)
    ancestors = ancestors | {folder.resolve()}
    sources = []
    for entry in sorted(folder.iterdir()):
        if entry.name.startswith(".") or _loop(entry, ancestors, skipped) or entry.resolve() == exclude:
            continue
        relative = f"{prefix}/{entry.name}" if prefix else entry.name
        if entry.is_dir():
            sources += _walk(entry, base, relative, skipped, exclude, ancestors)
        elif entry.suffix.lower() in FILE_READERS:
            sources.append(_file_source(entry, f"{base}/{relative.rsplit('.', 1)[0]}"))
    return sources


def _archive_sources(path, scratch, skipped, exclude):
    """Sources of an archive SRC, unpacked into a new folder under `scratch`; named by their place in it."""
    if scratch is None:
        raise ValueError(f"{path}: an archive SRC needs a scratch folder to unpack into")
    try:
        unpacked = archive.unpack(path, pathlib.Path(tempfile.mkdtemp(dir=scratch)) / archive.stem(path))
    except records.ClipSkipped as error:
        skipped.append({"source": str(path), "reason": error.reason, "detail": error.detail})
        return []
    found = []
    sources = _walk(unpacked, archive.stem(path), "", found, exclude)
    for entry in found:
        entry["source"] = entry["source"].replace(str(unpacked), str(path), 1)
    skipped += found
    return [dataclasses.replace(s, origin=f"{path}/{s.path.relative_to(unpacked)}") for s in sources]


def find_sources(paths, exclude=None, scratch=None):
    """(sources, skipped) for the SRC paths; skipped entries are {"source", "reason", "detail"}.

    `exclude` (the dataset being built, when it sits inside a SRC folder) is not walked; archive SRCs are
    unpacked under `scratch`, which must outlive the reading of their sources."""
    exclude = None if exclude is None else pathlib.Path(exclude).resolve()
    sources, skipped = [], []
    for raw in paths:
        path = pathlib.Path(raw)
        if path.is_dir():
            sources += _walk(path, path.resolve().name, "", skipped, exclude)
        elif path.is_file() and archive.is_archive(path):
            sources += _archive_sources(path, scratch, skipped, exclude)
        elif path.is_file() and path.suffix.lower() in FILE_READERS:
            sources.append(_file_source(path, path.stem))
        else:
            reason = "is not a .npy, .npz, .bvh file, a tar archive or a folder" if path.exists() else "does not exist"
            skipped.append({"source": str(path), "reason": records.UNREADABLE, "detail": f"{path} {reason}"})
    return sources, skipped


def read_source(source):
    """The RawClip of a source (raises ClipSkipped)."""
    if source.reader == KIMODO_FOLDER:
        return kimodo.read_folder(source.path)
    if source.reader == FEATURES_NPY:
        return features.read_npy(source.path)
    if source.reader == SOMA_NPZ:
        return features.read_npz(source.path)
    if source.reader == BVH:
        return bvh.read_bvh(source.path)
    if source.reader == HUMANML3D:
        return humanml3d.read_clip(source.path, source.name, source.split)
    if source.reader == BANDAI:
        return bandai.read_clip(source.path)
    raise ValueError(f"reader: unknown reader {source.reader!r}")
