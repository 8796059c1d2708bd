"""Every bound of a request is checked before any work (issue 32, items 3, 4, 10, 17): the padded batch size, the
PRNG key, waypoint targets far beyond any path, and a ConstraintList built by its constructors rather than by
append. The property: any ConstraintList the type accepts gives a finite clip."""

import math
import time

import jax
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from t2mjax.core import buckets
from t2mjax.geometry import constraints
from t2mjax.geometry.constraints import JOINT_ROOT_XZ, ROOT_XZ, Constraint, ConstraintList
from t2mjax.runtime.engine import Engine

T = 64


@pytest.fixture(scope="module")
def engine(tiny_bundle):
    return Engine.load(tiny_bundle["bundle"])


def _walk():
    return constraints.parse_waypoints("0,0,0;63,1,1")


@pytest.mark.slow
@pytest.mark.parametrize("min_batch", [10 ** 6, buckets.MAX_BATCH + 1, 0, -1, 2.0, True, "8"])
def test_a_min_batch_out_of_bounds_is_refused_at_once(engine, min_batch):
    start, compiled = time.monotonic(), engine.compile_count
    with pytest.raises(ValueError, match=rf"min_batch: must be an integer in \[1, {buckets.MAX_BATCH}\]"):
        engine.generate(["walk"], [_walk()], T, jax.random.PRNGKey(0), min_batch=min_batch)
    assert time.monotonic() - start < 5.0  # refused, not allocated (10**6 rows hung for minutes)
    assert engine.compile_count == compiled


def test_more_captions_than_one_call_takes_are_refused(engine):
    count = buckets.MAX_BATCH + 1
    with pytest.raises(ValueError, match=rf"captions: {count} captions is more than the {buckets.MAX_BATCH}"):
        engine.generate(["walk"] * count, [_walk()] * count, T, jax.random.PRNGKey(0))


@pytest.mark.parametrize("key", ["seed 0", b"\x00" * 8, None, {"seed": 0}, 3.5])
def test_a_key_of_the_wrong_type_gets_the_named_message(engine, key):
    with pytest.raises(ValueError, match=r"key: expected one PRNG key \(jax.random.PRNGKey\(seed\)"):
        engine.generate(["walk"], [_walk()], T, key)
    with pytest.raises(ValueError, match=r"key\[1\]: expected one PRNG key"):
        engine.generate(["walk", "jog"], [_walk(), _walk()], T, [jax.random.PRNGKey(0), key])


@pytest.mark.parametrize("value", [(1e30, 0.0), (0.0, -1e30), (constraints.MAX_TARGET_M * 1.01, 0.0)])
def test_a_target_beyond_the_bound_is_refused(value):
    with pytest.raises(ValueError, match=r"constraints\[1\]: target .* is more than MAX_TARGET_M = 100000 m"):
        ConstraintList.empty().append(0, JOINT_ROOT_XZ, ROOT_XZ, (0, 0)).append(63, JOINT_ROOT_XZ, ROOT_XZ, value)
    with pytest.raises(ValueError, match=r"waypoints: .*MAX_TARGET_M"):
        constraints.parse_waypoints(f"0,0,0;63,{value[0]!r},{value[1]!r}")


@pytest.mark.slow
def test_the_farthest_accepted_target_gives_a_finite_clip_with_a_warning(engine):
    far = ConstraintList.empty().append(0, JOINT_ROOT_XZ, ROOT_XZ, (0, 0)).append(
        1, JOINT_ROOT_XZ, ROOT_XZ, (constraints.MAX_TARGET_M, -constraints.MAX_TARGET_M))
    clip = engine.generate(["walk"], [far], T, jax.random.PRNGKey(0))[0]
    assert np.isfinite(clip.features).all() and np.isfinite(clip.joints).all()
    assert any("beyond the" in note for note in clip.notes)


@pytest.mark.parametrize("make,message", [
    (lambda: ConstraintList((Constraint(5, JOINT_ROOT_XZ, ROOT_XZ, (math.nan, 0.0)),)), r"target must be finite"),
    (lambda: ConstraintList((Constraint(-1, JOINT_ROOT_XZ, ROOT_XZ, (0.0, 0.0)),)), r"frame -1 is negative"),
    (lambda: ConstraintList((Constraint(2.0, JOINT_ROOT_XZ, ROOT_XZ, (0.0, 0.0)),)), r"frame must be an integer"),
    (lambda: Constraint(3, "left_foot", ROOT_XZ, (0.0, 0.0)), r"unknown joint 'left_foot'"),
    (lambda: Constraint(3, JOINT_ROOT_XZ, ROOT_XZ, (0.0, 0.0, 1.0)), r"target must have shape \(2,\)"),
    (lambda: ConstraintList((Constraint(4, JOINT_ROOT_XZ, ROOT_XZ, (0.0, 0.0)),
                             Constraint(4, JOINT_ROOT_XZ, ROOT_XZ, (1.0, 0.0)))),
     r"constraints\[1\]: frame 4 already has target \[0.0, 0.0\] \(constraints\[0\]\)"),
    (lambda: ConstraintList((Constraint(4, JOINT_ROOT_XZ, ROOT_XZ, (0.0, 0.0)),) * 2),
     r"constraints\[1\]: repeats constraints\[0\]"),
    (lambda: ConstraintList(((4, JOINT_ROOT_XZ, ROOT_XZ, (0.0, 0.0)),)), r"constraints\[0\]: expected a Constraint"),
    (lambda: ConstraintList([Constraint(4, JOINT_ROOT_XZ, ROOT_XZ, (0.0, 0.0))]), r"items must be a tuple"),
])
def test_a_list_built_directly_gets_every_rule(make, message):
    with pytest.raises(ValueError, match=message):
        make()


# Targets from the whole float range (NaN, inf, 1e308, subnormals), frames around the clip's ends.
ROWS = st.lists(st.tuples(st.integers(-2, T + 2), st.floats(allow_nan=True, allow_infinity=True),
                          st.floats(allow_nan=True, allow_infinity=True) | st.floats(-200, 200)), max_size=6)


@pytest.mark.slow
@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(ROWS)
def test_any_list_the_type_accepts_gives_a_finite_clip(engine, rows):
    try:
        accepted = ConstraintList(tuple(Constraint(frame, JOINT_ROOT_XZ, ROOT_XZ, (x, z)) for frame, x, z in rows))
        accepted.validate(T)
    except ValueError as error:
        assert "constraint" in str(error), str(error)  # refused with a named rule
        return
    clip = engine.generate(["a person walks"], [accepted], T, jax.random.PRNGKey(len(rows)))[0]
    assert np.isfinite(clip.features).all() and np.isfinite(clip.joints).all()
    assert np.isfinite(clip.path).all()
