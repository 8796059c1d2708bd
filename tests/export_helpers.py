"""Shared by the export tests: a tiny engine, slowed so that its bodies need the follow-up rounds, and a way to
run a script in a fresh interpreter that cannot import the given packages."""

import json
import subprocess
import sys

import jax.numpy as jnp
import numpy as np

from t2mjax.geometry import constraints
from t2mjax.runtime.engine import Engine

CAPTION = "a person walks forward"

# A meta-path finder that refuses the named top-level packages, then the script as __main__.
_BLOCKED_RUN = """
import importlib.abc, json, runpy, sys
blocked = set(json.loads(sys.argv[1]))
class Refuse(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in blocked:
            raise ImportError(f"{name}: blocked in this process")
        return None
sys.meta_path.insert(0, Refuse())
script, sys.argv = sys.argv[2], sys.argv[2:]
runpy.run_path(script, run_name="__main__")
loaded = sorted(m for m in sys.modules if m.split(".")[0] in blocked)
assert not loaded, loaded
"""


def slowed_engine(bundle_dir, scale):
    """The engine of a bundle with the body's root x / z spread scaled by `scale` (< 1: follow-up rounds)."""
    engine = Engine.load(bundle_dir)
    active = list(engine.active_dims)
    std = np.asarray(engine.weights.std).copy()
    std[[active.index(0), active.index(2)]] *= scale
    engine.weights = engine.weights.replace(std=engine.sharding.replicate(jnp.asarray(std)))
    return engine


def path(text):
    return constraints.parse_waypoints(text)


def run_blocked(script, args, blocked, cwd):
    """Run `script args` in a fresh interpreter where importing any of `blocked` fails; returns the process."""
    command = [sys.executable, "-c", _BLOCKED_RUN, json.dumps(list(blocked)), str(script)] + [str(a) for a in args]
    result = subprocess.run(command, capture_output=True, text=True, cwd=cwd, timeout=300)
    assert result.returncode == 0, result.stderr[-3000:]
    return result
