"""Engine.refine and `t2mjax refine` on the tiny bundle: zero steps give generate's clip back (the body decoded
again from the tokens is the one the pass placed), the report's before values are the metrics of that clip,
the npz round trip keeps tau, clips refine cannot rerun are refused with the reason, one compilation per
shape, the command line, and the custom-objective example."""

import dataclasses
import importlib.util
import re

import jax
import numpy as np
import pytest

from t2mjax.geometry import constraints, metrics
from t2mjax.runtime import objectives, outputs
from t2mjax.runtime.engine import Engine
from tests.cli_helpers import run_main
from tests.compile_events import counting_compiles
from tests.conftest import REPO

CAPTIONS = ["a person walks", "a person jogs"]
PATHS = ["0,0,0;63,1,1", "0,0,0;40,2,0"]


@pytest.fixture(scope="module")
def engine(tiny_bundle):
    return Engine.load(tiny_bundle["bundle"])


@pytest.fixture(scope="module")
def clips(engine):
    lists = [constraints.parse_waypoints(text) for text in PATHS]
    return engine.generate(CAPTIONS, lists, [64, 50], jax.random.key(0), cleanup=False)


def _report(clip):
    """{objective name: (before, after)} from a refined clip's notes."""
    found = {}
    for note in clip.notes:
        match = re.match(r"refine (\w+): (\S+) -> (\S+)", note)
        if match:
            found[match.group(1)] = (float(match.group(2)), float(match.group(3)))
    return found


@pytest.mark.slow
def test_zero_steps_give_the_generated_clip_back(engine, clips):
    again = engine.refine(clips, steps=0, cleanup=False)
    for before, after in zip(clips, again):
        np.testing.assert_allclose(after.features, before.features, atol=2e-5, rtol=0)
        np.testing.assert_allclose(after.tau, before.tau, atol=1e-6, rtol=0)
        np.testing.assert_array_equal(after.tokens, before.tokens)
        assert after.valid_len == before.valid_len
        assert any(note.startswith("refine: 0 steps") for note in after.notes)


@pytest.mark.slow
def test_the_report_holds_every_objective_before_and_after(engine, clips):
    refined = engine.refine(clips, steps=30)
    for before, after in zip(clips, refined):
        report = _report(after)
        assert set(report) == {objective.name for objective in objectives.DEFAULT}
        skate = metrics.foot_skate_from_height(before.joints[None], engine.fps, valid_len=np.array([before.valid_len]))
        np.testing.assert_allclose(report["foot_skate"][0], float(skate[0]), rtol=1e-3)  # 4 digits in the note
        assert report["path_change"][0] == 0.0 and report["timing_change"][0] == 0.0
        weighted = [line for line in after.notes if line.startswith("refine: 30 steps")]
        loss_before, loss_after = map(float, re.search(r"loss (\S+) -> (\S+)", weighted[0]).groups())
        assert loss_after <= loss_before
        assert any(note.startswith("foot cleanup: ") for note in after.notes)  # cleanup=True by default
        assert np.isfinite(after.features).all() and after.features.shape == before.features.shape
        np.testing.assert_array_equal(after.tokens, before.tokens)


@pytest.mark.slow
def test_the_npz_round_trip_keeps_what_refine_needs(engine, clips, tmp_path):
    path = outputs.save_clip(tmp_path / "c.npz", clips[0], seed=3, fps=engine.fps)
    loaded, fps = outputs.load_clip(path)
    assert fps == engine.fps and loaded.caption == clips[0].caption and loaded.notes == tuple(clips[0].notes)
    for field in ("features", "joints", "path", "head", "delta", "waypoints", "tokens", "tau"):
        np.testing.assert_array_equal(getattr(loaded, field), getattr(clips[0], field))
    from_file, in_memory = engine.refine([loaded, clips[1]], steps=5), engine.refine(clips, steps=5)
    np.testing.assert_allclose(from_file[0].features, in_memory[0].features, atol=1e-6, rtol=0)


