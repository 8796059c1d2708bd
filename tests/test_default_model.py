"""The packaged models and the default one: which bundle a command runs on (--bundle, then $T2MJAX_BUNDLE, then
the default; a clear error without it), the packaged files (they load, the card lists what is there, the
package data ships them) and the demo on it (the card's summary as the banner, the cleanup toggle)."""

import glob
import json
import os
import pathlib
import re
import tomllib
import types

import numpy as np
import pytest

from t2mjax.persistence import bundle, default_model
from t2mjax import cli
from t2mjax.runtime import outputs
from t2mjax.demo import server, session

ROOT = pathlib.Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "t2mjax"
MAX_BYTES = 30 * 2 ** 20  # issue 18: the whole bundle at most 30 MB


def _card_files(card_text):
    """{path: bytes} from the card's "## Files" table rows: | `path` | bytes |."""
    section = card_text.split("## Files", 1)[1].split("\n## ", 1)[0]
    return {path: int(size.replace(",", "")) for path, size in re.findall(r"^\| `([^`]+)` \| ([\d,]+) \|", section,
                                                                          re.M)}


@pytest.fixture
def no_env(monkeypatch):
    monkeypatch.delenv(default_model.BUNDLE_ENV, raising=False)


@pytest.fixture
def missing_default(monkeypatch, tmp_path, no_env):
    monkeypatch.setattr(default_model, "DEFAULT_DIR", tmp_path / "not-installed")


@pytest.fixture
def installed_default(monkeypatch, tmp_path, no_env):
    """A default-model directory with a manifest (resolution looks for nothing else)."""
    directory = tmp_path / "installed"
    directory.mkdir()
    (directory / default_model.MANIFEST).write_text("{}")
    monkeypatch.setattr(default_model, "DEFAULT_DIR", directory)
    return directory


# ---------------------------------------------------------------------- resolution

def test_an_explicit_bundle_beats_the_environment_which_beats_the_default(installed_default, tmp_path):
    env = {default_model.BUNDLE_ENV: str(tmp_path / "from-env")}
    assert default_model.resolve(str(tmp_path / "given"), environ=env) == str(tmp_path / "given")
    assert default_model.resolve(None, environ=env) == str(tmp_path / "from-env")
    assert default_model.resolve(None, environ={}) == str(default_model.DEFAULT_DIR)
    assert default_model.resolve(None, environ={default_model.BUNDLE_ENV: ""}) == str(default_model.DEFAULT_DIR)
    assert cli.BUNDLE_ENV == default_model.BUNDLE_ENV


def test_a_missing_default_model_is_a_clear_error(missing_default):
    with pytest.raises(FileNotFoundError, match=rf"default model {default_model.NAME} is not installed .*pass --bundle DIR"):
        default_model.resolve(None)


@pytest.mark.parametrize("command", [["generate", "--caption", "a person walks", "--out", "c.npz"],
                                     ["demo"]])
