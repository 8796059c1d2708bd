"""The bundle the demo runs on when no real one is given: random weights, built once into a cache directory.

Built in JAX alone (t2mjax.testing.synthetic), so it needs neither torch nor a source checkout.
"""

import os
import pathlib
import shutil
import tempfile

from t2mjax.testing.synthetic import NOTICE, build_synthetic_bundle

CACHE_ENV = "T2MJAX_CACHE"
BUNDLE_NAME = "synthetic-tiny-bundle-v2"
__all__ = ["NOTICE", "cache_dir", "synthetic_bundle"]


def cache_dir():
    root = os.environ.get(CACHE_ENV) or os.path.join(os.path.expanduser("~"), ".cache", "t2mjax")
    return pathlib.Path(root)


def synthetic_bundle(cache=None, log=print):
    """Path of the tiny synthetic bundle under `cache` (default: $T2MJAX_CACHE or ~/.cache/t2mjax), built on first use."""
    cache = cache_dir() if cache is None else pathlib.Path(cache)
    target = cache / BUNDLE_NAME
    if (target / "manifest.json").is_file():
        return target
    cache.mkdir(parents=True, exist_ok=True)
    log(f"t2mjax demo: building the synthetic bundle in {target} (first run only)")
    with tempfile.TemporaryDirectory(prefix=".synthetic-", dir=cache) as scratch:
        staging = pathlib.Path(scratch) / "bundle"
        build_synthetic_bundle(staging, size="tiny", seed=0)
        if not (target / "manifest.json").is_file():  # another process may have finished first
            shutil.rmtree(target, ignore_errors=True)
            os.replace(staging, target)
    return target
