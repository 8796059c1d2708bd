"""The t2mjax command line: help for every subcommand, argument errors, setup without network (mocked)."""

import json
import os
import re
import subprocess
import sys

import huggingface_hub
import pytest

from t2mjax import cli
from tests.cli_helpers import run_main
from tests.conftest import REPO

SUBCOMMANDS = ("convert", "setup", "generate", "batch", "render", "train", "demo")


@pytest.mark.slow  # a subprocess
def test_module_help_without_torch_or_jax():
    # None in sys.modules makes any import of torch or jax fail, as in an install without them.
    code = ("import runpy, sys; sys.modules['torch'] = None; sys.modules['jax'] = None; "
            "sys.argv = ['t2mjax', '--help']; runpy.run_module('t2mjax', run_name='__main__')")
    result = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    for command in SUBCOMMANDS:
        assert command in result.stdout


@pytest.mark.parametrize("command", SUBCOMMANDS)
def test_help_for_every_subcommand(command, capsys):
    code, out, _ = run_main([command, "--help"], capsys)
    assert code == 0
    assert out.startswith(f"usage: t2mjax {command}")


@pytest.fixture
def bundle_dir(tmp_path, monkeypatch):
    monkeypatch.delenv(cli.BUNDLE_ENV, raising=False)
    directory = tmp_path / "bundle"
    directory.mkdir()
    return str(directory)


@pytest.mark.parametrize("extra,message", [
    (["--waypoints", "0,0,0;100,1.5"], r"argument --waypoints: waypoints\[1\]: expected 'frame,x,z', got '100,1.5'"),
    (["--waypoints", "0,0,0;;199,0,8"], r"argument --waypoints: waypoints\[1\]: expected 'frame,x,z', got ''"),
    (["--waypoints", "0.5,0,0"], r"argument --waypoints: waypoints\[0\]: frame must be an integer, got '0.5'"),
    (["--waypoints", "0,nan,0"], r"argument --waypoints: waypoints\[0\]: x and z must be finite"),
    (["--waypoints", "0,0,east"], r"argument --waypoints: waypoints\[0\]: x and z must be numbers"),
    (["--waypoints", " "], r"argument --waypoints: expected 'frame,x,z;frame,x,z;...'"),
    (["--waypoints", "0,0,0;200,1,1"],
     r"argument --waypoints: constraints\[1\]: frame 200 is outside \[0, T-1\] = \[0, 199\] \(T = --frames 200\)"),
    (["--waypoints", "0,0,0;-1,1,1"], r"argument --waypoints: constraints\[1\]: frame -1 is negative"),
    (["--waypoints", "5,0,0;5,1,1"], r"argument --waypoints: constraints\[1\]: frame 5 already has target"),
    (["--frames", "0"], r"argument --frames: must be an integer >= 1, got 0"),
    (["--frames", "ten"], r"argument --frames: must be an integer >= 1, got 'ten'"),
    (["--frames", "50", "--waypoints", "0,0,0;60,1,1"], r"frame 60 is outside \[0, T-1\] = \[0, 49\]"),
    (["--seed", "-1"], r"argument --seed: must be an integer in \[0, 2\*\*32\)"),
    (["--bvh", "clip.fbx"], r"argument --bvh: must be a .bvh file name"),
    (["--mp4", "clip.gif"], r"argument --mp4: must be a .mp4 file name"),
])
def test_generate_argument_errors(bundle_dir, capsys, extra, message):
    code, _, err = run_main(["generate", "--bundle", bundle_dir, "--caption", "a person walks",
                             "--out", "clip.npz"] + extra, capsys)
    assert code == 2
    assert "t2mjax generate: error:" in err
    assert re.search(message, err), err


