"""orbax save/restore of parameter pytrees, validated against the shapes a config implies.

Saving goes through a temporary directory renamed at the end, so a crash never leaves half a tree under
the final name.
"""

import os
import shutil
import tempfile

import jax
import numpy as np
import orbax.checkpoint as ocp


def tree_signature(tree):
    """{path: (shape, dtype)} for every leaf; used to compare two trees leaf by leaf."""
    flat = jax.tree_util.tree_flatten_with_path(tree)[0]
    return {jax.tree_util.keystr(path): (tuple(leaf.shape), np.dtype(leaf.dtype)) for path, leaf in flat}


def check_tree_matches(tree, expected, what):
    """Raise a ValueError naming every missing, unexpected or mis-shaped leaf of `tree` against `expected`.

    `expected` is any pytree of arrays or ShapeDtypeStructs, typically jax.eval_shape of the module's init.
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


def save_tree(path, tree, force=False):
    """Write `tree` as an orbax checkpoint at `path` (absolute or relative); refuses to overwrite unless force."""
    path = os.path.abspath(path)
    if os.path.exists(path) and not force:
        raise FileExistsError(f"{path}: already exists (pass force=True / --force to overwrite)")
    parent = os.path.dirname(path)
    os.makedirs(parent, exist_ok=True)
    staging = tempfile.mkdtemp(prefix=".staging-", dir=parent)
    target = os.path.join(staging, "tree")
    checkpointer = ocp.StandardCheckpointer()
    checkpointer.save(target, jax.tree_util.tree_map(np.asarray, tree))
    checkpointer.wait_until_finished()
    if os.path.exists(path):
        shutil.rmtree(path)
    os.replace(target, path)
    shutil.rmtree(staging, ignore_errors=True)
    return path


def restore_tree(path, expected, what=None):
    """Restore the orbax tree at `path` into the structure of `expected` (arrays or ShapeDtypeStructs).

    The stored tree is checked against `expected` first, so a checkpoint from another config fails with the
    leaves that differ rather than with an orbax error.
    """
    path = os.path.abspath(path)
    what = what or path
    if not os.path.isdir(path):
        raise FileNotFoundError(f"{what}: no orbax checkpoint at {path}")
    checkpointer = ocp.StandardCheckpointer()
    stored = checkpointer.metadata(path)
    stored = getattr(stored, "item_metadata", stored)
    stored = getattr(stored, "tree", stored)
    check_tree_matches(stored, expected, what)
    target = jax.tree_util.tree_map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype), expected)
    return checkpointer.restore(path, target)


def save_and_verify(path, tree, expected, force=False, what=None):
    """Check `tree` against `expected`, save it, restore it and compare every leaf: what converters use."""
    what = what or path
    check_tree_matches(tree, expected, what)
    save_tree(path, tree, force=force)
    restored = restore_tree(path, expected, what)
    for (key, want), got in zip(jax.tree_util.tree_flatten_with_path(tree)[0], jax.tree_util.tree_leaves(restored)):
        if not np.array_equal(np.asarray(want), np.asarray(got)):
            raise RuntimeError(f"{what}: leaf {jax.tree_util.keystr(key)} changed between save and restore")
    return restored
