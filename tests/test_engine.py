"""The Engine on the tiny synthetic bundle: buckets and compilation, the caption cache, the body-length rule,
multi-device sharding (4 forced host devices in a subprocess), feats369 / free369, and input errors."""

import json
import os
import shutil
import subprocess
import sys

import jax
import numpy as np
import pytest

from convert.build_bundle import build_bundle
from t2mjax.core import buckets
from t2mjax.geometry import constraints, motion
from t2mjax.runtime import pipeline
from t2mjax import warp
from t2mjax.runtime.engine import Engine
from tests.conftest import REPO
from tests.engine_helpers import make_standing

# One batch used by the compile test and the multi-device test (4 rows: one per forced device).
CAPTIONS = ["a person walks forward", "a person jogs", "someone walks in a circle", "a person walks forward"]
WAYPOINT_TEXT = ["0,0,0;100,1.5,4;199,0,8", "0,0,0;80,2,2", "50,1,1;120,0,3;150,-1,1", "0,0,0"]
LENGTHS = [200, 160, 200, 256]
SEED = 3


@pytest.fixture(scope="module")
def engine(tiny_bundle):
    return Engine.load(tiny_bundle["bundle"])


@pytest.fixture(scope="module")
def batch_result(engine):
    lists = [constraints.parse_waypoints(text) for text in WAYPOINT_TEXT]
    return engine.generate(CAPTIONS, lists, LENGTHS, jax.random.PRNGKey(SEED))


def _check_body_length_rule(clips, lengths):
    for result, length in zip(clips, lengths):
        if result.follow_up_rounds < pipeline.FOLLOW_UP_ROUNDS:  # it stopped early, so it was covered
            assert result.valid_len == length


def test_buckets():
    assert [buckets.frame_bucket(t, 600) for t in (1, 20, 64, 65, 200, 256, 257, 600)] == [64, 64, 64, 128, 256,
                                                                                             256, 400, 600]
    assert buckets.frame_bucket(100, 100) == 100 and buckets.frame_bucket(70, 100) == 100
    assert [buckets.waypoint_bucket(k, 300) for k in (1, 16, 17, 300)] == [16, 16, 64, 300]
    assert [buckets.batch_bucket(b, 1) for b in (1, 2, 3, 5)] == [1, 2, 4, 8]
    assert [buckets.batch_bucket(b, 4) for b in (1, 3, 4, 5)] == [4, 4, 4, 8]


@pytest.mark.slow
def test_batch_shapes_and_root_on_path(batch_result):
    for result, length in zip(batch_result, LENGTHS):
        assert result.features.shape == (length, motion.NUM_FEATURES)
        assert np.isfinite(result.features).all()
        np.testing.assert_allclose(result.features[:result.valid_len, [0, 2]], result.path[:result.valid_len],
                                   atol=1e-5, rtol=0)
    _check_body_length_rule(batch_result, LENGTHS)


@pytest.mark.slow  # counts compilations
def test_no_recompilation_within_a_bucket_and_caption_cache(engine, batch_result):
    before = engine.signatures
    jit_cache = pipeline.first_pass_jit._cache_size()
    misses = engine.cache_misses
    # No other test of this module encodes these captions (but the two from batch_result), so the cache counts
    # below hold whatever order the module's tests run in.
    variations = [
        (["a person crawls", "amble", "a person walks forward", "x y z"], ["0,0,0", "0,0,0;10,1,1;20,2,2;30,3,3",
                                                                          "5,0,0;6,0,1", "0,1,1;255,0,0"], 256),
        (["someone runs", "a person jogs", "two", "three"], ["0,0,0;129,3,3"] * 4, [130, 140, 150, 160]),
        (["a", "b", "c", "d"], ["0,0,0;1,0,0.1;2,0,0.2;3,0,0.3;4,0,0.4;5,0,0.5;6,0,0.6;7,0,0.7;8,0,0.8;9,0,0.9;"
                                "10,0,1;11,0,1.1;12,0,1.2;13,0,1.3;14,0,1.4;15,0,1.5", "0,0,0", "1,1,1", "2,2,2"], 129),
    ]
    for index, (captions, texts, lengths) in enumerate(variations):
        clips = engine.generate(captions, [constraints.parse_waypoints(t) for t in texts], lengths,
                                jax.random.PRNGKey(index))
        _check_body_length_rule(clips, lengths if isinstance(lengths, list) else [lengths] * 4)
    # Calls that only vary captions, waypoint counts (1-16) and T (129-256) add no compilation (an extend pass
    # may be compiled the first time a body runs short).
    new = engine.signatures - before
    assert all(name == "extend" for name, _, _ in new) and len(new) <= 1, [name for name, _, _ in new]
    assert pipeline.first_pass_jit._cache_size() == jit_cache
    # "a person walks forward" and "a person jogs" were encoded by the first batch: cache hits.
    hits = engine.cache_hits
    features = engine.encode(["a person jogs", "a person walks forward"])
    assert engine.cache_hits == hits + 2 and engine.cache_misses == misses + 10
    np.testing.assert_array_equal(features[1], engine.encode(["a person walks forward"])[0])


