"""Engine.stream: the receptive field it waits for, equality with generate (follow-up rounds included), chunk
order, and no compilation between chunks. Tiny synthetic bundle (random weights)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from t2mjax.geometry import constraints, motion
from t2mjax.nn import decoder_reach
from t2mjax import vq
from t2mjax.runtime.engine import Engine
from t2mjax.runtime.streaming import StreamChunk, StreamPath
from t2mjax.testing.synthetic import build_synthetic_bundle
from tests.compile_events import counting_compiles

CAPTION = "a person walks forward"
WAYPOINTS = "0,0,0;100,1.5,4;199,0,8"
# Positions, rotations, heights, contacts: 1e-5. Velocities are fps x a frame-to-frame joint difference, so 1e-5 m
# of agreement there is fps x 1e-5 m/s (float32 ulps of the warp's tau, as the stream's passes are compiled apart
# from generate's, move them by up to ~5e-5 m/s).
ATOL = 1e-5


@pytest.fixture(scope="module")
def engine(tmp_path_factory):
    directory = tmp_path_factory.mktemp("stream") / "bundle"
    build_synthetic_bundle(directory, size="tiny")
    return Engine.load(directory)


def _root_speed_scaled(engine, scale):
    """The engine with the body's root x / z spread scaled: < 1 slows the body, so follow-up rounds come."""
    active = list(engine.active_dims)
    std = np.asarray(engine.weights.std).copy()
    std[[active.index(0), active.index(2)]] *= scale
    engine.weights = engine.weights.replace(std=engine.sharding.replicate(jnp.asarray(std)))


def _streamed(engine, T, key, chunk, waypoints=WAYPOINTS):
    path = constraints.parse_waypoints(waypoints)
    items = list(engine.stream(CAPTION, path, T, key, chunk=chunk))
    return items, engine.generate([CAPTION], [path], T, key, cleanup=False)[0]  # the stream has no cleanup


def _assert_equal_to_generate(items, clip, T, chunk):
    assert isinstance(items[0], StreamPath)
    np.testing.assert_array_equal(items[0].P, clip.path)
    np.testing.assert_array_equal(items[0].head, clip.head)
    chunks = items[1:]
    assert all(isinstance(c, StreamChunk) for c in chunks)
    assert [c.start for c in chunks] == list(range(0, T, chunk))
    assert [len(c.features) for c in chunks[:-1]] == [chunk] * (len(chunks) - 1)
    assert [c.last for c in chunks] == [False] * (len(chunks) - 1) + [True]
    features = np.concatenate([c.features for c in chunks])
    joints = np.concatenate([c.joints for c in chunks])
    assert features.shape == (T, motion.NUM_FEATURES)
    velocities = np.zeros(motion.NUM_FEATURES, bool)
    velocities[motion.VELOCITIES] = True
    np.testing.assert_allclose(features[:, ~velocities], clip.features[:, ~velocities], atol=ATOL, rtol=0)
    fps = 30.0
    np.testing.assert_allclose(features[:, velocities], clip.features[:, velocities], atol=fps * ATOL, rtol=0)
    np.testing.assert_allclose(joints, clip.joints, atol=ATOL, rtol=0)
    streamed = chunks[-1].clip
    np.testing.assert_array_equal(streamed.tokens, clip.tokens)
    assert (streamed.valid_len, streamed.follow_up_rounds) == (clip.valid_len, clip.follow_up_rounds)
    np.testing.assert_allclose(streamed.tau, clip.tau, atol=1e-4, rtol=0)
    np.testing.assert_array_equal(streamed.features, features)
    return chunks


