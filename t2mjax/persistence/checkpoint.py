"""orbax save/restore of parameter pytrees, checked against the shapes a config implies, and staged writes.

Everything the project writes to disk as a directory (a component, a bundle, a converter's output) is built in
a staging directory beside the target and renamed at the end (`staged_directory`), so a crash never leaves half
a directory under the final name.
"""

import contextlib
import hashlib
import json
import logging
import os
import shutil
import tempfile

import jax
import numpy as np
import orbax.checkpoint as ocp


def read_json(path, label, missing):
    """The JSON value in `path` (a component.json, a manifest.json): FileNotFoundError(missing) when there is no
    such file, a ValueError naming `label` when it is not valid JSON."""
    if not os.path.isfile(path):
        raise FileNotFoundError(missing)
    try:
        with open(path) as stream:
            return json.load(stream)
    except (json.JSONDecodeError, UnicodeDecodeError) as error:
        raise ValueError(f"{label}: not valid JSON ({error})") from None


def tree_signature(tree):
    """{path: (shape, dtype)} for every leaf; used to compare two trees leaf by leaf."""
    flat = jax.tree_util.tree_flatten_with_path(tree)[0]
    return {jax.tree_util.keystr(path): (tuple(leaf.shape), np.dtype(leaf.dtype)) for path, leaf in flat}


def check_tree_matches(tree, expected, what):
    """Raise a ValueError naming every missing, unexpected or mis-shaped leaf of `tree` against `expected`.

    `expected` is any pytree of arrays or ShapeDtypeStructs, typically a component's `abstract(cfg)`.
    """
    got, want = tree_signature(tree), tree_signature(expected)
    missing = sorted(set(want) - set(got))
    unexpected = sorted(set(got) - set(want))
    wrong = sorted(f"{k}: got {got[k]}, expected {want[k]}" for k in set(got) & set(want) if got[k] != want[k])
    if missing or unexpected or wrong:
        lines = [f"{what}: the parameter tree does not match its config"]
        if missing:
            lines.append("missing: " + ", ".join(missing))
        if unexpected:
            lines.append("unexpected: " + ", ".join(unexpected))
        if wrong:
            lines.append("shape/dtype: " + "; ".join(wrong))
        raise ValueError("\n".join(lines))


def refuse_existing(path, force):
    """The absolute path; raises FileExistsError when it exists and force is off (checked before any work)."""
    path = os.path.abspath(path)
    if os.path.exists(path) and not force:
        raise FileExistsError(f"{path}: already exists (pass --force / force=True to overwrite)")
    return path


@contextlib.contextmanager
def staged_directory(path, force=False):
    """Yield an empty staging directory beside `path`; on success it replaces `path`, on error it is removed."""
    path = refuse_existing(path, force)
    parent = os.path.dirname(path)
    os.makedirs(parent, exist_ok=True)
    staging = tempfile.mkdtemp(prefix=f".staging-{os.path.basename(path)}-", dir=parent)
    try:
        yield staging
        if os.path.exists(path):
            shutil.rmtree(path)
        os.replace(staging, path)
    finally:
        shutil.rmtree(staging, ignore_errors=True)


def save_tree(path, tree):
    """Write `tree` (host arrays) as an orbax checkpoint at the absolute `path`, which must not exist."""
    checkpointer = ocp.StandardCheckpointer()
    checkpointer.save(os.path.abspath(path), jax.tree_util.tree_map(np.asarray, tree))
    checkpointer.wait_until_finished()


@contextlib.contextmanager
def _quiet_orbax():
    # A damaged tree makes orbax's async readers log a traceback per leaf before the one error we report.
    logger = logging.getLogger("absl")
    level = logger.level
    logger.setLevel(logging.CRITICAL)
    try:
        yield
    finally:
        logger.setLevel(level)


def restore_tree(path, expected, what=None):
    """Restore the orbax tree at `path` into the structure of `expected` (arrays or ShapeDtypeStructs).

    The stored tree is checked against `expected` first, so a checkpoint of another config fails with the
    leaves that differ; an unreadable tree fails with one line naming it.
    """
    path = os.path.abspath(path)
    what = what or path
    if not os.path.isdir(path):
        raise FileNotFoundError(f"{what}: no orbax checkpoint at {path}")
    checkpointer = ocp.StandardCheckpointer()
    try:
        with _quiet_orbax():
            stored = checkpointer.metadata(path)
            stored = getattr(stored, "item_metadata", stored)
            stored = getattr(stored, "tree", stored)
            if not jax.tree_util.tree_leaves(stored) and jax.tree_util.tree_leaves(expected):
                raise ValueError(f"{what}: the orbax tree at {path} has no readable metadata (its _METADATA file is "
                                 f"missing or damaged), so none of its arrays can be found")
            check_tree_matches(stored, expected, what)
            target = jax.tree_util.tree_map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype), expected)
            return checkpointer.restore(path, target)
    except ValueError as error:
        if "does not match its config" in str(error) or "has no readable metadata" in str(error):
            raise
        raise ValueError(f"{what}: the orbax tree at {path} cannot be read ({type(error).__name__}: "
                         f"{str(error).splitlines()[0] if str(error) else ''})") from None
    except (OSError, RuntimeError, KeyError) as error:
        raise ValueError(f"{what}: the orbax tree at {path} cannot be read ({type(error).__name__}: "
                         f"{str(error).splitlines()[0] if str(error) else ''})") from None


def check_trees_equal(saved, restored, what):
    """Raise naming the first leaf that changed between saving and restoring."""
    for (key, want), got in zip(jax.tree_util.tree_flatten_with_path(saved)[0], jax.tree_util.tree_leaves(restored)):
        if not np.array_equal(np.asarray(want), np.asarray(got)):
            raise RuntimeError(f"{what}: leaf {jax.tree_util.keystr(key)} changed between save and restore")


def file_digests(directory):
    """{relative path: sha256} of every file below `directory`, in sorted order."""
    digests = {}
    for root, _, files in sorted(os.walk(directory)):
        for name in sorted(files):
            full = os.path.join(root, name)
            digests[os.path.relpath(full, directory)] = file_hash(full)
    return dict(sorted(digests.items()))


def file_hash(path, algorithm="sha256", chunk_size=1 << 20):
    """Hex digest of a file (sha256 for what t2mjax writes; md5 and others for published files)."""
    digest = hashlib.new(algorithm)
    with open(path, "rb") as handle:
        for chunk in iter(lambda: handle.read(chunk_size), b""):
            digest.update(chunk)
    return digest.hexdigest()
