import gc
import os
import pathlib
import shutil
import tempfile

import jax
import pytest

pytest_plugins = ["tests.module_calls"]  # --every-module-called: the fast tier's coverage check

REPO = pathlib.Path(__file__).resolve().parents[1]
# CI lays shared/ beside the clone; T2MJAX_SHARED points elsewhere when needed.
SHARED = pathlib.Path(os.environ.get("T2MJAX_SHARED", REPO.parent / "shared"))
# Compilations shorter than this are not worth a disk write and a read back.
MIN_CACHED_COMPILE_SECS = os.environ.get("T2MJAX_TEST_MIN_CACHED_COMPILE_SECS", "0.1")
EXAMPLES = SHARED / "data" / "kimodo-soma30-examples"
CLIP_NAMES = sorted(p.name for p in EXAMPLES.glob("0*") if (p / "motion.npz").exists())


def pytest_configure(config):
    """Several test modules read the shared clips at import: without them, one clear error instead of dozens."""
    if not EXAMPLES.is_dir():
        raise pytest.UsageError(f"shared example clips not found at {EXAMPLES}: lay shared/ beside the checkout "
                                f"(as CI does) or set T2MJAX_SHARED")
    _share_compiled_code(config)
    _compile_quickly()


def _share_compiled_code(config):
    """One persistent compilation cache for the whole run: the xdist workers, the command-line tests' child
    interpreters and each process after it drops its in-memory executables (below) load what any of them compiled,
    instead of compiling the same tiny engine again. The controller (or a lone process) makes the folder; workers
    and children inherit it through the environment. A developer's own JAX_COMPILATION_CACHE_DIR is used as it is."""
    if os.environ.get("T2MJAX_TEST_COMPILE_CACHE", "1") == "0":
        return
    if "JAX_COMPILATION_CACHE_DIR" not in os.environ:
        folder = tempfile.mkdtemp(prefix="t2mjax-test-jax-cache-")
        os.environ["JAX_COMPILATION_CACHE_DIR"] = folder
        os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", MIN_CACHED_COMPILE_SECS)
        config._t2mjax_made_cache = folder  # removed at the end of the run by the process that made it
    jax.config.update("jax_compilation_cache_dir", os.environ["JAX_COMPILATION_CACHE_DIR"])
    jax.config.update("jax_persistent_cache_min_compile_time_secs",
                      float(os.environ.get("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", MIN_CACHED_COMPILE_SECS)))


def _compile_quickly():
    """The suite compiles thousands of small programs that then run for milliseconds, so XLA's optimisation passes
    cost more than they save: compile with most of them off (measured in bench/results/test_tiers.md). Numbers stay
    within every tolerance; T2MJAX_TEST_FULL_OPTIMISATION=1 runs the suite as users' programs compile."""
    if os.environ.get("T2MJAX_TEST_FULL_OPTIMISATION") == "1":
        return
    os.environ.setdefault("JAX_DISABLE_MOST_OPTIMIZATIONS", "1")  # the command-line tests' child interpreters
    jax.config.update("jax_disable_most_optimizations", os.environ["JAX_DISABLE_MOST_OPTIMIZATIONS"] == "1")


def pytest_unconfigure(config):
    folder = getattr(config, "_t2mjax_made_cache", None)
    if folder is not None:
        shutil.rmtree(folder, ignore_errors=True)
        del os.environ["JAX_COMPILATION_CACHE_DIR"]


@pytest.fixture(scope="module")
def users_compile_options():
    """XLA's optimisations on, as users' programs compile, for the rest of a module: for the figures calibrated
    on them (a float32 rounding tolerance between two compilations, a training loss after tens of steps)."""
    previous = jax.config.read("jax_disable_most_optimizations")
    jax.config.update("jax_disable_most_optimizations", False)
    jax.clear_caches()  # the option is not in jit's cache key: programs compiled before must compile again
    yield
    jax.config.update("jax_disable_most_optimizations", previous)
    jax.clear_caches()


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


# Past this resident size (GB) the compiled executables are dropped after a test module; below it they are kept, so
# that the modules sharing the tiny bundle's engine passes compile them once per run instead of once each.
CACHE_LIMIT_GB = float(os.environ.get("T2MJAX_TEST_CACHE_GB", "5"))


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
