"""`t2mjax eval --refine-steps`: the engine's clips also scored after Engine.refine, with and without the
cleanup (a tiny bundle of random weights: the plumbing is what is checked, not the figures)."""

import numpy as np
import pytest

from t2mjax.runtime.engine import Engine
from t2mjax.evaluation import cases as cases_io
from t2mjax.evaluation import runner
from tests.eval_helpers import clip_dataset, tiny_bundle_dir


@pytest.fixture(scope="module")
def setup(examples_dir, tmp_path_factory):
    root = tmp_path_factory.mktemp("eval_refine")
    dataset = clip_dataset(examples_dir, ["02_multi_text_prompt", "07_mixed_constraints"], root / "ds")
    engine = Engine.load(str(tiny_bundle_dir(root / "bundle", dataset.stats())))
    cases = cases_io.build_cases(dataset, modes=["sparse_trajectory"], seeds=1, max_frames=64)
    return dataset, engine, cases


@pytest.mark.slow
def test_refined_variants_are_scored_beside_the_engine(setup):
    dataset, engine, cases = setup
    result = runner.evaluate(cases, dataset, ["engine"], engine=engine, cleanup=True, refine_steps=5, progress=False)
    assert result.variants == ["engine", "engine+cleanup", "engine+refine", "engine+refine+cleanup"]
    by = {variant: [r for r in result.records if r["system"] == variant] for variant in result.variants}
    assert all(len(rows) == len(cases) for rows in by.values())
    for plain, refined, both in zip(by["engine"], by["engine+refine"], by["engine+refine+cleanup"]):
        assert plain["id"] == refined["id"] == both["id"]
        assert refined["valid_fraction"] == plain["valid_fraction"]  # refinement keeps valid_len
        assert np.isfinite([refined[k] for k in ("root_error_cm", "foot_skate_from_height_mps", "jitter_deg_per_frame")]).all()
        # The cleanup never moves the root's x, z: the refined path's figures stay.
        assert both["waypoint_error_cm"] == pytest.approx(refined["waypoint_error_cm"], abs=1e-4)
    assert set(result.seconds) == set(result.variants)


@pytest.mark.slow
def test_refine_steps_need_the_engine(setup):
    dataset, engine, cases = setup
    with pytest.raises(ValueError, match="refine_steps: 5 refines the engine's clips; add engine"):
        runner.evaluate(cases, dataset, ["gt"], engine=engine, refine_steps=5, progress=False)
