"""Counting compilations through jax.monitoring (for compile-count tests).

A compilation is an XLA backend compile or a load from the persistent compilation cache that the test run shares
(tests/conftest.py): either means a jitted call met a signature its process had no executable for.
"""
import contextlib

import jax

BACKEND_COMPILE_EVENT = "/jax/core/compile/backend_compile_duration"  # jax._src.dispatch.BACKEND_COMPILE_EVENT
CACHE_LOAD_EVENT = "/jax/compilation_cache/cache_retrieval_time_sec"  # recorded on a persistent-cache hit only
COMPILE_EVENTS = (BACKEND_COMPILE_EVENT, CACHE_LOAD_EVENT)


class CompileCount:
    """A jax.monitoring duration listener: counts compilations while `active`."""

    def __init__(self, active=True):
        self.count, self.active = 0, active

    def __call__(self, event, duration_secs, **kwargs):
        if self.active and event in COMPILE_EVENTS:
            self.count += 1


@contextlib.contextmanager
def listening(counter):
    """Registers `counter` with jax.monitoring for the block."""
    jax.monitoring.register_event_duration_secs_listener(counter)
    try:
        yield counter
    finally:
        jax.monitoring.unregister_event_duration_listener(counter)


@contextlib.contextmanager
def counting_compiles():
    """with counting_compiles() as compiles: ...; compiles.count is the number of compilations in the block."""
    with listening(CompileCount()) as compiles:
        yield compiles
