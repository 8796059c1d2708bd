"""Random variables for a model's abstract tree, drawn with numpy: a test helper.

XLA:CPU compiles jax.random's partitionable threefry slowly (seconds per init here), and a test that needs
some weights, not the library's init, does not need to pay for it. LayerNorm scales are drawn around 1.
"""

import jax
import numpy as np


def random_variables(abstract, seed=0, std=0.05):
    rng = np.random.default_rng(seed)

    def draw(path, leaf):
        values = rng.normal(0.0, std, leaf.shape).astype(leaf.dtype)
        return values + 1 if jax.tree_util.keystr(path).endswith("['scale']") else values

    return jax.tree_util.tree_map_with_path(draw, abstract)
