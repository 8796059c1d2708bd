"""Property-based tests of the parsers at the edges: any input parses to the same value twice or raises the
documented ValueError, never anything else."""

import json

from hypothesis import given, settings
from hypothesis import strategies as st
import pytest

from t2mjax import cli
from t2mjax.geometry import constraints

SETTINGS = settings(max_examples=300, deadline=None)
JSON = st.recursive(st.none() | st.booleans() | st.integers() | st.floats(allow_nan=True) | st.text(max_size=8),
                    lambda children: st.lists(children, max_size=4) | st.dictionaries(st.text(max_size=6), children,
                                                                                       max_size=4), max_leaves=12)
NUMBER_TEXT = st.one_of(st.integers(-10**6, 10**6).map(str), st.floats(allow_nan=True).map(repr),
                        st.sampled_from(["", " ", "1e400", "-0", "+3", "0x10", "nan", "inf", "1_000", "٣"]))


def _same_or_error(parse, value, field):
    try:
        first = parse(value)
    except ValueError as error:
        assert field in str(error), str(error)
        return None
    assert parse(value) == first
    return first


@pytest.mark.slow
@SETTINGS
@given(st.text(max_size=40))
def test_waypoint_text_parses_or_names_the_rule(text):
    _same_or_error(constraints.parse_waypoints, text, "waypoints")


@pytest.mark.slow
@SETTINGS
@given(st.lists(st.tuples(NUMBER_TEXT, NUMBER_TEXT, NUMBER_TEXT), max_size=5))
def test_waypoint_triples_round_trip(rows):
    text = ";".join(",".join(row) for row in rows)
    parsed = _same_or_error(constraints.parse_waypoints, text, "waypoints")
    if parsed is not None:  # what parsed prints back to the same list
        again = constraints.parse_waypoints(";".join(f"{c.frame},{c.value[0]!r},{c.value[1]!r}" for c in parsed))
        assert again == parsed


@pytest.mark.slow
@SETTINGS
@given(JSON)
def test_constraint_json_parses_or_names_the_rule(data):
    parsed = _same_or_error(lambda d: constraints.ConstraintList.from_json(json.dumps(d)), data, "constraints")
    if parsed is not None:
        assert constraints.ConstraintList.from_json(parsed.to_json()) == parsed


@SETTINGS
@given(st.lists(st.tuples(st.integers(0, 10**4), st.floats(-constraints.MAX_TARGET_M, constraints.MAX_TARGET_M),
                          st.floats(-constraints.MAX_TARGET_M, constraints.MAX_TARGET_M)), max_size=6))
@pytest.mark.slow
def test_constraint_json_round_trips_every_valid_list(rows):
    try:
        built = constraints.from_waypoints(rows)
    except ValueError as error:  # the same frame twice with two targets
        assert "already has target" in str(error)
        return
    assert constraints.ConstraintList.from_json(built.to_json()) == built


ROOT2D = st.fixed_dictionaries({"type": st.just("root2d"), "frame_indices": st.lists(st.integers(-3, 300) | JSON, max_size=4),
                                "smooth_root_2d": st.lists(st.lists(st.floats(allow_nan=True), max_size=3) | JSON,
                                                           max_size=4)})


@pytest.mark.slow
@SETTINGS
@given(st.lists(ROOT2D | JSON, max_size=3), st.none() | st.integers(-2, 400))
def test_kimodo_root2d_parses_or_names_the_rule(entries, T):
    def parse(value):
        result = constraints.parse_kimodo_constraints(json.loads(json.dumps(value)), T)
        return result.root2d, repr(result.other)  # repr: NaNs in the entries t2mjax does not follow compare equal

    _same_or_error(parse, entries, "")


JOB = st.dictionaries(st.sampled_from(sorted(cli.JOB_KEYS) + ["speed", ""]),
                      JSON | st.text(max_size=30) | st.integers(-5, 700), max_size=6)


@pytest.mark.slow
@SETTINGS
@given(JOB | JSON)
def test_batch_job_parses_or_names_the_rule(job):
    _same_or_error(lambda value: cli.parse_job(value, 0), job, "")


@pytest.mark.slow
@SETTINGS
@given(st.lists(JOB, max_size=6))
def test_job_files_report_every_bad_line(tmp_path_factory, jobs):
    path = tmp_path_factory.mktemp("jobs") / "jobs.jsonl"
    path.write_text("\n".join(json.dumps(job) for job in jobs) + "\n")
    try:
        parsed, problems = cli.read_jobs(str(path))
    except ValueError as error:
        assert "no jobs" in str(error) and not jobs
        return
    assert len(parsed) + len(problems) == len(jobs)  # every line is a job or a named problem
    assert len({job["name"] for job in parsed}) == len(parsed)
