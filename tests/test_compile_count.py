"""No recompilation inside the buckets: after a warm-up that visits every frame bucket, 50 generations that vary
the caption, the waypoint count (1 to 16) and T (20 to 600) compile nothing.

Two independent counts: compilations seen through jax.monitoring (XLA backend compiles and loads from the test
run's persistent cache, of every jit and every eager op anywhere in the process; the warm-up checks that the
listener sees the engine's), and the engine's own signatures (its distinct jitted calls).
The tiny synthetic bundle keeps each compilation short; the test is about shapes, not sizes.
"""

import jax
import numpy as np
import pytest

from t2mjax.core import buckets
from t2mjax.geometry import constraints
from t2mjax.runtime.engine import Engine
from tests import compile_events
from tests.synthetic_assets import session_bundle

# Slow tier: a compile-count test.
pytestmark = pytest.mark.slow

GENERATIONS = 50
T_RANGE = (20, 600)
WAYPOINT_RANGE = (1, 16)


@pytest.fixture(scope="module")
def engine(tmp_path_factory):
    return Engine.load(session_bundle(tmp_path_factory)["bundle"])


@pytest.fixture(scope="module")
def events():
    with compile_events.listening(compile_events.CompileCount(active=False)) as counter:
        yield counter


def _waypoints(rng, T, count, reach):
    """`count` distinct frames in [0, T-1] (frame 0 first when drawn) with targets within `reach` metres."""
    frames = np.sort(rng.choice(T, size=min(count, T), replace=False))
    rows = [(int(f), float(x), float(z)) for f, (x, z) in zip(frames, rng.uniform(-reach, reach, size=(len(frames), 2)))]
    return constraints.from_waypoints(rows)


def _buckets(engine):
    return sorted({buckets.frame_bucket(T, engine.max_frames) for T in range(T_RANGE[0], T_RANGE[1] + 1)})


def test_fifty_generations_within_the_buckets_compile_nothing(engine, events):
    rng = np.random.default_rng(0)
    assert engine.max_frames >= T_RANGE[1] and engine.max_waypoints >= WAYPOINT_RANGE[1]
    buckets = _buckets(engine)
    # Warm-up: each frame bucket once, with waypoints far enough that the body runs out of travel, so the
    # follow-up (cap-and-reinfer) pass compiles too.
    for bucket in buckets:
        engine.generate(["warm-up caption"], [_waypoints(rng, bucket, WAYPOINT_RANGE[1], 200.0)], bucket,
                        jax.random.PRNGKey(0))
    warmed = engine.signatures
    assert {spec.frames for name, spec, _ in warmed if name == "first_pass"} == set(buckets)
    assert {spec.frames for name, spec, _ in warmed if name == "extend"} == set(buckets)
    # The listener is live: a function never seen before compiles once, and is counted. (Other test modules
    # may have compiled the engine's passes already in this process, so the warm-up itself proves nothing.)
    events.active = True
    jax.jit(lambda x: x * 3 + 1)(np.arange(7)).block_until_ready()
    events.active = False
    assert events.count >= 1, f"the listener counted {events.count} compilations of a new function"

    events.count, events.active = 0, True
    seen_T, seen_counts, extended = set(), set(), 0
    for index in range(GENERATIONS):
        T = int(rng.integers(T_RANGE[0], T_RANGE[1] + 1)) if index >= 2 else T_RANGE[index]
        count = int(rng.integers(WAYPOINT_RANGE[0], WAYPOINT_RANGE[1] + 1)) if index >= 2 else WAYPOINT_RANGE[index]
        caption = f"a person walks a path, take {index}"
        reach = float(rng.choice([0.5, 3.0, 200.0]))
        result = engine.generate([caption], [_waypoints(rng, T, count, reach)], T, jax.random.PRNGKey(index))[0]
        assert result.features.shape == (T, 369)
        seen_T.add(T)
        seen_counts.add(count)
        extended += result.follow_up_rounds > 0
    events.active = False

    assert min(seen_T) == T_RANGE[0] and max(seen_T) == T_RANGE[1] and len(seen_T) > 20
    assert min(seen_counts) == WAYPOINT_RANGE[0] and max(seen_counts) == WAYPOINT_RANGE[1]
    assert 0 < extended < GENERATIONS  # both paths ran: covered at once, and with follow-up rounds
    new = engine.signatures - warmed
    assert not new, f"new jitted signatures after warm-up: {sorted((n, s.frames, shapes) for n, s, shapes in new)}"
    assert events.count == 0, f"{events.count} XLA compilations during the {GENERATIONS} generations"
    assert engine.cache_misses >= GENERATIONS  # every caption was new, so CLIP really ran each time