def test_generate_other_required_arguments(bundle_dir, tmp_path, capsys):
    code, _, err = run_main(["generate", "--bundle", bundle_dir, "--caption", "  ", "--out", "c.npz"], capsys)
    assert code == 2 and "argument --caption: must not be empty" in err
    assert cli.parse_args(["generate", "--caption", "walk", "--out", "c.npz"]).bundle is None  # the default model
    code, _, err = run_main(["generate", "--bundle", str(tmp_path / "none"), "--caption", "w", "--out", "c.npz"],
                            capsys)
    assert code == 2 and "argument --bundle: no such directory" in err
    code, _, err = run_main(["generate", "--bundle", bundle_dir, "--caption", "w", "--out", "clip"], capsys)
    assert code == 2 and "argument --out: must be a .npz file name" in err


def record_calls(monkeypatch):
    calls = []

    def fake_library_function(module_name, function_name, command):
        def call(*args, **kwargs):
            calls.append((module_name, function_name, args, kwargs))
            if function_name == "generate_batch_to_files":  # what the batch command prints and exits with
                from t2mjax.runtime.outputs import BatchReport

                return BatchReport(failed=list(kwargs["problems"]))
        return call

    monkeypatch.setattr(cli, "_library_function", fake_library_function)
    return calls


def test_generate_dispatch_gets_parsed_values(bundle_dir, monkeypatch, capsys):
    calls = record_calls(monkeypatch)
    code, _, _ = run_main(["generate", "--bundle", bundle_dir, "--caption", "a person walks", "--waypoints",
                           "0,0,0;100,1.5,4;199,0,8", "--frames", "200", "--seed", "7", "--out", "c.npz",
                           "--bvh", "c.bvh", "--units", "cm"], capsys)
    assert code == 0
    [(module, function, args, kwargs)] = calls
    assert (module, function, args) == ("t2mjax.runtime.outputs", "generate_to_files", ())
    assert [(c.frame, *c.value) for c in kwargs["waypoints"]] == [(0, 0.0, 0.0), (100, 1.5, 4.0), (199, 0.0, 8.0)]
    assert (kwargs["frames"], kwargs["seed"], kwargs["bvh"], kwargs["bvh_units"], kwargs["mp4"]) == \
        (200, 7, "c.bvh", "cm", None)


def test_unwired_command_says_so(monkeypatch):
    with pytest.raises(cli.CommandUnavailable, match="t2mjax x: t2mjax.no_such_module is not part of this build"):
        cli._library_function("t2mjax.no_such_module", "run", "x")
    with pytest.raises(cli.CommandUnavailable, match=r"t2mjax x: t2mjax.cli.no_such_function is not part"):
        cli._library_function("t2mjax.cli", "no_such_function", "x")


def write_jobs(path, jobs):
    path.write_text("\n".join(job if isinstance(job, str) else json.dumps(job) for job in jobs) + "\n")
    return str(path)


def test_batch_parses_jobs(bundle_dir, tmp_path, monkeypatch, capsys):
    calls = record_calls(monkeypatch)
    jobs = write_jobs(tmp_path / "jobs.jsonl", [
        {"caption": "walk", "waypoints": "0,0,0;99,1,2", "frames": 100, "seed": 3, "name": "a"},
        {"caption": "jog", "waypoints": [[0, 0, 0], [10, 1, 1]]},
    ])
    code, _, _ = run_main(["batch", jobs, "--bundle", bundle_dir, "--out", str(tmp_path / "out")], capsys)
    assert code == 0
    parsed = calls[0][3]["jobs"]
    assert calls[0][3]["problems"] == []
    assert [(c.frame, *c.value) for c in parsed[0].pop("waypoints")] == [(0, 0.0, 0.0), (99, 1.0, 2.0)]
    assert parsed[0] == {"caption": "walk", "frames": 100, "seed": 3, "name": "a"}
    assert [(c.frame, *c.value) for c in parsed[1]["waypoints"]] == [(0, 0.0, 0.0), (10, 1.0, 1.0)]
    assert parsed[1]["frames"] == cli.DEFAULT_FRAMES and parsed[1]["name"] == "job00001"


