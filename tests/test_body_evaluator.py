"""The body evaluator: its features ignore the path, FID / diversity / multimodality against closed forms, a tiny
training run shipped as a component, `t2mjax eval --body-evaluator` on labelled clips (the body section, gifs)
and on clips without labels (the path report is written, then a clear error naming the missing labels)."""

import json

import numpy as np
import pytest

from t2mjax import cli
from t2mjax.persistence import components
from t2mjax.geometry import motion
from t2mjax.nn import motion_evaluator
from t2mjax.data import store
from t2mjax.evaluation import body_fidelity, labels as labels_io
from tests.eval_helpers import clip_dataset

CLIPS = ("01_single_text_prompt", "02_multi_text_prompt", "05_root_path", "06_root_waypoints")
# Made-up labels for the shared clips (they have none): two contents, two styles, two clips held out.
LABELS = {"01_single_text_prompt": ("walk", "normal", "train"), "02_multi_text_prompt": ("run", "elderly", "train"),
          "05_root_path": ("walk", "elderly", "test"), "06_root_waypoints": ("run", "normal", "test")}
EVAL = ["--modes", "single_keyframe", "--seeds", "1", "--max-frames", "64", "--systems", "gt", "--quiet",
        "--no-plots"]


@pytest.fixture(scope="module")
def datasets(examples_dir, tmp_path_factory):
    root = tmp_path_factory.mktemp("body_evaluator")
    clip_dataset(examples_dir, CLIPS, root / "plain")
    clip_dataset(examples_dir, CLIPS, root / "labelled")
    index_path = root / "labelled" / store.INDEX_FILE
    index = json.loads(index_path.read_text())
    for clip in index["clips"]:
        content, style, split = LABELS[clip["id"]]
        clip.update(labels={"content": content, "style": style, "take": 1, "actor": "m01"}, split=split)
    index_path.write_text(json.dumps(index))
    return root


@pytest.fixture(scope="module")
def evaluator_dir(datasets):
    from train import motion_evaluator as trainer

    out = datasets / "evaluator"
    trainer.main(["--dataset", str(datasets / "labelled"), "--out", str(out), "--minutes", "5", "--max-steps", "30",
                  "--window", "32", "--batch", "8"])
    return out


@pytest.mark.slow
def test_body_features_do_not_see_the_path(examples_dir):
    """The same body turned and moved elsewhere (a different path) gives the same evaluator input."""
    joints = np.load(examples_dir / "05_root_path" / "motion.npz")["posed_joints"][:40]
    rotations = np.load(examples_dir / "05_root_path" / "motion.npz")["global_rot_mats"][:40]
    features = np.asarray(motion.encode_features(joints, rotations))[None]
    moved = motion.translate_xz(motion.rotate_y(features, np.array([1.1])), np.array([[3.0, -2.0]]))
    a, b = (np.asarray(motion_evaluator.body_features(x)) for x in (features, moved))
    assert a.shape == (1, 40, motion_evaluator.INPUT_DIM)
    np.testing.assert_allclose(a, b, atol=2e-4)
    # The pelvis's ground velocity is taken out of every joint: the pelvis's own relative x, z velocity is 0.
    np.testing.assert_allclose(a[..., motion_evaluator.VELOCITY.start - 5 + np.array([0, 2])], 0.0, atol=1e-6)


def test_fid_diversity_multimodality_against_closed_forms():
    rng = np.random.default_rng(0)
    a = rng.normal([0.0, 0.0, 0.0], [1.0, 2.0, 0.5], size=(20000, 3))
    b = rng.normal([1.0, -1.0, 0.0], [1.0, 1.0, 1.0], size=(20000, 3))
    # Diagonal Gaussians: |mu_a - mu_b|^2 + sum (sigma_a - sigma_b)^2 = 2 + (0 + 1 + 0.25).
    assert body_fidelity.fid(a, b) == pytest.approx(3.25, abs=0.05)
    assert body_fidelity.fid(a, a) == pytest.approx(0.0, abs=1e-6)
    two = np.array([[0.0, 0.0], [3.0, 4.0]])
    assert body_fidelity.diversity(two) == pytest.approx(5.0)  # every pair is the two different rows
    groups = np.array([[0.0, 0.0], [0.0, 1.0], [5.0, 5.0], [5.0, 8.0], [9.0, 9.0]])
    assert body_fidelity.multimodality(groups, ["a", "a", "b", "b", "c"]) == pytest.approx(2.0)  # (1 + 3) / 2


