"""Models and licences: the packaged models' registry (each with the licence of its weights, as its manifest
records it), `--model NAME` on generate/batch/demo/eval, and the model note every written clip file carries."""

import json
import re

import numpy as np
import pytest

from t2mjax.persistence import bundle, default_model
from t2mjax import cli
from tests.cli_helpers import run_main as run


def test_every_packaged_model_is_installed_and_its_manifest_records_the_registrys_licence():
    assert default_model.DEFAULT in default_model.PACKAGED and default_model.NAME == default_model.DEFAULT
    for name, model in default_model.PACKAGED.items():
        directory = default_model.model_dir(name)
        manifest = json.loads((directory / default_model.MANIFEST).read_text())
        assert manifest[bundle.LICENCE] == {"spdx": model.licence, "attribution": model.attribution}
    assert default_model.PACKAGED["t2mjax-small"].licence == "Apache-2.0"  # the one without non-commercial terms


def test_model_names_a_packaged_model_and_beats_the_environment(monkeypatch, tmp_path):
    env = {default_model.BUNDLE_ENV: str(tmp_path / "from-env")}
    assert default_model.resolve(None, environ=env, model="t2mjax-small") == str(default_model.model_dir("t2mjax-small"))
    with pytest.raises(ValueError, match=r"--model: 'kimodo-9' is not a packaged model; the packaged ones are \["):
        default_model.resolve(None, model="kimodo-9")
    with pytest.raises(ValueError, match="give one of them"):
        default_model.resolve(str(tmp_path), model="t2mjax-small")
    monkeypatch.setattr(default_model, "DEFAULT_DIR", tmp_path / "not-installed")
    with pytest.raises(FileNotFoundError, match=rf"--model {default_model.NAME}: the packaged model is not installed"):
        default_model.resolve(None, model=default_model.NAME)
    monkeypatch.setattr(default_model, "MODELS_DIR", tmp_path)  # the others live under MODELS_DIR
    with pytest.raises(FileNotFoundError, match=r"--model t2mjax-small: the packaged model is not installed"):
        default_model.resolve(None, model="t2mjax-small")


def test_the_model_flag_is_on_every_command_that_runs_a_model(tmp_path):
    (tmp_path / "jobs.jsonl").write_text("")
    parser = cli.build_parser()
    for command in (["generate", "--caption", "walk", "--out", str(tmp_path / "x.npz")],
                    ["batch", str(tmp_path / "jobs.jsonl"), "--out", str(tmp_path)], ["demo"],
                    ["eval", "--dataset", str(tmp_path), "--out", str(tmp_path / "eval")]):
        assert parser.parse_args(command + ["--model", "t2mjax-small"]).model == "t2mjax-small", command[0]
        assert parser.parse_args(command).model is None


def test_model_and_bundle_together_are_refused(tiny_bundle, tmp_path, capsys):
    code, _, err = run(["generate", "--bundle", tiny_bundle["bundle"], "--model", "t2mjax-small", "--caption", "walk",
                        "--out", str(tmp_path / "c.npz")], capsys)
    assert code == 2 and "not allowed with argument" in err
    code, _, err = run(["generate", "--model", "kimodo-9", "--caption", "walk", "--out", str(tmp_path / "c.npz")], capsys)
    assert code == 2 and "invalid choice: 'kimodo-9'" in err


@pytest.mark.slow
def test_a_written_clip_names_its_model_and_licence(tiny_bundle, tmp_path, capsys):
    out = tmp_path / "c.npz"
    assert run(["generate", "--bundle", tiny_bundle["bundle"], "--caption", "a person walks", "--frames", "64",
                "--waypoints", "0,0,0;63,1,1", "--out", str(out)], capsys)[0] == 0
    notes = [str(note) for note in np.load(out)["notes"] if str(note).startswith("model: ")]
    assert len(notes) == 1 and "its manifest records no licence for the weights" in notes[0]
    loaded = bundle.load_bundle(tiny_bundle["bundle"])
    licensed = type(loaded)(**{**loaded.__dict__, "manifest": {**loaded.manifest, bundle.LICENCE: {
        "spdx": "CC-BY-NC-4.0", "attribution": "Bandai Namco Research Inc."}}})
    assert re.fullmatch(r"model: \S+; weights licence CC-BY-NC-4\.0, attribution: Bandai Namco Research Inc\.",
                        bundle.model_note(licensed))
    assert bundle.model_note(bundle.load_bundle(default_model.model_dir("t2mjax-small"))) == (
        "model: t2mjax-small; weights licence Apache-2.0, attribution: NVIDIA (the Kimodo example clips); "
        "t2mjax contributors")
