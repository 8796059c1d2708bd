"""The shapes of a model's variables for a config, traced once per process."""

import functools

import jax


def init_shapes(init, cfg):
    """ShapeDtypeStructs of `init(key, cfg)`'s tree: what converters and loaders validate against.

    Tracing a model's init takes a tenth of a second or more, and a process that loads bundles again (the demo,
    an evaluation, the tests) asks for the same config's shapes again: they are kept per config and x64 mode, and
    every caller gets its own copy of the tree's containers, so no caller can edit what the next one gets.
    """
    x64 = bool(jax.config.jax_enable_x64)
    try:
        hash(cfg)
    except TypeError:  # a config that holds a list: traced every time
        return _trace(init, cfg, x64)
    return jax.tree_util.tree_map(lambda leaf: leaf, _kept(init, cfg, x64))


def _trace(init, cfg, x64):
    del x64  # part of the memo's key only: the traced dtypes follow it
    return jax.eval_shape(lambda key: init(key, cfg), jax.random.key(0))


_kept = functools.lru_cache(maxsize=64)(_trace)