def test_the_commands_say_so_when_the_default_model_is_missing(missing_default, command, capsys, tmp_path,
                                                               monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert cli.main(command) == 1
    assert f"t2mjax {command[0]}: error: bundle: no --bundle and no $T2MJAX_BUNDLE" in capsys.readouterr().err


def test_generate_and_batch_run_on_the_default_unless_told_otherwise(installed_default, monkeypatch, tmp_path):
    seen = []
    monkeypatch.setattr(outputs, "generate_to_files", lambda bundle_dir, **kwargs: seen.append(bundle_dir))
    report = types.SimpleNamespace(summary=lambda: "", interrupted=False, failed=0)
    monkeypatch.setattr(outputs, "generate_batch_to_files", lambda bundle_dir, **kwargs: seen.append(bundle_dir)
                        or report)
    jobs = tmp_path / "jobs.jsonl"
    jobs.write_text(json.dumps({"caption": "a person walks", "frames": 20}) + "\n")
    generate = ["generate", "--caption", "a person walks", "--out", str(tmp_path / "c.npz")]
    batch = ["batch", str(jobs), "--out", str(tmp_path / "batch")]
    assert cli.main(generate) == 0 and cli.main(batch) == 0
    assert seen == [str(default_model.DEFAULT_DIR)] * 2
    given = tmp_path / "given"
    given.mkdir()
    assert cli.main(generate + ["--bundle", str(given)]) == 0 and seen[-1] == str(given)
    monkeypatch.setenv(default_model.BUNDLE_ENV, str(given))
    assert cli.main(batch) == 0 and seen[-1] == str(given)


def test_demo_runs_on_the_default_and_synthetic_asks_for_random_weights(installed_default, monkeypatch):
    from t2mjax import demo

    seen = []
    monkeypatch.setattr(demo, "serve", lambda bundle_dir, **kwargs: seen.append(bundle_dir))
    assert cli.main(["demo"]) == 0 and cli.main(["demo", "--synthetic"]) == 0
    assert seen == [str(default_model.DEFAULT_DIR), None]


# ---------------------------------------------------------------------- the packaged files

PACKAGED = sorted(default_model.PACKAGED)


@pytest.mark.parametrize("name", PACKAGED)
def test_the_package_data_globs_ship_every_model_file(name):
    patterns = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["package-data"]["t2mjax"]
    shipped = {path for pattern in patterns for path in glob.glob(pattern, root_dir=PACKAGE, recursive=True)}
    directory = default_model.model_dir(name)
    model_files = [path.relative_to(PACKAGE).as_posix() for path in directory.rglob("*") if path.is_file()]
    assert {f"weights/{name}/manifest.json", f"weights/{name}/CARD.md"} <= set(model_files)
    assert not [path for path in model_files if path not in shipped]


@pytest.mark.parametrize("name", PACKAGED)
def test_the_card_lists_exactly_the_bundle_files_and_their_sizes(name):
    directory = default_model.model_dir(name)
    card = (directory / default_model.CARD).read_text(encoding="utf-8")
    listed = _card_files(card)
    on_disk = {path.relative_to(directory).as_posix(): path.stat().st_size
               for path in directory.rglob("*") if path.is_file() and path.name != default_model.CARD}
    assert listed == on_disk
    assert sum(on_disk.values()) <= MAX_BYTES
    assert default_model.summary(directory).startswith(f"{name}:")


@pytest.mark.slow
def test_the_apache_model_is_a_text_table_bundle_that_loads_verified():
    loaded = bundle.load_bundle(default_model.model_dir("t2mjax-small"), verify=True)
    assert set(loaded.components) == {"text", "vq", "gpt", "controller"}
    captions = loaded.config("text").captions
    assert any(caption.startswith("A person is casually walking forward") for caption in captions)
    assert loaded.components["gpt"].meta["caption_features"]["kind"] == "seeded"
    assert loaded.config("gpt").clip_dim == loaded.config("text").width


@pytest.mark.slow
def test_the_captured_model_reads_minilm_from_its_package_and_loads_verified():
    directory = default_model.model_dir("t2mjax-captured")
    manifest = json.loads((directory / default_model.MANIFEST).read_text())
    assert "minilm" not in {path.name for path in directory.iterdir()}  # the encoder is not copied in
    loaded = bundle.load_bundle(directory, verify=True)
    assert {"minilm", "vq", "gpt", "controller"} <= set(loaded.components), manifest
    for part in ("gpt", "controller"):
        assert loaded.components[part].meta["caption_features"]["kind"] == "minilm"


# ---------------------------------------------------------------------- the demo on it

@pytest.fixture(scope="module")
def default_engine():
    engine, label = server.load_engine(str(default_model.DEFAULT_DIR), log=lambda message: None)
    return engine, label


@pytest.mark.slow
def test_the_demo_banner_is_the_cards_summary(default_engine):
    engine, label = default_engine
    assert not engine.synthetic and engine.summary == default_model.summary(default_model.DEFAULT_DIR)
    app = server.start(engine=engine, label=label, host="127.0.0.1", port=0, verbose=False)
    try:
        assert engine.summary in app.banner.content and "meaningless" not in app.banner.content
    finally:
        server.stop(app)


class RecordingEngine:
    """Just enough of an Engine for DemoEngine: records the cleanup flag of each generate call."""

    layout = {"fps": 30.0}
    max_frames, max_waypoints = 600, 300

    def __init__(self):
        self.cleanup_flags = []

    def generate(self, captions, constraint_lists, T, key, cleanup=True):
        self.cleanup_flags.append(cleanup)
        return [self._clip(T)]

    def continue_clip(self, clip, frame, caption, constraints, T, key, cleanup=True):
        self.cleanup_flags.append(cleanup)
        return self._clip(T)

    @staticmethod
    def _clip(T):
        joints = np.zeros((T, 30, 3), np.float32)
        joints[:, :, 1] = np.linspace(0.0, 1.7, 30)  # a standing column, so the camera has something to aim at
        return types.SimpleNamespace(features=np.zeros((T, 369), np.float32), joints=joints,
                                     path=np.zeros((T, 2), np.float32), valid_len=T)


def test_the_cleanup_toggle_reaches_the_engine():
    recording = RecordingEngine()
    app = server.start(engine=session.DemoEngine(recording), label="recording", host="127.0.0.1", port=0,
                       verbose=False)
    try:
        assert app.cleanup_toggle.value is True  # the engine's default
        app.load_preset("single")
        app.generate()
        app.cleanup_toggle.value = False
        app.generate()
        app.continue_from_current()
        app.cleanup_toggle.value = True
        app.stream_toggle.value = True  # Engine.stream has no cleanup: the clip is generated whole (no stream here)
        app.generate()
        assert recording.cleanup_flags == [True, False, False, True]
    finally:
        server.stop(app)
