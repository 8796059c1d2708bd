"""Counting XLA backend compilations inside a block, through jax.monitoring (for compile-count tests)."""
import contextlib

import jax

BACKEND_COMPILE_EVENT = "/jax/core/compile/backend_compile_duration"  # jax._src.dispatch.BACKEND_COMPILE_EVENT


class CompileCount:
    def __init__(self):
        self.count = 0

    def __call__(self, event, duration_secs, **kwargs):
        if event == BACKEND_COMPILE_EVENT:
            self.count += 1


@contextlib.contextmanager
def counting_compiles():
    """with counting_compiles() as compiles: ...; compiles.count is the number of backend compilations."""
    compiles = CompileCount()
    jax.monitoring.register_event_duration_secs_listener(compiles)
    try:
        yield compiles
    finally:
        jax.monitoring.unregister_event_duration_listener(compiles)
