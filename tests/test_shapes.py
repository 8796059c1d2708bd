"""t2mjax.core.shapes: a config's variable shapes are traced once per process, and no caller can edit the memo."""

import dataclasses

import jax
import jax.numpy as jnp

from t2mjax.core import shapes


@dataclasses.dataclass(frozen=True)
class Sizes:
    width: int
    depth: object = 2


def _counting_init():
    calls = []

    def init(key, cfg):
        calls.append(cfg)
        return {"params": {"w": jnp.zeros((cfg.width, cfg.width)), "b": jnp.zeros(cfg.width)}}

    return init, calls


def test_one_trace_per_config_and_a_fresh_tree_each_time():
    init, calls = _counting_init()
    first = shapes.init_shapes(init, Sizes(3))
    first["params"]["w"] = "edited by a caller"
    second = shapes.init_shapes(init, Sizes(3))
    assert len(calls) == 1
    assert second["params"]["w"].shape == (3, 3) and second["params"]["b"].dtype == jnp.float32
    assert shapes.init_shapes(init, Sizes(5))["params"]["b"].shape == (5,) and len(calls) == 2


def test_the_x64_mode_is_part_of_the_key():
    init, calls = _counting_init()
    assert shapes.init_shapes(init, Sizes(4))["params"]["b"].dtype == jnp.float32
    with jax.enable_x64(True):
        assert shapes.init_shapes(init, Sizes(4))["params"]["b"].dtype == jnp.float64
    assert len(calls) == 2


def test_a_config_holding_a_list_is_traced_each_time():
    init, calls = _counting_init()
    for _ in range(2):
        assert shapes.init_shapes(init, Sizes(2, depth=[1, 2]))["params"]["w"].shape == (2, 2)
    assert len(calls) == 2