@pytest.mark.slow
def test_clips_refine_cannot_rerun_are_refused(engine, clips, tmp_path):
    path = outputs.save_clip(tmp_path / "old.npz", clips[0])
    with np.load(path) as data:  # a file written before tau was stored
        np.savez(tmp_path / "old.npz", **{key: data[key] for key in data if key != "tau"})
    old, _ = outputs.load_clip(tmp_path / "old.npz")
    assert old.tau is None
    with pytest.raises(ValueError, match=r"clips\[0\]: has no tau"):
        engine.refine([old])
    edited = dataclasses.replace(clips[1], path=clips[1].path * 1.5)  # the path no longer matches the timing
    with pytest.raises(ValueError, match=r"clips\[1\]\.tau: differs by"):
        engine.refine([clips[0], edited])
    with pytest.raises(ValueError, match=r"objectives\[0\]"):
        engine.refine(clips, objectives=["skate"])
    with pytest.raises(ValueError, match="weights"):
        engine.refine(clips, weights={"skate": 1.0})


@pytest.mark.slow  # counts compilations
def test_other_clips_steps_and_weights_in_the_same_buckets_compile_nothing(engine, clips):
    engine.refine(clips, steps=5)  # warm: the 64-frame bucket, two rows
    others = engine.generate(["a person runs", "a person waves"], [constraints.parse_waypoints("0,0,0;30,0.5,1"),
                                                                  constraints.parse_waypoints("0,0,0;59,-1,2")],
                             [31, 60], jax.random.key(1), cleanup=False)
    signatures = engine.compile_count
    with counting_compiles() as compiles:
        engine.refine(others, steps=12, weights={"foot_skate": 9.0})
        engine.refine(clips, steps=40, cleanup=True)
    assert compiles.count == 0 and engine.compile_count == signatures


@pytest.mark.slow
def test_the_command_line(tiny_bundle, tmp_path, capsys):
    clip = tmp_path / "c.npz"
    code, _, err = run_main(["generate", "--bundle", tiny_bundle["bundle"], "--caption", "walk", "--frames", "64",
                             "--out", str(clip), "--seed", "2"], capsys)
    assert code == 0, err
    base = ["refine", str(clip), "--bundle", tiny_bundle["bundle"], "--steps", "5"]
    code, out, err = run_main(base + ["--out", str(tmp_path / "r.npz"), "--weight", "foot_skate=4"], capsys)
    assert code == 0, err
    assert "refine foot_skate: " in out and "foot cleanup: " in out
    with np.load(tmp_path / "r.npz") as data:
        assert int(data["seed"]) == 2 and "tau" in data
        assert any(str(note).startswith("refine: 5 steps") for note in data["notes"])
    code, _, err = run_main(base + ["--out", str(tmp_path / "r.npz")], capsys)
    assert code == 1 and "already exists" in err
    code, _, err = run_main(base + ["--out", str(tmp_path / "s.npz"), "--weight", "skate=1"], capsys)
    assert code == 1 and "weights: ['skate']" in err
    code, _, err = run_main(base + ["--out", str(tmp_path / "s.npz"), "--weight", "foot_skate=-1"], capsys)
    assert code == 2 and "NAME=WEIGHT" in err


@pytest.mark.slow
def test_the_custom_objective_example(tiny_bundle, capsys):
    spec = importlib.util.spec_from_file_location("refine_custom_objective",
                                                  REPO / "examples" / "refine_custom_objective.py")
    example = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(example)
    example.main(["--bundle", tiny_bundle["bundle"], "--frames", "60", "--steps", "60"])
    report = {}
    for line in capsys.readouterr().out.splitlines():
        match = re.match(r"refine (\w+): (\S+) -> (\S+)", line)
        if match:
            report[match.group(1)] = (float(match.group(2)), float(match.group(3)))
    assert {"hand_height", "circle_intrusion", "foot_skate"} <= set(report)
    assert report["hand_height"][1] < report["hand_height"][0]
    assert report["circle_intrusion"][1] <= report["circle_intrusion"][0]
