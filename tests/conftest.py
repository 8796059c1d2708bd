import gc
import os
import pathlib

import jax
import pytest

pytest_plugins = ["tests.module_calls"]  # --every-module-called: the fast tier's coverage check

REPO = pathlib.Path(__file__).resolve().parents[1]
# CI lays shared/ beside the clone; T2MJAX_SHARED points elsewhere when needed.
SHARED = pathlib.Path(os.environ.get("T2MJAX_SHARED", REPO.parent / "shared"))
EXAMPLES = SHARED / "data" / "kimodo-soma30-examples"
CLIP_NAMES = sorted(p.name for p in EXAMPLES.glob("0*") if (p / "motion.npz").exists())


def pytest_configure(config):
    """Several test modules read the shared clips at import: without them, one clear error instead of dozens."""
    if not EXAMPLES.is_dir():
        raise pytest.UsageError(f"shared example clips not found at {EXAMPLES}: lay shared/ beside the checkout "
                                f"(as CI does) or set T2MJAX_SHARED")


@pytest.fixture(scope="session")
def examples_dir():
    if not EXAMPLES.is_dir():
        raise FileNotFoundError(f"shared example clips not found at {EXAMPLES}; set T2MJAX_SHARED")
    return EXAMPLES


@pytest.fixture(scope="session")
def tiny_bundle(tmp_path_factory):
    """The tiny synthetic bundle (random weights), converted by `t2mjax convert`, built once per pytest run.

    {"assets", "clip", "bundle", "convert_output"}: tests.synthetic_assets.session_bundle, whose memo also serves
    the modules that call it directly, so a run builds one bundle in all.
    """
    from tests.synthetic_assets import session_bundle  # torch and transformers: only for the tests that need it

    return session_bundle(tmp_path_factory)


@pytest.fixture(scope="module")
def single_torch_thread():
    """The reference's small forwards run far faster on one thread, above all on a shared 2-core machine."""
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(autouse=True, scope="session")
def _child_processes_share_compiled_code(tmp_path_factory):
    """The command-line tests' child interpreters compile the same tiny engine again and again: a persistent
    compilation cache named in the environment they inherit lets each load what an earlier one compiled. This
    process read its jax config at import, so it keeps no such cache and its compile counts are unchanged."""
    if "JAX_COMPILATION_CACHE_DIR" in os.environ:  # the developer's own cache: left as it is
        yield
        return
    os.environ["JAX_COMPILATION_CACHE_DIR"] = str(tmp_path_factory.mktemp("jax-compilation-cache"))
    try:
        yield
    finally:
        del os.environ["JAX_COMPILATION_CACHE_DIR"]


# Past this resident size (GB) the compiled executables are dropped after a test module; below it they are kept, so
# that the modules sharing the tiny bundle's engine passes compile them once per run instead of once each.
CACHE_LIMIT_GB = float(os.environ.get("T2MJAX_TEST_CACHE_GB", "3"))


def _resident_gb():
    """This process' resident memory in GB (Linux /proc), or None where it cannot be read."""
    try:
        pages = int(pathlib.Path("/proc/self/statm").read_text().split()[1])
    except (OSError, IndexError, ValueError):
        return None
    return pages * os.sysconf("SC_PAGE_SIZE") / 1e9


@pytest.fixture(autouse=True, scope="module")
def _free_compiled_code():
    """Drop jax's compiled executables after a test module once the process is large: the suite compiles thousands
    of programs, and keeping them all in one process grew it past 8 GB (and once crashed XLA's compiler)."""
    yield
    resident = _resident_gb()
    if resident is None or resident > CACHE_LIMIT_GB:
        jax.clear_caches()
        gc.collect()