def test_windows_cover_the_clip_and_pad_a_short_one():
    clip = np.arange(10 * 369, dtype=np.float32).reshape(10, 369)
    cut = labels_io.windows(clip, 4)
    assert [int(w[0, 0] // 369) for w in cut] == [0, 2, 4, 6]  # the last one ends at the clip's end
    short = labels_io.windows(clip[:3], 4)
    assert short.shape == (1, 4, 369) and np.array_equal(short[0, 3], clip[2])


@pytest.mark.slow  # trains an evaluator
def test_trained_component_records_its_held_out_accuracy(evaluator_dir):
    component = components.load(evaluator_dir, kind="motion_evaluator")
    assert component.config.contents == ("walk", "run") and component.config.styles == ("elderly", "normal")
    held = component.meta["held_out"]
    assert held["clips_count"] == 2 and 0.0 <= held["clips"]["content"] <= 1.0
    assert component.meta["trained"]["steps"] == 30
    np.testing.assert_array_less(0.0, np.asarray(component.variables["stats"]["std"]))


@pytest.mark.slow  # trains an evaluator
def test_eval_reports_body_fidelity_and_gifs(datasets, evaluator_dir, capsys):
    out = datasets / "eval_labelled"
    code = cli.main(["eval", "--dataset", str(datasets / "labelled"), "--out", str(out), *EVAL,
                     "--body-evaluator", str(evaluator_dir), "--gifs", "1"])
    capsys.readouterr()
    assert code == 0
    text = (out / "report.md").read_text()
    assert "## Body fidelity (trained evaluator)" in text and "FID floor" in text
    body = json.loads((out / "summary.json").read_text())["body"]
    assert body["gt"]["cases"] == 4 and 0.0 <= body["gt"]["content_accuracy"] <= 1.0
    assert body["ground truth: held-out clips (test)"]["fid"] == pytest.approx(0.0, abs=1e-3)  # the same set
    assert body["ground truth: training clips (train)"]["fid"] > 0.0
    assert len(list((out / "gifs").glob("*.gif"))) == 1 and "![" in text


@pytest.mark.slow  # trains an evaluator
def test_eval_without_labels_runs_the_path_metrics_then_names_what_is_missing(datasets, evaluator_dir, capsys):
    out = datasets / "eval_plain"
    code = cli.main(["eval", "--dataset", str(datasets / "plain"), "--out", str(out), *EVAL,
                     "--body-evaluator", str(evaluator_dir)])
    err = capsys.readouterr().err
    assert code == 1
    assert "4 of 4 clips have no labels ['content', 'style']" in err and "'05_root_path' (no content or style)" in err
    text = (out / "report.md").read_text()
    assert "root err cm" in text and "Not run: dataset" in text  # the path table is there, then the reason
    assert len((out / "records.jsonl").read_text().splitlines()) == 4


@pytest.mark.slow
def test_per_cell_takes_at_most_n_clips_of_each_cell(datasets):
    labelled = store.MotionDataset(datasets / "labelled")
    assert labels_io.clips_per_cell(labelled, "test", 1) == ["05_root_path", "06_root_waypoints"]
    with pytest.raises(ValueError, match=r"clips have no labels .* --per-cell needs a content and a style label"):
        labels_io.clips_per_cell(store.MotionDataset(datasets / "plain"), None, 1)
