"""t2mjax: path-controllable text-to-motion in JAX/Flax.

A caption and waypoints (frame, x, z) go in; a GRU controller rolls out a root path, a T2M-GPT body model
supplies the gait, and a parameter-free recompose puts the body on the path. See README.md.

The public face, imported on first use (so `import t2mjax` loads neither numpy nor jax):

    import t2mjax, jax
    engine = t2mjax.Engine.load(t2mjax.default_bundle())
    waypoints = t2mjax.parse_waypoints("0,0,0;100,1.5,4;199,0,8")
    [clip] = engine.generate(["a person walks forward"], [waypoints], T=200, key=jax.random.key(0))
    t2mjax.save_clip("walk.npz", clip)

Everything else keeps its sub-package path (docs/ARCHITECTURE.md lists them).
"""

import importlib

__version__ = "0.1.0"

# public name -> (module, attribute): the one table behind __getattr__, __all__ and __dir__
_PUBLIC = {
    "Engine": ("t2mjax.runtime.engine", "Engine"),
    "Clip": ("t2mjax.runtime.results", "Clip"),
    "Constraint": ("t2mjax.geometry.constraints", "Constraint"),
    "ConstraintList": ("t2mjax.geometry.constraints", "ConstraintList"),
    "parse_waypoints": ("t2mjax.geometry.constraints", "parse_waypoints"),
    "from_waypoints": ("t2mjax.geometry.constraints", "from_waypoints"),
    "Bundle": ("t2mjax.persistence.bundle", "Bundle"),
    "load_bundle": ("t2mjax.persistence.bundle", "load_bundle"),
    "default_bundle": ("t2mjax.persistence.default_model", "resolve"),
    "save_clip": ("t2mjax.runtime.outputs", "save_clip"),
    "load_clip": ("t2mjax.runtime.outputs", "load_clip"),
}

__all__ = ["__version__", *_PUBLIC]


def __getattr__(name):
    try:
        module, attribute = _PUBLIC[name]
    except KeyError:
        raise AttributeError(f"module 't2mjax' has no attribute {name!r}") from None
    value = getattr(importlib.import_module(module), attribute)
    globals()[name] = value  # later lookups skip __getattr__
    return value


def __dir__():
    return sorted(set(globals()) | set(_PUBLIC))
