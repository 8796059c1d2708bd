"""The engine system and bundles in `t2mjax eval`: the whole pipeline scored on the benchmark cases (a tiny
bundle of random weights: the figures are meaningless, the plumbing is what is checked), the same figures on
a rerun, a controller fed CLIP caption features from a bundle, and a bundle that does not match."""

import json

import numpy as np
import pytest

from t2mjax import cli
from t2mjax.runtime.engine import Engine
from t2mjax.evaluation import cases as cases_io
from t2mjax.evaluation import runner
from tests.eval_helpers import clip_dataset, tiny_bundle_dir, tiny_controller_dir

BASE = ["--modes", "sparse_trajectory", "--seeds", "1", "--max-frames", "64", "--quiet"]


@pytest.fixture(scope="module")
def setup(examples_dir, tmp_path_factory):
    root = tmp_path_factory.mktemp("eval_engine")
    dataset = clip_dataset(examples_dir, ["02_multi_text_prompt", "07_mixed_constraints"], root / "ds")
    # The dataset's own bones_stats: cheaper than the synthetic stats and of real scale.
    return {"root": root, "dataset": dataset, "bundle": str(tiny_bundle_dir(root / "bundle", dataset.stats()))}


@pytest.mark.slow
def test_engine_rows_are_scored_and_repeat_exactly(setup, capsys, tmp_path):
    argv = ["eval", "--dataset", str(setup["dataset"].directory), "--bundle", setup["bundle"], "--systems",
            "gt,engine", "--no-plots", *BASE]
    assert cli.main([*argv, "--out", str(tmp_path / "a")]) == 0, capsys.readouterr().err
    records = [json.loads(line) for line in (tmp_path / "a" / "records.jsonl").read_text().splitlines()]
    engine = [r for r in records if r["system"] == "engine"]
    assert len(engine) == 2 and {r["system"] for r in records} == {"gt", "engine"}
    for record in engine:
        assert np.isfinite([record[name] for name in ("root_error_cm", "foot_skate_mps", "heading_error_deg")]).all()
        assert 0.0 < record["valid_fraction"] <= 1.0 and len(record["errors_cm"]) == record["constrained_frames"]
    assert "bundle: " in (tmp_path / "a" / "report.md").read_text()
    # Each case draws with its own key (its seed and id): the same command gives the same clips and figures.
    assert cli.main([*argv, "--out", str(tmp_path / "b")]) == 0
    assert (tmp_path / "b" / "records.jsonl").read_bytes() == (tmp_path / "a" / "records.jsonl").read_bytes()


@pytest.mark.slow
def test_a_controller_on_clip_features_reads_them_from_the_bundle(setup):
    engine = Engine.load(setup["bundle"])
    width = engine.captions.width
    matching = runner.load_controller(tiny_controller_dir(setup["root"] / "clip_ctrl", max_frames=64, caption_dim=width,
                                                          meta={"caption_features": {"kind": "clip"}}))
    cases = cases_io.build_cases(setup["dataset"], modes=["single_keyframe"], seeds=1, max_frames=64)
    result = runner.evaluate(cases, setup["dataset"], ["controller"], controller=matching,
                             text_encoder=engine.captions, progress=False)
    assert len(result.records) == 2 and all(np.isfinite(r["root_error_cm"]) for r in result.records)
    wrong = runner.load_controller(tiny_controller_dir(setup["root"] / "wide_ctrl", max_frames=64, caption_dim=512,
                                                       meta={"caption_features": {"kind": "clip"}}))
    with pytest.raises(ValueError, match=f"caption_dim is 512, but the CLIP text tower gives {width}-wide features; "
                                         "the bundle does not match the controller"):
        runner.evaluate(cases, setup["dataset"], ["controller"], controller=wrong, text_encoder=engine.captions,
                        progress=False)

