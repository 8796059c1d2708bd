"""Writing one converted component: an orbax tree plus a JSON description, staged and renamed at the end.

Every converter ends the same way (SYSTEM.md): never overwrite without force, write into a temporary
directory beside the target, reload what was written and compare it leaf by leaf, then rename, so a failed
conversion never leaves a half-written directory under the final name.
"""

import json
import os
import shutil
import tempfile

from t2mjax import checkpoint


def refuse_existing(out_dir, force):
    """Raise before any work when out_dir exists and force is off; returns out_dir made absolute."""
    out_dir = os.path.abspath(out_dir)
    if os.path.exists(out_dir) and not force:
        raise FileExistsError(f"{out_dir}: already exists (pass --force to overwrite)")
    return out_dir


def write_component(out_dir, tree_name, tree, expected, json_name, description, force=False, what=None):
    """Write out_dir/{tree_name (orbax), json_name}; returns the tree as restored from disk."""
    out_dir = refuse_existing(out_dir, force)
    parent = os.path.dirname(out_dir)
    os.makedirs(parent, exist_ok=True)
    staging = tempfile.mkdtemp(prefix=f".staging-{os.path.basename(out_dir)}-", dir=parent)
    try:
        restored = checkpoint.save_and_verify(os.path.join(staging, tree_name), tree, expected, what=what)
        with open(os.path.join(staging, json_name), "w") as handle:
            json.dump(description, handle, indent=2)
        if os.path.exists(out_dir):
            shutil.rmtree(out_dir)
        os.replace(staging, out_dir)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return restored
