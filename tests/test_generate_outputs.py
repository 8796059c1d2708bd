"""`t2mjax generate`'s outputs: checked before the bundle is loaded, never overwritten silently, never left half
written; unreachable waypoints warned about; the small command-line rules."""

import re

import jax
import numpy as np
import pytest

from t2mjax import cli
from t2mjax.geometry import constraints
from t2mjax.runtime import outputs
from t2mjax.runtime.engine import Engine
from tests.cli_helpers import run_main as run


def generate_args(bundle, out, *extra):
    return ["generate", "--bundle", bundle, "--caption", "a person walks", "--frames", "64", "--waypoints",
            "0,0,0;63,1,1", "--out", str(out), *extra]


@pytest.fixture
def no_engine(monkeypatch):
    """Fail the test if a bundle is loaded: the paths must be checked first."""
    def refuse(*args, **kwargs):
        raise AssertionError("the bundle was loaded before the output paths were checked")

    monkeypatch.setattr(Engine, "load", refuse)


@pytest.mark.slow
def test_an_existing_out_is_refused_without_force(tiny_bundle, tmp_path, capsys):
    out = tmp_path / "clip.npz"
    assert run(generate_args(tiny_bundle["bundle"], out), capsys)[0] == 0
    stamp = out.stat().st_mtime_ns
    code, _, err = run(generate_args(tiny_bundle["bundle"], out), capsys)
    assert code == 1 and f"--out {out}: already exists (pass --force to overwrite)" in err
    assert out.stat().st_mtime_ns == stamp
    assert run(generate_args(tiny_bundle["bundle"], out, "--force"), capsys)[0] == 0
    assert out.stat().st_mtime_ns != stamp


@pytest.mark.parametrize("make,message", [
    (lambda tmp: (tmp / "dir.npz").mkdir() or [tmp / "dir.npz"], r"--out .*dir.npz: is a directory; give a file name"),
    (lambda tmp: (tmp / "f").write_text("x") and [tmp / "f" / "clip.npz"], r"--out .*f is a file, so the folder"),
    (lambda tmp: [tmp / "c.npz", "--mp4", "/proc/self/t2mjax/c.mp4"], r"--mp4 /proc/self/t2mjax/c.mp4: .* is not writable"),
    (lambda tmp: [tmp / "c.npz", "--bvh", str(tmp / "c.npz.bvh"), "--mp4", str(tmp / "x.mp4"), "--gif",
                  str(tmp / "c.npz")], r"--gif: must be a .gif file name"),
])
def test_bad_output_paths_are_found_before_loading(tiny_bundle, tmp_path, capsys, no_engine, make, message):
    out, *extra = make(tmp_path)
    code, _, err = run(generate_args(tiny_bundle["bundle"], out, *map(str, extra)), capsys)
    assert code in (1, 2) and re.search(message, err), err
    assert not list(tmp_path.glob("*.partial*")) and not (tmp_path / "c.npz").exists()


def test_two_outputs_on_one_file_is_an_error(tmp_path):
    with pytest.raises(ValueError, match="the same file as --out"):
        outputs.check_output_paths({"--out": tmp_path / "a.npz", "--mp4": tmp_path / "a.npz"})


@pytest.mark.slow
def test_a_failed_render_leaves_no_file_behind(tiny_bundle, tmp_path, monkeypatch, capsys):
    from t2mjax.files import render

    def broken_writer(target, fps):
        raise OSError("ffmpeg: encoder not found")

    monkeypatch.setattr(render, "_open_writer", broken_writer)
    code, _, err = run(generate_args(tiny_bundle["bundle"], tmp_path / "c.npz", "--mp4", str(tmp_path / "c.mp4")), capsys)
    assert code == 1 and "render: could not write" in err and "ffmpeg: encoder not found" in err
    assert not (tmp_path / "c.mp4").exists() and not list(tmp_path.glob(".*partial*"))


@pytest.mark.slow
def test_waypoints_beyond_the_trained_speed_are_warned_and_recorded(tiny_bundle, tmp_path, capsys):
    out = tmp_path / "far.npz"
    code, stdout, _ = run(["generate", "--bundle", tiny_bundle["bundle"], "--caption", "walk", "--frames", "64",
                           "--waypoints", "0,0,0;10,100,0;63,1e4,0", "--out", str(out)], capsys)
    assert code == 0
    warnings = [line for line in stdout.splitlines() if "warning:" in line]
    assert len(warnings) == 2 and "frame 10 is 100 m" in warnings[0] and "beyond the 3.5 m/s" in warnings[0]
    notes = [str(note) for note in np.load(out)["notes"] if not str(note).startswith(("foot cleanup: ", "model: "))]
    assert len(notes) == 2 and "frame 63" in notes[1]
    engine = Engine.load(tiny_bundle["bundle"])
    near = engine.generate(["walk"], [constraints.parse_waypoints("0,0,0;63,1,1")], 64, jax.random.key(0))[0]
    assert near.notes and all(note.startswith("foot cleanup: ") for note in near.notes)  # no speed warning


