"""The exporters' host-side parts without an export: the request file, the ONNX graph table and its draw graph,
and the demo's entry point refusing a missing bundle before it starts a server."""

import jax
import numpy as np
import pytest

import t2mjax.demo
from t2mjax.export import draw, onnx_graphs, request
from t2mjax.geometry import constraints
from t2mjax.runtime.engine import Engine


@pytest.fixture(scope="module")
def engine(tiny_bundle):
    return Engine.load(tiny_bundle["bundle"])


def test_a_request_file_holds_one_padded_row(engine, tmp_path):
    path = constraints.parse_waypoints("0,0,0;30,0.5,1")
    arrays, frames = request.request_arrays(engine, "a person walks", path, 40, jax.random.PRNGKey(1))
    assert set(arrays) <= set(request.REQUEST_FIELDS) and {"caption", "waypoints", "mask", "T", "keys"} <= set(arrays)
    assert int(arrays["mask"].sum()) == 2 and int(arrays["T"][0]) == 40 and frames >= 40
    wider, _ = request.request_arrays(engine, "a person walks", path, 40, jax.random.PRNGKey(1),
                                      waypoints=arrays["waypoints"].shape[1] + 3)
    assert wider["waypoints"].shape[1] == arrays["waypoints"].shape[1] + 3
    np.testing.assert_array_equal(wider["mask"][:, :arrays["mask"].shape[1]], arrays["mask"])
    with pytest.raises(ValueError, match="waypoints: the bucket 1 holds fewer than the request's 2 waypoints"):
        request.request_arrays(engine, "a person walks", path, 40, jax.random.PRNGKey(1), waypoints=1)
    request.save_request(tmp_path / "request.npz", arrays, frames)
    with np.load(tmp_path / "request.npz") as saved:
        assert int(saved["frames"]) == frames and np.array_equal(saved["keys"], arrays["keys"])


def test_the_graph_table_and_its_draw(engine):
    table = onnx_graphs.graphs(engine, frames=[64], waypoints=[16])
    assert {"gpt_start", "gpt_step", "draw", "controller_T64_K16"} <= set(table)
    assert any(name.startswith("decode_T64_N") for name in table) and any(name.startswith("recompose_T64_F")
                                                                           for name in table)
    function, inputs, outputs = table["draw"]
    assert [name for name, _ in inputs] == ["logits", "keys", "round", "num_tokens", "min_tokens"] and outputs == ["token"]
    vocabulary = inputs[0][1].shape[-1]
    logits = np.random.default_rng(0).standard_normal((1, vocabulary)).astype(np.float32)
    keys = np.array([[3, 4]], np.uint32)
    options = engine.spec(64).options(1, 1)
    np.testing.assert_array_equal(function(logits, keys, 1, 2, 0),
                                  draw.draw(logits, keys, 1, 2, 0, options, engine.configs["gpt"].end_id))


def test_the_demo_refuses_a_missing_bundle_before_serving(tmp_path):
    with pytest.raises(FileNotFoundError, match="bundle: no directory at"):
        t2mjax.demo.serve(bundle_dir=tmp_path / "absent", port=0)
