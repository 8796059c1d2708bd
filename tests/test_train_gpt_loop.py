"""The body GPT's trainer (train/gpt.py): tokenised once by a trained VQ, the loss goes down, a resumed run ends
where an uninterrupted one does, the export loads with its caption features recorded, mismatches are refused."""

import jax
import numpy as np
import pytest

from t2mjax.persistence import assemble, components
from t2mjax.text import captions
from t2mjax import gpt
from t2mjax.runtime import pipeline
from tests import body_data
from t2mjax.text.caption_features import CLASS_DIM
from train import controller_captions, loop, optim
from train import gpt as train_gpt
from train import vq as train_vq

# Slow tier: training loops.
pytestmark = pytest.mark.slow

VQ_OPTIM = optim.OptimConfig(lr=3e-3, b1=0.9, b2=0.99, weight_decay=0.0)
FAST = optim.OptimConfig(lr=3e-3, b1=0.5, b2=0.9, weight_decay=1e-6, milestones=(8,), gamma=0.5)
FIT_STEPS = 120


@pytest.fixture(scope="module")
def trained_vq(tmp_path_factory):
    root = tmp_path_factory.mktemp("gpt-data")
    dataset = body_data.build_dataset(root)
    _, saved = train_vq.train(root / "vq-run", dataset.directory, sizes=body_data.VQ_SIZES,
                              recipe=body_data.VQ_RECIPE, optim=VQ_OPTIM, budget=loop.Budget(steps=3),
                              progress=False)
    return dataset, saved.path


def _train(out, trained_vq, steps, recipe=body_data.GPT_RECIPE, **options):
    dataset, vq_dir = trained_vq
    return train_gpt.train(out, dataset.directory, vq_dir, sizes=body_data.GPT_SIZES, recipe=recipe, optim=FAST,
                           budget=loop.Budget(steps=steps), log_every=1, progress=False, **options)


@pytest.fixture(scope="module")
def runs(trained_vq, tmp_path_factory):
    root = tmp_path_factory.mktemp("gpt-runs")
    whole, saved = _train(root / "whole", trained_vq, 14)
    _train(root / "split", trained_vq, 6)
    resumed, _ = _train(root / "split", trained_vq, 14)
    return {"root": root, "whole": whole, "resumed": resumed, "saved": saved}


@pytest.fixture(scope="module")
def fit(trained_vq, tmp_path_factory):
    """A memorising run: no corruption, no caption dropout, FIT_STEPS steps."""
    out = tmp_path_factory.mktemp("gpt-fit") / "fit"
    result, _ = _train(out, trained_vq, FIT_STEPS, recipe={**body_data.GPT_RECIPE, "pkeep": 1.0, "caption_drop": 0.0})
    return out, result


def test_a_few_steps_lower_the_loss(fit):
    logged = body_data.metrics(fit[0])
    first, last = np.mean([logged[s]["loss"] for s in (1, 2)]), np.mean([logged[s]["loss"] for s in range(FIT_STEPS - 2, FIT_STEPS + 1)])
    assert last < 0.85 * first, (first, last)


def test_a_resumed_run_reaches_the_uninterrupted_parameters(runs):
    assert runs["resumed"].resumed_from == 6 and runs["resumed"].step == 14
    want = jax.tree_util.tree_leaves(jax.tree_util.tree_map(np.asarray, runs["whole"].state))
    got = jax.tree_util.tree_leaves(jax.tree_util.tree_map(np.asarray, runs["resumed"].state))
    assert len(want) == len(got)
    for expected, actual in zip(want, got):
        np.testing.assert_allclose(actual, expected, atol=1e-6, rtol=0)
    whole, split = body_data.metrics(runs["root"] / "whole"), body_data.metrics(runs["root"] / "split")
    for step in range(7, 15):
        np.testing.assert_allclose(split[step]["loss"], whole[step]["loss"], rtol=1e-6, atol=0)


def test_the_export_records_its_vq_and_seeded_captions(runs, trained_vq):
    dataset, vq_dir = trained_vq
    saved = components.load(runs["saved"].path, kind="gpt")
    vq_cfg = components.load(vq_dir, kind="vq").config
    assert saved.config.num_vq == vq_cfg.nb_code and saved.config.clip_dim == CLASS_DIM
    expected = sorted(body_data.caption(i) for i in range(body_data.CLIPS))
    assert saved.meta["caption_features"] == {"kind": "seeded", "captions": expected}
    assert saved.meta["vq_digest"] == assemble.component_digest(vq_dir)
    assert saved.meta["train"]["objective"]["windowed"] is True
    assert saved.meta["train"]["objective"]["window"] == pipeline.sampler_window(saved.config)
    for name in ("train_token_accuracy", "train_loss"):
        assert np.isfinite(saved.meta["eval"][name])
    cond = captions.seeded_feature(expected[0])[None]
    logits = gpt.logits(saved.variables, saved.config, cond, np.zeros((1, 3), np.int32))
    assert logits.shape == (1, 4, saved.config.num_vq + 1)
    cached = np.load(runs["root"] / "whole" / controller_captions.CACHE)
    np.testing.assert_array_equal(cached["features"][0], captions.seeded_feature(str(cached["texts"][0])))


def test_training_accuracy_is_measured_on_uncorrupted_windows(fit):
    """The memorising run: accuracy on the training windows climbs well above chance (1 / (codes + 1))."""
    result = fit[1]
    assert result.eval_metrics["train_token_accuracy"] > 0.3
    assert result.eval_metrics["train_token_accuracy"] > 5 / (body_data.VQ_SIZES["nb_code"] + 1)


def test_tokenising_with_other_stats_than_the_vqs_is_refused(trained_vq, tmp_path):
    dataset, vq_dir = trained_vq
    with pytest.raises(ValueError, match="not the stats the VQ .* was trained with"):
        _train(tmp_path / "other", trained_vq, 1, stats_dir=str(dataset.directory / "bones_stats"))


def test_clip_features_need_a_bundle_with_a_text_tower(trained_vq, tmp_path):
    with pytest.raises(ValueError, match="'clip' needs --bundle"):
        _train(tmp_path / "clip", trained_vq, 1, caption_kind="clip")
    with pytest.raises(SystemExit):
        train_gpt.main(["--dataset", "x", "--vq", "y", "--out", str(tmp_path / "z"), "--steps", "1",
                        "--caption-features", "clip"])