@pytest.mark.parametrize("lines,label,message", [
    (['{"caption": "walk"', ], "jobs.jsonl:1", r"not valid JSON"),
    ([{"caption": "walk"}, {"caption": ""}], "jobs.jsonl:2", r"jobs.jsonl:2: caption must be a non-empty string"),
    ([{"caption": "walk", "frames": 0, "name": "w"}], "w", r"jobs.jsonl:1: frames must be an integer >= 1, got 0"),
    ([{"caption": "walk", "frames": 50, "waypoints": "0,0,0;50,1,1"}], "jobs.jsonl:1",
     r"jobs.jsonl:1: constraints\[1\]: frame 50 is outside \[0, T-1\] = \[0, 49\]"),
    ([{"caption": "walk", "waypoints": "0,0"}], "jobs.jsonl:1", r"jobs.jsonl:1: waypoints\[0\]: expected 'frame,x,z'"),
    ([{"caption": "walk", "waypoints": [[0, 0]]}], "jobs.jsonl:1", r"jobs.jsonl:1: waypoints: expected 'frame,x,z;...' or"),
    ([{"caption": "walk", "waypoints": [[1.5, 0, 0]]}], "jobs.jsonl:1",
     r"jobs.jsonl:1: constraints\[0\]: frame must be an integer"),
    ([{"caption": "walk", "speed": 2}], "jobs.jsonl:1", r"jobs.jsonl:1: unknown keys \['speed'\]"),
    ([{"caption": "a", "name": "x"}, {"caption": "b", "name": "x"}], "x", r"job names must be unique; 'x' is line 1's"),
])
def test_batch_job_errors_are_named_and_the_others_still_run(bundle_dir, tmp_path, monkeypatch, capsys, lines, label,
                                                             message):
    calls = record_calls(monkeypatch)
    jobs = write_jobs(tmp_path / "jobs.jsonl", lines + [{"caption": "a good job", "name": "good"}])
    code, _, err = run_main(["batch", jobs, "--bundle", bundle_dir, "--out", str(tmp_path / "out")], capsys)
    assert code == 1  # something failed
    [(_, _, _, kwargs)] = calls
    assert "good" in [job["name"] for job in kwargs["jobs"]]
    [(name, reason)] = kwargs["problems"]
    assert name.endswith(label) and re.search(message, reason), (name, reason)
    assert f"failed {name}: " in err and "1 failed" in err


def test_an_empty_job_file_is_an_argument_error(bundle_dir, tmp_path, capsys):
    jobs = write_jobs(tmp_path / "jobs.jsonl", [""])
    code, _, err = run_main(["batch", jobs, "--bundle", bundle_dir, "--out", str(tmp_path / "out")], capsys)
    assert code == 2 and "no jobs" in err


def test_other_subcommand_argument_errors(bundle_dir, tmp_path, capsys):
    missing = str(tmp_path / "missing")
    cases = [
        (["render", missing + ".npz"], "argument clip: no such file"),
        (["convert", "--assets", missing, "--clip", missing, "--out", "b"], "argument --assets: no such directory"),
        (["convert", "--assets", bundle_dir, "--clip", missing, "--out", "b"], "argument --clip: no such file"),
        (["train", "decoder", "--out", "o"], "argument component: invalid choice: 'decoder'"),
        (["train", "controller", "--out", "o", "--steps", "0"], "argument --steps: must be an integer >= 1"),
        (["demo", "--bundle", bundle_dir, "--port", "70000"], "argument --port: must be an integer in [1, 65535]"),
        (["setup", "--assets", missing, "--timeout", "0"], "argument --timeout: must be a finite number > 0"),
        (["setup", "--assets", missing, "--out", "b"], "--clip and --out go together"),
        (["batch", missing, "--bundle", bundle_dir, "--out", "o"], "argument jobs: no such file"),
        ([], "the following arguments are required: COMMAND"),
    ]
    for argv, message in cases:
        code, _, err = run_main(argv, capsys)
        assert code == 2, argv
        assert message in err, (argv, err)


