"""Ctrl-C during `t2mjax train`, and `t2mjax eval` / `t2mjax export` on what is already on disk (issue 32, items
11, 12, 13): a damaged dataset names its file and clip, an interrupt names its checkpoint, an export never mixes
into an old folder."""

import json
import shutil
import signal

import numpy as np
import pytest

from t2mjax import cli
from tests import body_data
from tests.cli_helpers import run_main as run
from tests.eval_helpers import clip_dataset
from train import loop

# Slow tier: trains, interrupts, exports.
pytestmark = pytest.mark.slow

CLIPS = ("05_root_path", "06_root_waypoints")
VQ_ARGS = ["--window", "16", "--batch-size", "4", "--nb-code", "16", "--code-dim", "8", "--width", "16", "--depth",
           "1", "--log-every", "1", "--no-progress"]


# ---------------------------------------------------------------- Ctrl-C during training


def test_ctrl_c_during_training_names_the_checkpoint_and_resume_works(tmp_path, capsys, monkeypatch):
    dataset = body_data.build_dataset(tmp_path / "data")
    out = tmp_path / "run"
    reached = loop.Budget.reached

    def interrupt_at_step_3(self, step, elapsed_s):
        if step == 3:
            signal.raise_signal(signal.SIGINT)  # a real SIGINT: Python's handler raises KeyboardInterrupt here
        return reached(self, step, elapsed_s)

    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    monkeypatch.setattr(loop.Budget, "reached", interrupt_at_step_3)
    try:
        code, _, err = run(["train", "vq", "--dataset", str(dataset.directory), "--out", str(out), "--steps", "6",
                            *VQ_ARGS], capsys)
    finally:
        signal.signal(signal.SIGINT, previous)
    assert code == 130 and "Traceback" not in err
    assert f"t2mjax train vq: interrupted at step 3; its checkpoint is in {out / loop.CHECKPOINT_DIR}; run the same " \
           f"command again to resume" in err, err
    monkeypatch.setattr(loop.Budget, "reached", reached)
    code, out_text, err = run(["train", "vq", "--dataset", str(dataset.directory), "--out", str(out), "--steps", "6",
                               *VQ_ARGS], capsys)
    assert code == 0, err
    logged = [json.loads(line) for line in (out / loop.METRICS_FILE).read_text().splitlines()]
    assert {"resumed_from_step": 3} == {k: v for k, v in logged[3].items() if k == "resumed_from_step"}
    assert [entry["step"] for entry in logged if "loss" in entry] == [1, 2, 3, 4, 5, 6]


# ---------------------------------------------------------------- a damaged dataset


@pytest.fixture(scope="module")
def built(examples_dir, tmp_path_factory):
    return clip_dataset(examples_dir, CLIPS, tmp_path_factory.mktemp("damaged") / "ds").directory


def _damaged(built, tmp_path, damage):
    copy = tmp_path / "ds"
    shutil.copytree(built, copy)
    index = json.loads((copy / "index.json").read_text())
    clip = next(entry for entry in index["clips"] if entry["id"] == CLIPS[1])
    damage(copy, clip)
    return copy, clip


def _truncate(copy, clip):
    path = copy / clip["array"]
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])


def _nan_frame(copy, clip):
    array = np.load(copy / clip["array"])
    array[40, 3] = np.nan
    np.save(copy / clip["array"], array)


def _fewer_frames(copy, clip):
    np.save(copy / clip["array"], np.load(copy / clip["array"])[:-5])


def _pickled(copy, clip):
    np.save(copy / clip["array"], np.array([{"x": 1}], dtype=object), allow_pickle=True)


@pytest.mark.parametrize("damage,message", [
    (_truncate, r"clip '06_root_waypoints': .*\.npy: cannot be read \(.*\); rebuild the dataset"),
    (_nan_frame, r"clip '06_root_waypoints' \(.*\): frame 40 holds NaN or inf \(1 such frames\)"),
    (_fewer_frames, r"clip '06_root_waypoints': .*\.npy: shape \(176, 369\), the index says \(181, 369\)"),
    (_pickled, r"clip '06_root_waypoints': .*\.npy: cannot be read \(.+\); rebuild the dataset"),
    (lambda copy, clip: (copy / "index.json").write_text('{"format": "t2mjax-motion-dataset", "clips": ['),
     r"index.json: not valid JSON \(.*\); rebuild the dataset"),
])
def test_eval_on_a_damaged_dataset_names_the_file_and_clip(built, tmp_path, capsys, damage, message):
    import re

    copy, _ = _damaged(built, tmp_path, damage)
    code, _, err = run(["eval", "--dataset", str(copy), "--cases-only", "--out", str(tmp_path / "out"), "--seeds",
                        "1", "--max-frames", "64", "--quiet"], capsys)
    assert code == 1 and "Traceback" not in err and re.search(message, err), err
    assert "allow_pickle" not in err


# ---------------------------------------------------------------- export into an existing folder


def test_export_refuses_an_existing_folder_and_replaces_it_whole_with_force(tiny_bundle, tmp_path, capsys):
    out = tmp_path / "hlo"
    out.mkdir()
    (out / "stale.stablehlo").write_text("an old export's file")
    argv = ["export", tiny_bundle["bundle"], "--format", "stablehlo", "--out", str(out), "--frame-buckets", "64",
            "--waypoint-buckets", "16"]
    code, _, err = run(argv, capsys)
    assert code == 1 and f"--out {out}: already exists (pass --force to replace it)" in err, err
    assert sorted(p.name for p in out.iterdir()) == ["stale.stablehlo"]
    code, _, err = run(argv + ["--force"], capsys)
    assert code == 0, err
    names = sorted(p.name for p in out.iterdir())
    assert "stale.stablehlo" not in names and "manifest.json" in names and "weights.npz" in names
    assert sorted(p.name for p in tmp_path.iterdir()) == ["hlo"]  # no staging folder left beside it
    (tmp_path / "file").write_text("x")
    code, _, err = run(["export", tiny_bundle["bundle"], "--format", "stablehlo", "--out", str(tmp_path / "file")],
                       capsys)
    assert code == 1 and "is a file; give a folder to create" in err, err


def test_random_bytes_to_convert_get_no_unsafe_advice(tmp_path):
    from convert import torch_io

    noise = tmp_path / "noise.pth"
    noise.write_bytes(np.random.default_rng(1).bytes(4096))
    with pytest.raises(ValueError) as error:
        torch_io.load_checkpoint(str(noise))
    assert str(noise) in str(error.value) and "not a readable PyTorch checkpoint" in str(error.value)
    assert "weights_only" not in str(error.value) and "will likely succeed" not in str(error.value)
