"""Engine.continue_clip (cap-and-reinfer online adaptation) on the tiny synthetic bundle: the kept frames, the
join at `frame` (root, body frame, heading), the body tokens it continues, waypoint hits against a fresh
generate, no recompilation across frame values, the follow-up rounds, and input errors."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from t2mjax.geometry import constraints
from t2mjax import controller, gpt
from t2mjax.runtime import pipeline
from t2mjax.runtime.engine import Engine
from tests.engine_helpers import make_standing

FRAMES = 200
CAPTION, NEW_CAPTION = "a person walks", "a person jogs"
# (frames after the join, dx, dz from the root at the join): the new path's waypoints
OFFSETS = [(50, 1.0, 1.5), (110, -0.5, 3.0), (170, 0.5, 4.5)]
NEW_FRAMES = 180  # frames after the join: one frame bucket (256) for every continuation here


@pytest.fixture(scope="module")
def engine(tiny_bundle):
    return Engine.load(tiny_bundle["bundle"])


@pytest.fixture(scope="module")
def clip(engine):
    waypoints = constraints.parse_waypoints("0,0,0;100,1.5,4;199,0,8")
    return engine.generate([CAPTION], [waypoints], FRAMES, jax.random.PRNGKey(0))[0]


def _new_waypoints(clip, frame, offsets=OFFSETS):
    root = clip.features[frame, [0, 2]].astype(np.float64)
    return constraints.from_waypoints([(frame + df, root[0] + dx, root[1] + dz) for df, dx, dz in offsets])


def _continue(engine, clip, frame, seed=1, offsets=OFFSETS):
    return engine.continue_clip(clip, frame, NEW_CAPTION, _new_waypoints(clip, frame, offsets), frame + NEW_FRAMES,
                                jax.random.PRNGKey(seed))


def _consumed(clip, frame):
    """Body tokens the clip had shown by `frame`: the one under body frame tau and all before it."""
    return int(math.ceil(float(clip.tau[frame]) / 4))  # 4 body frames per token


@pytest.mark.slow
def test_the_past_is_kept_and_the_join_starts_where_the_clip_stands(engine, clip):
    frame = 90
    joined = _continue(engine, clip, frame)
    assert joined.features.shape == (frame + NEW_FRAMES, 369) and joined.caption == NEW_CAPTION
    for name in ("features", "joints", "path", "head", "delta", "tau"):
        np.testing.assert_array_equal(getattr(joined, name)[:frame], getattr(clip, name)[:frame], err_msg=name)
    # root continuous: the controller restarts on the clip's root with its travel heading
    np.testing.assert_allclose(joined.features[frame, [0, 2]], clip.features[frame, [0, 2]], atol=1e-5, rtol=0)
    np.testing.assert_allclose(joined.path[frame], clip.features[frame, [0, 2]], atol=1e-5, rtol=0)
    assert joined.head[frame] == pytest.approx(float(clip.head[frame]), abs=1e-6)
    # the body goes on from the body frame the clip was showing, so the pose moves by about one frame's step
    assert joined.tau[frame] == pytest.approx(float(clip.tau[frame]), abs=1e-3)
    largest_step = np.abs(np.diff(clip.joints, axis=0)).max()
    assert np.abs(joined.joints[frame] - clip.joints[frame]).max() < largest_step
    np.testing.assert_allclose(joined.features[:joined.valid_len, [0, 2]], joined.path[:joined.valid_len], atol=1e-5,
                               rtol=0)
    # the clip's waypoints before the join, then the new ones, all in the clip's frame numbering
    new = np.array([(frame + df, *(clip.features[frame, [0, 2]] + [dx, dz])) for df, dx, dz in OFFSETS])
    np.testing.assert_allclose(joined.waypoints, np.concatenate([clip.waypoints[clip.waypoints[:, 0] < frame], new]),
                               atol=1e-5, rtol=0)

    again = _continue(engine, joined, frame + 120, seed=2)  # a continued clip continues again
    np.testing.assert_array_equal(again.features[:frame + 120], joined.features[:frame + 120])
    np.testing.assert_allclose(again.features[frame + 120, [0, 2]], joined.features[frame + 120, [0, 2]], atol=1e-5,
                               rtol=0)
    assert again.tau[frame + 120] == pytest.approx(float(joined.tau[frame + 120]), abs=1e-3)


@pytest.mark.slow
@pytest.mark.parametrize("frame", [120, 12])
def test_the_body_continues_the_tokens_it_had_consumed_under_the_new_caption(engine, clip, frame):
    # A caption feature far from the clip's: the random tiny GPT's logits then depend on it visibly.
    feature = 30.0 * np.random.default_rng(frame).normal(size=engine.configs["clip"].embed_dim).astype(np.float32)
    key = jax.random.PRNGKey(1)
    joined = engine.continue_clip(clip, frame, feature, _new_waypoints(clip, frame), frame + NEW_FRAMES, key)
    consumed = _consumed(clip, frame)
    window = pipeline.sampler_window(engine.configs["gpt"])
    first = engine.spec(256).first_tokens
    # The context: the `window` tokens ending at the last consumed one, or the clip's first `window` tokens
    # when fewer were consumed (frame 12); they are kept, and the new tokens follow them.
    end = max(consumed, window)
    assert (frame == 12) == (consumed < window)
    np.testing.assert_array_equal(joined.tokens[:end], clip.tokens[:end])
    expected = gpt.continue_sample(engine.bundle.variables("gpt"), engine.configs["gpt"], feature[None],
                                   jnp.asarray(clip.tokens[end - window:end][None]), window,
                                   jax.random.fold_in(jnp.asarray(key), 0), engine.spec(256).options(first, first))
    np.testing.assert_array_equal(joined.tokens[end:end + first], np.asarray(expected.ids[0]))
    # (The random tiny GPT's logits move by ~1e-3 with the caption, so its tokens cannot show which caption it
    # read; the controller's path can.) The path is controller.rollout from the clip's root and heading:
    rows, mask = _new_waypoints(clip, frame).to_arrays(frame + NEW_FRAMES, 3)
    rows[:, 0] -= frame
    start, heading = clip.features[frame, [0, 2]][None], clip.head[frame][None]
    path = {}
    for name, condition in (("new", feature[None]), ("old", engine.encode([CAPTION]))):
        out = controller.rollout(engine.bundle.variables("controller"), engine.configs["controller"], condition,
                                 rows[None], mask[None], NEW_FRAMES, start_B2=start, start_heading_B=heading)
        path[name] = np.asarray(out.P[0, :NEW_FRAMES])
    np.testing.assert_allclose(joined.path[frame:], path["new"], atol=1e-5, rtol=0)
    assert np.abs(path["new"] - path["old"]).max() > 1e-3


@pytest.mark.slow
def test_new_waypoints_are_hit_as_well_as_by_a_fresh_generate(engine, clip):
    for frame, seed in ((60, 3), (150, 4)):
        joined = _continue(engine, clip, frame, seed=seed)
        root = clip.features[frame, [0, 2]].astype(np.float64)
        fresh_rows = [(0, root[0], root[1])] + [(df, root[0] + dx, root[1] + dz) for df, dx, dz in OFFSETS]
        fresh = engine.generate([NEW_CAPTION], [constraints.from_waypoints(fresh_rows)], NEW_FRAMES,
                                jax.random.PRNGKey(seed))[0]
        targets = [root + [dx, dz] for _, dx, dz in OFFSETS]
        continued = [np.linalg.norm(joined.features[frame + df, [0, 2]] - t) for (df, _, _), t in zip(OFFSETS, targets)]
        generated = [np.linalg.norm(fresh.features[df, [0, 2]] - t) for (df, _, _), t in zip(OFFSETS, targets)]
        assert max(continued) <= max(generated) + 0.05, (frame, continued, generated)
        assert joined.valid_len == frame + NEW_FRAMES


@pytest.mark.slow  # counts compilations
def test_no_recompilation_across_frames_and_waypoint_counts(engine, clip):
    _continue(engine, clip, 100)
    before = engine.signatures
    cache = pipeline.continue_pass_jit._cache_size()
    for index, frame in enumerate((40, 75, 110, 163, 199)):
        offsets = [(10 + 10 * k, 0.1 * k, 0.2 * k) for k in range(1 + 3 * index)]  # 1 to 13 waypoints
        joined = engine.continue_clip(clip, frame, f"take {index}", _new_waypoints(clip, frame, offsets),
                                      frame + 130 + 20 * index, jax.random.PRNGKey(index))
        assert joined.features.shape == (frame + 130 + 20 * index, 369)
    assert engine.signatures == before
    assert pipeline.continue_pass_jit._cache_size() == cache
    assert {name for name, _, _ in before} >= {"first_pass", "continue_pass"}


@pytest.mark.slow
def test_a_standing_continuation_gets_the_follow_up_rounds(tiny_bundle, clip):
    # Std 0 on root x / z: the decoded body never leaves its spot, so its travel is only the time term.
    standing = Engine.load(tiny_bundle["bundle"])
    make_standing(standing)
    joined = _continue(standing, clip, 90)
    assert joined.follow_up_rounds == clip.follow_up_rounds + pipeline.FOLLOW_UP_ROUNDS
    assert 90 < joined.valid_len < 90 + NEW_FRAMES
    held = joined.features[joined.valid_len - 1]
    np.testing.assert_array_equal(joined.features[joined.valid_len:],
                                  np.broadcast_to(held, (90 + NEW_FRAMES - joined.valid_len, 369)))
    np.testing.assert_array_equal(joined.features[:90], clip.features[:90])


@pytest.mark.parametrize("change,message", [
    (dict(frame=200), r"frame: must be an integer in \[0, T_clip - 1\] = \[0, 199\]"),
    (dict(frame=-1), r"frame: must be an integer in \[0, T_clip - 1\]"),
    (dict(T=90), r"T: .* \[frame \+ 1, frame \+ max_frames\] = \[91, 690\], got 90"),
    (dict(T=691), r"T: .* = \[91, 690\], got 691"),
    (dict(waypoints="50,0,0;150,1,1"), r"constraints: waypoint frame 50 is at or before the continuation frame 90"),
    (dict(waypoints="90,0,0"), r"waypoints must be in \[frame \+ 1, T - 1\] = \[91, 269\]"),
    (dict(waypoints="300,0,0"), r"constraints\[0\]: frame 300 is outside \[0, T-1\] = \[0, 269\]"),
    (dict(caption=" "), r"caption: must not be empty"),
    (dict(clip="not a clip"), r"clip: expected a Clip"),
    (dict(key=3), r"key: expected one PRNG key"),
])
@pytest.mark.slow
def test_clear_errors(engine, clip, change, message):
    args = dict(clip=clip, frame=90, caption=NEW_CAPTION, waypoints="150,1,1", T=270, key=jax.random.PRNGKey(0))
    args.update(change)
    with pytest.raises(ValueError, match=message):
        engine.continue_clip(args["clip"], args["frame"], args["caption"],
                             constraints.parse_waypoints(args["waypoints"]), args["T"], args["key"])
