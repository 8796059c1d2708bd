"""`t2mjax eval` end to end on two shared clips (report, JSON lines, plots, determinism, re-reading its own
cases) and its clear errors: a malformed constraints file, a case longer than its clip, a controller that
does not match (caption features of the wrong width, CLIP features without a bundle, a horizon too short)."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from t2mjax.text import caption_features
from t2mjax import cli
from t2mjax.evaluation import cli as eval_cli, modes, systems
from tests.eval_helpers import clip_dataset, tiny_controller_dir

CLIPS = ("05_root_path", "06_root_waypoints")
BASE = ["--modes", "single_keyframe,dense_trajectory", "--seeds", "1", "--max-frames", "64", "--quiet"]


@pytest.fixture(scope="module")
def setup(examples_dir, tmp_path_factory):
    root = tmp_path_factory.mktemp("eval_cli")
    clip_dataset(examples_dir, CLIPS, root / "ds")
    return {"root": root, "dataset": str(root / "ds"),
            "controller": str(tiny_controller_dir(root / "controller", max_frames=64))}


def run(argv, capsys):
    code = cli.main(["eval", *argv])
    captured = capsys.readouterr()
    return code, captured.out, captured.err


@pytest.mark.slow  # a subprocess
def test_help_names_every_system_and_mode_without_importing_jax():
    code = ("import sys; sys.modules['jax'] = None; sys.modules['numpy'] = None; from t2mjax import cli; "
            "cli.build_parser().parse_args(['eval', '--help'])")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          env={**os.environ, "COLUMNS": "300"})
    assert done.returncode == 0, done.stderr
    assert done.stdout.startswith("usage: t2mjax eval") and "recompose-gt" in done.stdout
    assert eval_cli.SYSTEM_NAMES == systems.SYSTEMS and eval_cli.MODE_NAMES == modes.MODES


def test_class_caption_features_are_the_controller_trainers():
    import zlib

    from train import controller_captions

    captions = ["A person jogs forward.", "A person walking backward points right", "a zombie walks", "runs away"]
    ours = caption_features.controller_caption_features(captions, {}, 512)
    classes = ["jog", "walk backward", "walk", "jog"]  # the keyword rule, by hand
    expected = np.stack([np.random.default_rng(zlib.crc32(name.encode())).standard_normal(512) for name in classes])
    np.testing.assert_allclose(ours, expected, rtol=1e-6)
    trainer = controller_captions.build("class", captions, 512).batch(captions)
    np.testing.assert_array_equal(trainer, ours)
    assert caption_features.feature_kind({"caption_features": {"kind": "clip"}}) == "clip"
    with pytest.raises(ValueError, match="meta\\['caption_features'\\] must be"):
        caption_features.feature_kind({"caption_features": {"kind": "bert"}})


@pytest.mark.slow
def test_the_whole_report(setup, capsys, tmp_path):
    out = tmp_path / "report"
    argv = ["--dataset", setup["dataset"], "--controller", setup["controller"], "--cleanup", "--out", str(out),
            "--systems", "gt,recompose-gt,controller,naive", *BASE]
    code, stdout, err = run(argv, capsys)
    assert code == 0, err
    report = (out / "report.md").read_text()
    assert "another split" in report and "| controller+cleanup | **overall** | 4 |" in report
    assert "published: C-T2M" in stdout and "| gt | 4 |" in stdout
    records = [json.loads(line) for line in (out / "records.jsonl").read_text().splitlines()]
    assert len(records) == 2 * 2 * 4 * 2  # clips x modes x systems x (raw, cleanup)
    assert {r["system"] for r in records} == {"gt", "gt+cleanup", "recompose-gt", "recompose-gt+cleanup",
                                               "controller", "controller+cleanup", "naive", "naive+cleanup"}
    assert all(len(r["errors_cm"]) == r["constrained_frames"] for r in records)
    assert all("cleanup" in r for r in records if r["system"].endswith("+cleanup"))
    for name in ("root_error_vs_constrained_frames.png", "accuracy_vs_constrained_frames.png"):
        assert (out / "plots" / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    summary = json.loads((out / "summary.json").read_text())
    assert summary["summary"]["naive"]["overall"]["cases"] == 4
    # The same command again gives the same figures; so does re-running on the cases it wrote.
    again = tmp_path / "again"
    assert run([a if a != str(out) else str(again) for a in argv] + ["--no-plots"], capsys)[0] == 0
    assert (again / "records.jsonl").read_bytes() == (out / "records.jsonl").read_bytes()
    reread = tmp_path / "reread"
    assert run([a if a != str(out) else str(reread) for a in argv] + ["--cases", str(out / "cases"), "--no-plots"],
               capsys)[0] == 0
    assert (reread / "records.jsonl").read_bytes() == (out / "records.jsonl").read_bytes()


def _cases(setup, capsys, tmp_path):
    out = tmp_path / "cases_only"
    code, _, err = run(["--dataset", setup["dataset"], "--cases-only", "--out", str(out), *BASE], capsys)
    assert code == 0, err
    return out / "cases"


@pytest.mark.slow
def test_a_malformed_constraints_file_is_a_clear_error(setup, capsys, tmp_path):
    cases = _cases(setup, capsys, tmp_path)
    first = json.loads((cases / "cases.json").read_text())["cases"][0]["id"]
    (cases / first / "constraints.json").write_text('[{"type": "root2d", "frame_indices": [0]')
    code, _, err = run(["--dataset", setup["dataset"], "--cases", str(cases), "--systems", "gt",
                        "--out", str(tmp_path / "x")], capsys)
    assert code == 1 and f"t2mjax eval: error: case '{first}'" in err and "is not valid JSON" in err


@pytest.mark.slow
def test_a_case_longer_than_its_clip_is_a_clear_error(setup, capsys, tmp_path):
    cases = _cases(setup, capsys, tmp_path)
    manifest = json.loads((cases / "cases.json").read_text())
    entry = next(e for e in manifest["cases"] if e["clip"] == "06_root_waypoints")
    entry["start"] = 150  # 150 + 64 frames > the clip's 181
    (cases / "cases.json").write_text(json.dumps(manifest))
    code, _, err = run(["--dataset", setup["dataset"], "--cases", str(cases), "--systems", "gt",
                        "--out", str(tmp_path / "x")], capsys)
    assert code == 1 and "start 150 + frames 64 = 214 is longer than clip '06_root_waypoints' (181 frames)" in err


@pytest.mark.parametrize("controller, extra, message", [
    ({"caption_dim": 16}, [], "caption_dim is 16, but class caption features (meta caption_features kind 'class') "
                              "are 512 wide"),
    ({"meta": {"caption_features": {"kind": "clip"}}}, [], "give a bundle whose clip component encodes the captions"),
    ({"meta": {"caption_features": {"kind": "text"}}}, [], "meta['caption_features'] must be"),
    ({"max_frames": 32}, [], "64 frames is more than the controller"),
    (None, ["--systems", "controller"], "need a trained controller (--controller RUN/controller)"),
])
@pytest.mark.slow
def test_a_controller_or_system_that_does_not_match_is_a_clear_error(setup, capsys, tmp_path, controller, extra,
                                                                      message):
    argv = ["--dataset", setup["dataset"], "--out", str(tmp_path / "x"), *BASE, *extra]
    if controller is not None:
        argv += ["--controller", str(tiny_controller_dir(tmp_path / "ctrl", **controller)), "--systems", "controller"]
    code, _, err = run(argv, capsys)
    assert code == 1 and message in err, err


@pytest.mark.slow
def test_a_directory_that_is_not_a_controller_is_a_clear_error(setup, capsys, tmp_path):
    code, _, err = run(["--dataset", setup["dataset"], "--controller", setup["dataset"], "--systems", "controller",
                        "--out", str(tmp_path / "x"), *BASE], capsys)
    assert code == 1 and "no component.json (not a t2mjax component directory)" in err