@pytest.mark.slow
def test_a_waypoint_at_negative_x_in_the_space_form(tiny_bundle, tmp_path, capsys):
    code, _, err = run(["generate", "--bundle", tiny_bundle["bundle"], "--caption", "walk", "--frames", "64",
                        "--waypoints", "-5,0,0", "--out", str(tmp_path / "a.npz")], capsys)
    assert code == 2 and "frame -5 is negative" in err  # parsed as a value (the rule speaks), not as an option
    code, _, _ = run(["generate", "--bundle", tiny_bundle["bundle"], "--caption", "walk", "--frames", "64",
                      "--waypoints", "0,-5,0;63,-4.5,1", "--out", str(tmp_path / "b.npz")], capsys)
    assert code == 0
    np.testing.assert_allclose(np.load(tmp_path / "b.npz")["waypoints"], [[0, -5, 0], [63, -4.5, 1]])


def test_help_states_the_default_bundles_limits(capsys, monkeypatch, tiny_bundle, tmp_path):
    from t2mjax.persistence import default_model

    monkeypatch.delenv(cli.BUNDLE_ENV, raising=False)
    frames, waypoints = default_model.limits(default_model.default_dir())
    _, out, _ = run(["generate", "--help"], capsys)
    flat = " ".join(out.split())  # argparse wraps the help
    name = default_model.NAME
    assert f"max_frames ({frames} for {name})" in flat and f"max_waypoints ({waypoints} for {name})" in flat
    # A bundle path longer than a help line, with hyphens: it must stay whole (textwrap would cut it).
    long_path = tmp_path / ("a-bundle-folder-whose-name-is-longer-than-one-help-line-" * 2) / "bundle"
    long_path.parent.mkdir()
    long_path.symlink_to(tiny_bundle["bundle"])
    monkeypatch.setenv(cli.BUNDLE_ENV, str(long_path))
    frames, _ = default_model.limits(tiny_bundle["bundle"])
    _, out, _ = run(["generate", "--help"], capsys)
    assert f"max_frames ({frames} for ${cli.BUNDLE_ENV} {long_path})" in " ".join(out.split())


def test_frames_beyond_the_bundles_limit_are_refused_before_loading(tiny_bundle, tmp_path, capsys, no_engine):
    from t2mjax.persistence import default_model

    frames, _ = default_model.limits(tiny_bundle["bundle"])
    argv = generate_args(tiny_bundle["bundle"], tmp_path / "c.npz")
    argv[argv.index("--frames") + 1] = str(frames + 1)
    code, _, err = run(argv, capsys)
    assert code == 1 and f"--frames {frames + 1}: more than this bundle's max_frames = {frames}" in err, err


def test_the_demo_warns_when_it_serves_beyond_this_machine(monkeypatch, capsys):
    served = []
    monkeypatch.setattr(cli, "_library_function", lambda *args: lambda **kwargs: served.append(kwargs))
    assert cli.main(["demo", "--host", "0.0.0.0"]) == 0
    assert "--host 0.0.0.0 serves the demo beyond this machine" in capsys.readouterr().err
    assert cli.main(["demo"]) == 0 and "warning" not in capsys.readouterr().err
    assert [kwargs["host"] for kwargs in served] == ["0.0.0.0", "127.0.0.1"]


@pytest.mark.slow
def test_a_row_does_not_depend_on_its_batch_mates(tiny_bundle):
    engine = Engine.load(tiny_bundle["bundle"])
    mine = ("a person walks in a circle", constraints.parse_waypoints("0,0,0;40,1,2;99,0,3"), 100)
    mates = [("a person jogs", constraints.parse_waypoints("0,0,0;79,3,3"), 80),
             ("someone turns around", constraints.ConstraintList.empty(), 120),
             ("a person walks backwards", constraints.parse_waypoints("10,1,1"), 100)]

    def run_rows(rows):
        return engine.generate([r[0] for r in rows], [r[1] for r in rows], [r[2] for r in rows],
                               [jax.random.PRNGKey(7 if r is mine else index) for index, r in enumerate(rows)],
                               min_batch=4)

    alone = run_rows([mine])[0]
    for rows, position in (([mine] + mates, 0), (mates[:2] + [mine], 2), (mates[2:] + [mine], 1)):
        other = run_rows(rows)[position]
        np.testing.assert_array_equal(other.tokens, alone.tokens)
        np.testing.assert_array_equal(other.features, alone.features)
