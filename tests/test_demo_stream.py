"""The demo's --stream mode: DemoEngine.stream's items in order, and a streamed generate showing the same clip as
a plain one (tiny synthetic bundle on a live viser server on 127.0.0.1)."""

import os

import numpy as np
import pytest

from t2mjax.demo import session, synthetic

SEED = 3


@pytest.fixture(scope="module")
def app(tmp_path_factory, tiny_bundle):
    from t2mjax.demo import server

    cache = os.environ.get(synthetic.CACHE_ENV)
    if not cache:
        cache = tmp_path_factory.mktemp("t2mjax-cache")
        os.symlink(tiny_bundle["bundle"], cache / synthetic.BUNDLE_NAME)
    demo = server.start(None, host="127.0.0.1", port=0, export_dir=tmp_path_factory.mktemp("exports"),
                        verbose=False, cache=cache, stream=True)
    try:
        # Checked here, before any test flips it: the tests run in any order.
        assert demo.stream_toggle.value is True, "server.start(stream=True) must tick the stream box"
        yield demo
    finally:
        server.stop(demo)


def _generate(app, stream, frames):
    app.stream_toggle.value = stream
    app.frames_slider.value = frames
    app.seed_input.value = SEED
    return app.generate()


@pytest.mark.slow
def test_stream_items_come_path_first_then_growing_frames_then_the_clip(app):
    rows = np.array([[0, 0.0, 0.0], [60, 0.5, 2.0], [119, 0.0, 4.0]])
    items = list(app.engine.stream("a person walks forward", rows, 120, SEED, chunk=30))
    kinds = [kind for kind, _ in items]
    assert kinds[0] == "path" and kinds[-1] == "clip" and set(kinds[1:-1]) == {"joints"} and len(kinds) >= 4
    counts = [len(value) for kind, value in items if kind == "joints"]
    assert counts == sorted(counts) and counts[-1] == 120
    clip = items[-1][1]
    plain = app.engine.generate("a person walks forward", rows, 120, SEED)
    np.testing.assert_allclose(items[0][1], plain.path, atol=1e-6, rtol=0)
    np.testing.assert_allclose(items[-2][1], plain.joints, atol=1e-5, rtol=0)
    np.testing.assert_allclose(clip.joints, plain.joints, atol=1e-5, rtol=0)
    # Velocities are fps x a frame difference: 1e-5 m of agreement is 3e-4 m/s (tests/test_streaming.py).
    np.testing.assert_allclose(clip.features, plain.features, atol=30 * 1e-5, rtol=0)


@pytest.mark.slow
def test_streamed_generate_shows_the_plain_generate_clip(app):
    frames = 120  # the first test's frame bucket: nothing new to compile
    app.frames_slider.value = frames
    app.load_preset("multi")
    streamed = _generate(app, True, frames)
    assert app.streamed == 0 and app.clip is streamed and streamed.path_kind == session.PATH_CONTROLLER
    assert "streamed" in app.status.content
    plain = _generate(app, False, frames)
    assert streamed.num_frames == plain.num_frames == frames
    np.testing.assert_allclose(streamed.joints, plain.joints, atol=1e-5, rtol=0)
    np.testing.assert_allclose(streamed.path, plain.path, atol=1e-6, rtol=0)
    assert streamed.valid_len == plain.valid_len


def test_the_stream_refuses_the_cleanup(app):
    app.engine.cleanup = True
    try:
        with pytest.raises(ValueError, match="foot cleanup cannot be streamed"):
            next(app.engine.stream("a person walks forward", np.array([[0, 0.0, 0.0], [119, 0.0, 4.0]]), 120, SEED))
    finally:
        app.engine.cleanup = False
