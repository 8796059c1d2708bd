"""The bundle the demo runs on when no real one is given: random weights, built once into a cache directory.

It is made the way the test suite makes it: tests/synthetic_assets.py writes published-layout .pth files from
the PyTorch reference modules (random weights, stats from the shared example clips) and convert/build_bundle.py
converts them. Both need torch and a source checkout (tests/ is not installed, the clips live in ../shared),
so they are imported only here, only when the cache is empty; a bundle already in the cache loads without
either.
"""

import os
import pathlib
import shutil
import tempfile

CACHE_ENV = "T2MJAX_CACHE"
BUNDLE_NAME = "synthetic-tiny-bundle"
NOTICE = "synthetic random weights: the motion is meaningless"


def cache_dir():
    root = os.environ.get(CACHE_ENV) or os.path.join(os.path.expanduser("~"), ".cache", "t2mjax")
    return pathlib.Path(root)


def synthetic_bundle(cache=None, log=print):
    """Path of the tiny synthetic bundle under `cache` (default: $T2MJAX_CACHE or ~/.cache/t2mjax), built on
    first use. Raises RuntimeError saying what is missing when it cannot be built here."""
    cache = cache_dir() if cache is None else pathlib.Path(cache)
    target = cache / BUNDLE_NAME
    if (target / "manifest.json").is_file():
        return target
    try:
        from convert import build_bundle
        from tests import synthetic_assets
    except ModuleNotFoundError as error:
        raise RuntimeError(
            f"t2mjax demo: no --bundle given and the synthetic bundle ({target}) cannot be built here: it needs "
            f"a t2mjax source checkout with torch installed (missing module {error.name!r}). Pass --bundle DIR "
            f"(a bundle made by `t2mjax convert`).") from None
    cache.mkdir(parents=True, exist_ok=True)
    log(f"t2mjax demo: building the synthetic bundle in {target} (first run only)")
    with tempfile.TemporaryDirectory(prefix=".synthetic-assets-", dir=cache) as scratch:
        paths = synthetic_assets.build_synthetic_assets(scratch, size="tiny", seed=0)
        staging = pathlib.Path(scratch) / "bundle"
        build_bundle.build_bundle(paths["assets"], paths["clip"], str(staging), verify_md5=False,
                                  log=lambda message: None)
        if not (target / "manifest.json").is_file():  # another process may have finished first
            shutil.rmtree(target, ignore_errors=True)
            os.replace(staging, target)
    return target
