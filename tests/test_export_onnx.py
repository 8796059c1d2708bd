"""`t2mjax export --format onnx`: every graph run by onnxruntime equals its JAX function within 1e-4 on the
engine's own intermediates, the draw graph picks jax.random.categorical's tokens, and examples/onnx_generate.py
(onnxruntime and numpy only, in a fresh process without jax or t2mjax) writes the engine's clip within 1e-3,
follow-up rounds and the sliding window included. Tiny synthetic bundle, the 64-frame bucket."""

import json
import pathlib

import jax
import numpy as np
import onnxruntime
import pytest

from t2mjax.geometry import motion
from t2mjax.runtime import pipeline
from t2mjax.nn import sampling
from t2mjax.export import draw as draw_lib
from t2mjax.export import onnx_graphs
from t2mjax.export import request as request_lib
from tests.export_helpers import CAPTION, path, run_blocked, slowed_engine

# Slow tier: exports.
pytestmark = pytest.mark.slow

REPO = pathlib.Path(__file__).resolve().parents[1]
T, FRAMES, K = 60, 64, 16
LONG = "0,0,0;30,0.5,1.5;59,0,3"  # the slowed body needs both follow-up rounds for it


@pytest.fixture(scope="module")
def exported(tmp_path_factory, tiny_bundle):
    out = tmp_path_factory.mktemp("onnx")
    engine = slowed_engine(tiny_bundle["bundle"], 0.1)
    manifest = onnx_graphs.export_onnx(engine, out, frames=[FRAMES], waypoints=[K], log=lambda message: None)
    return engine, out, manifest, onnx_graphs.graphs(engine, [FRAMES], [K])


def _session(out, name):
    return onnxruntime.InferenceSession(str(out / f"{name}.onnx"), providers=["CPUExecutionProvider"])


def _check(exported, name, feeds):
    """The graph in onnxruntime against its JAX function on the same inputs; returns onnxruntime's outputs."""
    _, out, manifest, graphs = exported
    function, inputs, outputs = graphs[name]
    assert list(manifest["graphs"][name]["inputs"]) == [n for n, _ in inputs] == list(feeds)
    got = _session(out, name).run(outputs, feeds)
    want = jax.tree_util.tree_leaves(jax.jit(function)(*feeds.values()))
    assert len(got) == len(want) == len(outputs)
    for output, a, b in zip(outputs, got, want):
        np.testing.assert_allclose(a, np.asarray(b), atol=1e-4, rtol=0, err_msg=f"{name}: {output}")
    return dict(zip(outputs, got))


def test_each_graph_equals_jax_on_the_engines_intermediates(exported):
    engine, _, manifest, _ = exported
    spec = engine.spec(FRAMES)
    arrays, _ = request_lib.request_arrays(engine, CAPTION, path(LONG), T, jax.random.PRNGKey(2))
    request = pipeline.Request(**{field: arrays.get(field) for field in request_lib.REQUEST_FIELDS})
    passed = jax.tree_util.tree_map(np.asarray, pipeline.extend_jit(
        spec, engine.weights, request, pipeline.first_pass_jit(spec, engine.weights, request), np.array([True]),
        np.int32(1)))
    cond = arrays["caption"]
    paths = _check(exported, f"controller_T{FRAMES}_K{K}", {
        "caption": arrays.get("controller_caption", cond), "waypoints": arrays["waypoints"], "mask": arrays["mask"],
        "T": arrays["T"]})
    np.testing.assert_allclose(paths["P"], passed.P, atol=1e-4, rtol=0)  # the pass's own path
    started = _check(exported, "gpt_start", {"cond": cond})
    caches = {name.replace("cache_", "past_"): value for name, value in started.items() if name != "logits"}
    _check(exported, "gpt_step", {"token": passed.ids[:, 0], "position": np.asarray(1, np.int32), **caches})
    window = manifest["buckets"][str(FRAMES)]["window"]
    _check(exported, f"gpt_context_{window}", {"cond": cond, "context": passed.ids[:, :window]})
    lengths = passed.lengths.astype(np.int32)
    for N in sorted({spec.first_tokens, spec.max_tokens}):
        ids = passed.ids[:, :N]
        decoded = _check(exported, f"decode_T{FRAMES}_N{N}", {"ids": ids, "lengths": np.minimum(lengths, N)})
        placed = _check(exported, f"recompose_T{FRAMES}_F{4 * N}", {
            "body": decoded["body"], "frames": decoded["frames"], "P": passed.P, "head": passed.head,
            "delta": passed.delta, "T": arrays["T"]})
    # The pass's own clip, through the chain of graphs: positions within 1e-4; a velocity is fps x the difference
    # of two frames' positions, so it may differ by up to 2 x fps x 1e-4.
    velocity = np.arange(motion.NUM_FEATURES)[motion.VELOCITIES]
    others = np.setdiff1d(np.arange(motion.NUM_FEATURES), velocity)
    np.testing.assert_allclose(placed["features"][..., others], passed.features[..., others], atol=1e-4, rtol=0)
    np.testing.assert_allclose(placed["features"][..., velocity], passed.features[..., velocity],
                               atol=2 * spec.fps * 1e-4, rtol=0)