@pytest.mark.slow
def test_the_receptive_field_is_where_a_changed_token_reaches(engine):
    # An independent check of decoder_reach against the decoder itself: change one token, see which frames move;
    # cut the clip short, see which frames first differ from the whole decode. The released sizes at a small width.
    for cfg in (engine.configs["vq"], vq.VQConfig(input_width=310, nb_code=64, code_dim=8, width=8)):
        variables = vq.init(jax.random.key(0), cfg)
        variables["vq_stats"] = {"codebook": 4.0 * jax.random.normal(jax.random.key(1), (cfg.nb_code, cfg.code_dim))}
        decode = jax.jit(lambda ids, n, cfg=cfg, v=variables: vq.decode_padded(v, cfg, ids, n))
        tokens = 64
        ids = np.random.default_rng(0).integers(0, cfg.nb_code, (1, tokens)).astype(np.int32)
        whole = np.asarray(decode(ids, jnp.array([tokens])))[0]
        first_F, last_F = decoder_reach.token_span(cfg, 4 * tokens)
        changed = ids.copy()
        changed[0, 30] = (changed[0, 30] + 1) % cfg.nb_code
        moved_F = np.abs(np.asarray(decode(changed, jnp.array([tokens])))[0] - whole).max(-1) > 0
        np.testing.assert_array_equal(moved_F, (first_F <= 30) & (last_F >= 30))
        cut_F = np.abs(np.asarray(decode(ids, jnp.array([40])))[0] - whole).max(-1) > 0
        final = decoder_reach.final_frames(last_F, 40)
        assert not cut_F[:final].any() and cut_F[final:final + 4].any()
    # Released decoder (depth 3, dilations 9, 3, 1, two x2 upsamplings): at the last frame of a token, 1 token
    # (model_0) + 13 (the token-rate blocks) + (1 + 13) / 2 at half rate + 3 frames / 4 at the frame rate; 21.75,
    # so 22 tokens on each side.
    assert decoder_reach.reach(vq.VQConfig(input_width=310)) == (22, 22)


@pytest.mark.slow
@pytest.mark.parametrize("T, chunk, seed", [(200, 30, 3), (150, 7, 1), (256, 45, 2)])  # one frame bucket: one compile
def test_streamed_frames_equal_generate(engine, T, chunk, seed):
    items, clip = _streamed(engine, T, jax.random.PRNGKey(seed), chunk, f"0,0,0;100,1.5,4;{T - 1},0,8")
    chunks = _assert_equal_to_generate(items, clip, T, chunk)
    assert chunks[0].tokens < len(clip.tokens)  # the first chunk came before the body was sampled


@pytest.mark.slow
@pytest.mark.parametrize("scale", [0.1, 0.0])
def test_streamed_frames_equal_generate_through_follow_up_rounds(engine, scale):
    std = engine.weights.std
    try:
        _root_speed_scaled(engine, scale)
        items, clip = _streamed(engine, 200, jax.random.PRNGKey(3), 30)
    finally:
        engine.weights = engine.weights.replace(std=std)
    assert clip.follow_up_rounds == 2
    chunks = _assert_equal_to_generate(items, clip, 200, 30)
    if scale > 0:  # a body that moves: frames come out during the first rounds, before the last one's tokens
        assert chunks[0].round == 0 and chunks[0].tokens < len(clip.tokens)


@pytest.mark.slow  # counts compilations
def test_no_compilation_between_chunks(engine):
    # Count XLA compilations while the chunks of a stream come out: a new frame bucket (128) with follow-up
    # rounds, so every piece compiles for the first time in this stream, before its first chunk or never.
    std = engine.weights.std
    try:
        with counting_compiles() as compiles:
            _root_speed_scaled(engine, 0.1)
            stream = engine.stream(CAPTION, constraints.parse_waypoints("0,0,0;119,1,3"), 120, jax.random.PRNGKey(5),
                                   chunk=20)
            next(stream), next(stream)
            before = compiles.count
            rest = list(stream)
            assert rest[-1].clip.follow_up_rounds >= 1
            assert compiles.count == before
    finally:
        engine.weights = engine.weights.replace(std=std)


@pytest.mark.slow
@pytest.mark.parametrize("chunk", [0, -3, 2.5, True])
def test_a_bad_chunk_is_named(engine, chunk):
    with pytest.raises(ValueError, match="chunk"):
        engine.stream(CAPTION, constraints.parse_waypoints(WAYPOINTS), 200, jax.random.PRNGKey(0), chunk=chunk)


@pytest.mark.slow
def test_a_bad_request_fails_at_the_call(engine):
    with pytest.raises(ValueError, match="T"):
        engine.stream(CAPTION, constraints.parse_waypoints(WAYPOINTS), 0, jax.random.PRNGKey(0))
