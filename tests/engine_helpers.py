"""Engine test helpers."""

import jax.numpy as jnp
import numpy as np


def make_standing(engine):
    """Std 0 on root x / z: the decoded body never leaves its spot, so its travel is only the A-warp's time term."""
    active = list(engine.active_dims)
    std = np.asarray(engine.weights.std).copy()
    std[[active.index(0), active.index(2)]] = 0.0
    engine.weights = engine.weights.replace(std=engine.sharding.replicate(jnp.asarray(std)))
    return engine