def test_the_draw_graph_draws_jax_categoricals_tokens(exported):
    engine, out, _, _ = exported
    session = _session(out, "draw")
    vocabulary = session.get_inputs()[0].shape[-1]
    options = engine.spec(FRAMES).options(16, 16)
    rng = np.random.default_rng(0)
    for trial in range(60):
        logits = (3.0 * rng.standard_normal((1, vocabulary))).astype(np.float32)
        keys = rng.integers(0, 2 ** 32, (1, 2), dtype=np.uint64).astype(np.uint32)
        round_index, num_tokens = trial % 3, trial % 20
        round_keys = sampling.fold_rows(sampling.fold_rows(sampling.row_keys(keys, 1), round_index), num_tokens)
        want = sampling.choose_tokens(logits, round_keys, options, num_tokens, engine.configs["gpt"].end_id)
        got = session.run(["token"], {"logits": logits, "keys": keys, "round": np.asarray(round_index, np.int32),
                                      "num_tokens": np.asarray(num_tokens, np.int32),
                                      "min_tokens": np.asarray(16, np.int32)})[0]
        np.testing.assert_array_equal(got, np.asarray(want), err_msg=f"trial {trial}")
    key = jax.random.key_data(jax.random.PRNGKey(7))  # the noise itself, bit for bit
    np.testing.assert_array_equal(np.asarray(draw_lib.gumbel(key, 50)),
                                  np.asarray(jax.random.gumbel(jax.random.wrap_key_data(key), (50,))))


def test_the_onnxruntime_example_writes_the_engines_clip(exported, tmp_path):
    engine, out, _, _ = exported
    cases = {"short": ("0,0,0;59,0,0.2", 1), "long": (LONG, 5)}
    for name, (text, seed) in cases.items():
        arrays, frames = request_lib.request_arrays(engine, CAPTION, path(text), T, jax.random.PRNGKey(seed))
        request_lib.save_request(tmp_path / f"{name}.npz", arrays, frames)
        files = [out, tmp_path / f"{name}.npz", tmp_path / f"{name}-out.npz"]
        run_blocked(REPO / "examples" / "onnx_generate.py", files, ("t2mjax", "jax", "flax"), REPO)
        # The exported graphs end at the recompose: the engine's clip before the cleanup.
        clip = engine.generate([CAPTION], [path(text)], T, jax.random.PRNGKey(seed), cleanup=False)[0]
        assert clip.follow_up_rounds == (2 if name == "long" else 0), name
        with np.load(tmp_path / f"{name}-out.npz") as written:
            np.testing.assert_array_equal(written["tokens"], clip.tokens)
            assert int(written["follow_up_rounds"]) == clip.follow_up_rounds
            assert int(written["valid_len"]) == clip.valid_len
            np.testing.assert_allclose(written["features"], clip.features, atol=1e-3, rtol=0)
            np.testing.assert_allclose(written["joints"], clip.joints, atol=1e-3, rtol=0)
    # The long case's follow-up rounds start from a context and outgrow the block: the window graph is used.
    manifest = json.loads((out / "manifest.json").read_text())
    bucket = manifest["buckets"][str(FRAMES)]
    assert bucket["keep"] + -(-T // 4) > manifest["max_context"]