@pytest.mark.slow  # a subprocess
def test_four_devices_give_the_same_result_as_one(tiny_bundle, batch_result, tmp_path):
    out = tmp_path / "four.npz"
    script = (
        "import json, sys, jax, numpy as np\n"
        "from t2mjax.geometry import constraints\n"
        "from t2mjax.runtime.engine import Engine\n"
        "assert len(jax.devices()) == 4, jax.devices()\n"
        "args = json.loads(sys.argv[1])\n"
        "engine = Engine.load(args['bundle'])\n"
        "assert engine.sharding.count == 4\n"
        "clips = engine.generate(args['captions'], [constraints.parse_waypoints(t) for t in args['waypoints']],\n"
        "                        args['lengths'], jax.random.PRNGKey(args['seed']))\n"
        "np.savez(args['out'], **{f'{name}{i}': getattr(c, name) for i, c in enumerate(clips)\n"
        "                         for name in ('features', 'tokens', 'valid_len')})\n"
    )
    args = dict(bundle=tiny_bundle["bundle"], captions=CAPTIONS, waypoints=WAYPOINT_TEXT, lengths=LENGTHS, seed=SEED,
                out=str(out))
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=4", JAX_PLATFORMS="cpu",
               PYTHONPATH=str(REPO))
    result = subprocess.run([sys.executable, "-c", script, json.dumps(args)], cwd=REPO, env=env,
                            capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stderr[-3000:]
    four = np.load(out)
    for index, one in enumerate(batch_result):
        np.testing.assert_array_equal(four[f"tokens{index}"], one.tokens)
        assert int(four[f"valid_len{index}"]) == one.valid_len
        np.testing.assert_allclose(four[f"features{index}"], one.features, atol=1e-4, rtol=1e-5)


@pytest.mark.slow
def test_a_standing_body_gets_every_follow_up_round(tiny_bundle):
    # Std 0 on root x / z: the decoded body never leaves its spot, so its travel is only the A-warp's time term.
    engine = Engine.load(tiny_bundle["bundle"])
    make_standing(engine)
    waypoints = constraints.parse_waypoints("0,0,0;100,1.5,4;199,0,8")
    result = engine.generate(["a person walks"], [waypoints], 200, jax.random.PRNGKey(0))[0]
    spec = engine.spec(256)
    assert result.follow_up_rounds == pipeline.FOLLOW_UP_ROUNDS
    # Each round adds ceil(T / 4) = 50 tokens (the row's own need), inside the bucket's buffer of 3 x 64.
    body_tokens = 50 * (1 + pipeline.FOLLOW_UP_ROUNDS)
    assert len(result.tokens) == body_tokens <= spec.max_tokens
    # The body's "travel" is EPS_TIME per frame over its 4 * 150 frames: only the path's first frames fit.
    body_end = warp.EPS_TIME * (4 * body_tokens - 1)
    steps = np.linalg.norm(np.diff(result.path.astype(np.float64), axis=0), axis=1)
    s_ctrl = np.concatenate([[0.0], np.cumsum(steps)]) + warp.EPS_TIME * np.arange(200)
    assert result.valid_len == int(np.sum(s_ctrl <= body_end + 1e-6)) < 200
    held = result.features[result.valid_len - 1]
    np.testing.assert_array_equal(result.features[result.valid_len:], np.broadcast_to(held, (200 - result.valid_len, 369)))


@pytest.mark.slow
def test_feats369_takes_a_feature_and_free369_has_its_own_root(engine):
    waypoints = constraints.parse_waypoints("0,0,0;100,1.5,4;199,0,8")
    key = jax.random.PRNGKey(0)
    by_caption = engine.generate(["a person walks"], [waypoints], 200, key)[0]
    features, valid = engine.feats369(engine.encode(["a person walks"])[0], waypoints, 200, key)
    assert features.shape == (200, motion.NUM_FEATURES) and features.dtype == np.float32
    np.testing.assert_array_equal(features, by_caption.features)
    assert valid == by_caption.valid_len

    free, frames = engine.free369("a person walks", key)
    assert free.shape == (frames, motion.NUM_FEATURES) and frames % 4 == 0
    assert 4 <= frames <= 4 * engine.free_spec().max_tokens
    assert np.isfinite(free).all()
    again, _ = engine.free369("a person walks", key)
    np.testing.assert_array_equal(free, again)
    # its own root, not a controller path: the free body does not start at the origin the path starts at
    shown = min(frames, 200)
    assert not np.allclose(free[:shown, [0, 2]], features[:shown, [0, 2]])


@pytest.mark.parametrize("call,message", [
    (lambda e, w: e.generate([""], [w], 200, jax.random.PRNGKey(0)), r"captions\[0\]: must not be empty"),
    (lambda e, w: e.generate(["  "], [w], 200, jax.random.PRNGKey(0)), r"captions\[0\]: must not be empty"),
    (lambda e, w: e.generate(["walk"], [w], 0, jax.random.PRNGKey(0)), r"T: must be an integer in \[1, max_frames\] = \[1, 600\], got 0"),
    (lambda e, w: e.generate(["walk"], [w], 601, jax.random.PRNGKey(0)), r"T: must be an integer in \[1, max_frames\] = \[1, 600\], got 601"),
    (lambda e, w: e.generate(["walk"], [w], 150, jax.random.PRNGKey(0)),
     r"constraint_lists\[0\]: constraints\[2\]: frame 199 is outside \[0, T-1\] = \[0, 149\]"),
    (lambda e, w: e.generate(["walk"], [[(0, 0, 0)]], 200, jax.random.PRNGKey(0)),
     r"constraint_lists\[0\]: expected a ConstraintList, got list"),
    (lambda e, w: e.generate(["walk"], [constraints.from_waypoints([(f, 0.0, 0.01 * f) for f in range(301)])], 400,
                             jax.random.PRNGKey(0)), r"constraint_lists\[0\]: 301 waypoints is more than max_waypoints = 300"),
    (lambda e, w: e.generate(["walk", "jog"], [w], 200, jax.random.PRNGKey(0)), r"constraint_lists: got 1 lists for 2 captions"),
    (lambda e, w: e.generate("walk", [w], 200, jax.random.PRNGKey(0)), r"captions: expected a list"),
    (lambda e, w: e.generate(["walk"], [w], 200, 0), r"key: expected one PRNG key"),
    (lambda e, w: e.feats369(np.zeros(7), w, 200, jax.random.PRNGKey(0)), r"captions\[0\]: a caption feature must be 32"),
    (lambda e, w: e.free369("", jax.random.PRNGKey(0)), r"caption: must be a non-empty string"),
    (lambda e, w: e.encode([""]), r"captions\[0\]: must not be empty"),
])
def test_clear_errors(engine, call, message):
    with pytest.raises(ValueError, match=message):
        call(engine, constraints.parse_waypoints("0,0,0;100,1.5,4;199,0,8"))


def test_missing_bundle_and_missing_stats(tiny_bundle, tmp_path):
    with pytest.raises(FileNotFoundError, match="bundle: no directory at"):
        Engine.load(str(tmp_path / "nowhere"))
    assets = tmp_path / "assets"
    shutil.copytree(tiny_bundle["assets"], assets)
    os.remove(assets / "bones_stats" / "ConstFill.npy")
    with pytest.raises(FileNotFoundError, match=r"lacks \['bones_stats/ConstFill.npy'\]"):
        build_bundle(str(assets), tiny_bundle["clip"], str(tmp_path / "b"), verify_md5=False, log=lambda *_: None)