def test_render_defaults_to_an_mp4_beside_the_clip(tmp_path, monkeypatch, capsys):
    calls = record_calls(monkeypatch)
    clip = tmp_path / "clip.npz"
    clip.write_bytes(b"")
    code, _, _ = run_main(["render", str(clip)], capsys)
    assert code == 0
    assert calls[0][2] == (str(clip),) and calls[0][3] == {"mp4": str(tmp_path / "clip.mp4"), "gif": None,
                                                           "view": "side"}


@pytest.mark.parametrize("command", [["render", "CLIP"], ["generate", "--caption", "a person walks", "--out", "c.npz"],
                                     ["batch", "JOBS", "--out", "runs"]])
def test_every_video_command_takes_a_view(command, bundle_dir, tmp_path, monkeypatch, capsys):
    clip, jobs = tmp_path / "clip.npz", tmp_path / "jobs.jsonl"
    clip.write_bytes(b"")
    jobs.write_text('{"caption": "a person walks", "frames": 40, "seed": 0, "name": "a"}\n')
    argv = [{"CLIP": str(clip), "JOBS": str(jobs)}.get(word, word) for word in command]
    argv += ["--bundle", bundle_dir] if command[0] != "render" else []
    for view in ("top", "side"):
        calls = record_calls(monkeypatch)
        assert run_main(argv + ["--view", view], capsys)[0] == 0
        assert calls[0][3]["view"] == view
    calls = record_calls(monkeypatch)
    assert run_main(argv, capsys)[0] == 0 and calls[0][3]["view"] == "side"  # the default
    code, _, err = run_main(argv + ["--view", "front"], capsys)
    assert code == 2 and "argument --view: invalid choice: 'front'" in err, err


def test_setup_without_network_explains_and_fails(tmp_path, monkeypatch, capsys):
    def unreachable(*args, **kwargs):
        raise ConnectionError("[Errno 101] Network is unreachable")

    monkeypatch.setattr(huggingface_hub.HfApi, "model_info", unreachable)
    monkeypatch.setattr(huggingface_hub, "snapshot_download", unreachable)
    assets = str(tmp_path / "assets")
    code, out, err = run_main(["setup", "--assets", assets, "--timeout", "2"], capsys)
    assert code == 1 and out == ""
    assert "the Hugging Face hub is unreachable from here" in err
    assert "ConnectionError: [Errno 101] Network is unreachable" in err
    assert f"huggingface-cli download {cli.HUB_REPO_ID} --local-dir" in err
    assert f"t2mjax convert --assets {assets} --clip FILE --out BUNDLE" in err
    assert not os.path.exists(assets)


def test_setup_with_a_reachable_hub(tmp_path, monkeypatch, capsys):
    seen = {}

    def model_info(self, repo_id, timeout=None):
        seen["probe"] = (repo_id, timeout)

    def snapshot_download(repo_id, local_dir, etag_timeout):
        seen["download"] = (repo_id, local_dir, etag_timeout)
        for name in cli.PUBLISHED_FILES[:-1]:
            os.makedirs(os.path.dirname(os.path.join(local_dir, name)) or local_dir, exist_ok=True)
            open(os.path.join(local_dir, name), "wb").close()

    monkeypatch.setattr(huggingface_hub.HfApi, "model_info", model_info)
    monkeypatch.setattr(huggingface_hub, "snapshot_download", snapshot_download)
    assets = str(tmp_path / "assets")
    code, _, err = run_main(["setup", "--assets", assets, "--timeout", "3"], capsys)
    assert code == 1 and "lacks ['bones_stats/ConstFill.npy']" in err
    assert seen == {"probe": (cli.HUB_REPO_ID, 3.0), "download": (cli.HUB_REPO_ID, assets, 3.0)}
    open(os.path.join(assets, cli.PUBLISHED_FILES[-1]), "wb").close()
    code, out, _ = run_main(["setup", "--assets", assets], capsys)
    assert code == 0 and f"next: t2mjax convert --assets {assets} --clip FILE --out BUNDLE" in out
