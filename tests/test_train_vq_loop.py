"""The VQ trainer's loop (train/vq.py, train/loop.py): the loss goes down, a run stopped half-way and resumed
ends where an uninterrupted one does, the export loads, held-out clips and bad options are handled."""

import jax
import numpy as np
import pytest

from t2mjax.persistence import assemble, components
from t2mjax import cli, vq
from tests import body_data
from train import loop, optim, vq_features
from train import vq as train_vq

# Slow tier: training loops. The loss-drop figure was calibrated on users' compile options.
pytestmark = [pytest.mark.slow, pytest.mark.usefixtures("users_compile_options")]

FAST = optim.OptimConfig(lr=1e-2, b1=0.9, b2=0.99, weight_decay=0.0, warm_up_iter=3, milestones=(30,), gamma=0.5)
STEPS, HALF = 40, 20


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    return body_data.build_dataset(tmp_path_factory.mktemp("vq-data"))


def _train(out, dataset, steps, **options):
    return train_vq.train(out, dataset.directory, sizes=body_data.VQ_SIZES, recipe=body_data.VQ_RECIPE, optim=FAST,
                          budget=loop.Budget(steps=steps), log_every=1, progress=False, **options)


@pytest.fixture(scope="module")
def runs(dataset, tmp_path_factory):
    """An uninterrupted run of STEPS steps, and one stopped after HALF steps, then resumed to STEPS."""
    root = tmp_path_factory.mktemp("vq-runs")
    whole, whole_saved = _train(root / "whole", dataset, STEPS)
    _train(root / "split", dataset, HALF)
    resumed, resumed_saved = _train(root / "split", dataset, STEPS)
    return {"root": root, "whole": whole, "resumed": resumed, "whole_saved": whole_saved,
            "resumed_saved": resumed_saved}


def test_a_few_steps_lower_the_loss(runs):
    logged = body_data.metrics(runs["root"] / "whole")
    assert sorted(logged) == list(range(1, STEPS + 1))
    # Means over 5 steps: each step draws other windows, so single losses scatter by about +-15%.
    first = np.mean([logged[step]["loss"] for step in range(1, 6)])
    last = np.mean([logged[step]["loss"] for step in range(STEPS - 4, STEPS + 1)])
    assert last < 0.9 * first, (first, last)


def test_a_resumed_run_reaches_the_uninterrupted_parameters(runs):
    assert runs["resumed"].resumed_from == HALF and runs["resumed"].step == runs["whole"].step == STEPS
    want_tree = jax.tree_util.tree_map(np.asarray, runs["whole"].state)
    got = jax.tree_util.tree_map(np.asarray, runs["resumed"].state)
    assert jax.tree_util.tree_structure(want_tree) == jax.tree_util.tree_structure(got)
    for want, have in zip(jax.tree_util.tree_leaves(want_tree), jax.tree_util.tree_leaves(got)):
        np.testing.assert_allclose(have, want, atol=1e-6, rtol=0)
    # The same batches: the steps after the restart logged the same losses in both runs.
    whole, split = body_data.metrics(runs["root"] / "whole"), body_data.metrics(runs["root"] / "split")
    for step in range(HALF + 1, STEPS + 1):
        np.testing.assert_allclose(split[step]["loss"], whole[step]["loss"], rtol=1e-6, atol=0)


def test_the_export_loads_with_its_stats_and_encodes_a_clip(runs, dataset):
    saved = components.load(runs["whole_saved"].path, kind="vq")
    stats = assemble.read_stats(runs["root"] / "whole" / "stats")
    assert saved.meta["stats_digest"] == assemble.stats_digest(stats)
    assert saved.meta["root_mode"] == "delta" == vq_features.stats_mode(stats)
    assert saved.meta["steps"] == STEPS and "train_mpjpe_cm" in saved.meta["eval"]
    assert set(saved.variables["vq_stats"]) == {"codebook"}
    np.testing.assert_array_equal(saved.variables["params"]["decoder"]["model_0"]["kernel"],
                                  np.asarray(runs["whole"].state["params"]["decoder"]["model_0"]["kernel"]))
    x_1TA = vq_features.model_input(dataset.features(0), stats, "delta")[None]
    ids = vq.encode(saved.variables, saved.config, x_1TA)
    assert ids.shape == (1, body_data.FRAMES // 4) and int(ids.max()) < saved.config.nb_code
    assert vq.decode(saved.variables, saved.config, ids).shape == x_1TA.shape


def test_held_out_clips_and_their_mirrors_leave_training(dataset, tmp_path):
    _, saved = _train(tmp_path / "held", dataset, 2, held_out=("clip1",))
    split = saved.meta["split"]
    assert sorted(split["held_out"]) == ["src/clip1", "src/clip1@mirror"]
    assert "src/clip1" not in split["train"] and len(split["train"]) == 2 * body_data.CLIPS - 2
    assert saved.meta["eval"]["held_out_clips"] == 2 and saved.meta["eval"]["train_clips"] == 6
    with pytest.raises(ValueError, match="held_out: 'clip9' names no clip"):
        _train(tmp_path / "bad", dataset, 2, held_out=("clip9",))


def test_a_resume_with_other_sizes_is_refused(dataset, tmp_path):
    _train(tmp_path / "run", dataset, 1)
    with pytest.raises(ValueError, match="started with other settings .*vq"):
        train_vq.train(tmp_path / "run", dataset.directory, sizes={**body_data.VQ_SIZES, "width": 24},
                       recipe=body_data.VQ_RECIPE, optim=FAST, budget=loop.Budget(steps=2), progress=False)


def test_the_command_line_checks_its_options(dataset, tmp_path, capsys):
    with pytest.raises(SystemExit):
        cli.main(["train", "vq", "--dataset", str(dataset.directory), "--out", str(tmp_path / "x")])
    assert "give --minutes and/or --steps" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        train_vq.main(["--dataset", str(dataset.directory), "--out", str(tmp_path / "x"), "--steps", "1",
                       "--decay-steps", "5,x"])
    assert "--decay-steps" in capsys.readouterr().err
    code = train_vq.main(["--dataset", str(dataset.directory), "--out", str(tmp_path / "x"), "--steps", "1",
                          "--window", "18"])
    assert code == 1 and "window: 18 frames must be a multiple of 4" in capsys.readouterr().err
