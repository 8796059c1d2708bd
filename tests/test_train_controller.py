"""Controller training: waypoint modes, procedural paths, losses, mixed batches, a short run with resume and export."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from t2mjax.text import caption_features
from t2mjax.persistence import components
from t2mjax.controller import Rollout
from t2mjax.testing.configs import tiny_controller
from tests import body_data
from train import controller as train_ctrl
from train import controller_batches, controller_captions, data, holdout, loop, losses, paths, waypoints
from train.controller_config import TrainConfig

WINDOW = 24
TINY = tiny_controller(caption_dim=caption_features.CLASS_DIM, max_waypoints=WINDOW)


def _tcfg(**overrides):
    return TrainConfig(**{**dict(batch_size=4, window=WINDOW, real_share=0.5, num_eval_paths=4, real_stride=8,
                                 lr=3e-3), **overrides})


@pytest.fixture(scope="module")
def dataset_dir(tmp_path_factory):
    return body_data.build_dataset(tmp_path_factory.mktemp("ctrl")).directory


def test_procedural_paths_follow_their_classes():
    generated = paths.generate_paths(200, 150, seed=0)
    np.testing.assert_array_equal(generated["path"], paths.generate_paths(200, 150, seed=0)["path"])
    path, facing, classes = generated["path"], generated["facing"], generated["caption_class"]
    np.testing.assert_allclose(path[:, 0], 0.0, atol=1e-6)
    step = np.diff(path, axis=1)
    speed = np.linalg.norm(step, axis=-1) * paths.FPS
    travel = np.arctan2(step[..., 1], step[..., 0])
    moving = speed > 0.3
    relative = np.angle(np.exp(1j * (facing[:, 1:] - travel)))
    for index, name in enumerate(paths.CAPTION_CLASSES):
        chosen = classes == index
        assert chosen.any()
        assert speed[chosen].max() <= paths.SPEED_RANGES[name][1] + 1e-3
        expected = np.pi if name == "walk backward" else 0.0
        error = np.abs(np.angle(np.exp(1j * (relative[chosen] - expected))))[moving[chosen]]
        assert np.median(error) < 0.02  # facing = travel (+ pi backward), up to the one-frame lag of the step


@pytest.mark.parametrize("mode", waypoints.MODES)
def test_waypoint_modes(mode):
    rng = np.random.default_rng(0)
    T = 150
    frames = waypoints.sample_frames(rng, T, mode)
    assert frames[0] == 0 and np.all(np.diff(frames) > 0) and frames[-1] <= T - 1
    if mode == "single_keyframe":
        assert len(frames) == 2 and frames[1] >= T // 2
    elif mode == "multi_keyframe":
        assert 3 <= len(frames) <= 5
    elif mode == "sparse_trajectory":
        assert frames[-1] == T - 1 and 20 <= frames[1] <= 45
    elif mode == "dense_trajectory":
        assert frames[-1] == T - 1 and 4 <= frames[1] <= 10
    else:
        np.testing.assert_array_equal(frames, np.arange(T))
    path = np.random.default_rng(1).normal(size=(T, 2)).astype(np.float32)
    rows, mask = waypoints.waypoints_from_path(path, frames, T)
    np.testing.assert_array_equal(rows[mask, 1:], path[frames])
    with pytest.raises(ValueError, match="unknown waypoint mode"):
        waypoints.sample_frames(rng, T, "everything")


@pytest.mark.slow
def test_losses_vanish_on_the_ground_truth():
    generated = paths.generate_paths(6, 60, seed=3)
    tcfg = _tcfg(window=60)
    wps, mask, _ = waypoints.sample_batch(np.random.default_rng(0), generated["path"], [0, 0, 1, 0, 0], 60)
    batch = {"path": jnp.asarray(generated["path"]), "facing": jnp.asarray(generated["facing"]),
             "waypoints": jnp.asarray(wps), "mask": jnp.asarray(mask)}
    travel, _ = losses.gt_travel(batch["path"], TINY.fps, tcfg.moving_speed)
    step = jnp.linalg.norm(jnp.diff(batch["path"], axis=1), axis=-1)
    out = Rollout(P=batch["path"], head=travel, delta=batch["facing"] - travel,
                  speed=jnp.concatenate([step[:, :1], step], 1), turn=jnp.zeros((6, 60)))
    terms = losses.loss_terms(out, batch, TINY, tcfg, 60)
    assert float(terms["path"]) < 1e-5 and float(terms["waypoint"]) < 1e-5 and float(terms["travel"]) < 1e-3
    assert float(losses.loss_terms(out.replace(P=out.P + 0.5), batch, TINY, tcfg, 60)["path"]) > 0.4


def test_turn_keeps_facing_along_the_turned_path():
    path = np.stack([np.linspace(0, 1, 5), np.zeros(5)], -1)[None].astype(np.float32)
    turned, facing = controller_batches.turn(path, np.zeros((1, 5), np.float32), np.array([np.pi / 2]))
    np.testing.assert_allclose(turned[0, -1], [0.0, 1.0], atol=1e-6)  # +X turned a quarter is +Z (psi = pi/2)
    np.testing.assert_allclose(facing, np.pi / 2)


@pytest.mark.slow
def test_mixed_batches_hold_real_rows_and_resume(dataset_dir):
    tcfg = _tcfg(weight_body_skate=1.0)
    dataset, _ = holdout.open_dataset(dataset_dir, ["clip3"])
    texts = controller_batches.training_captions(dataset, holdout.TRAIN)
    assert body_data.caption(3) not in texts and body_data.caption(0) in texts
    table = controller_captions.build("seeded", texts, 512)
    batches = controller_batches.MixedBatches(tcfg, table, 0, dataset, holdout.TRAIN)
    first = next(batches)
    assert first["body"].shape == (4, WINDOW, 369) and first["caption"].shape == (4, 512)
    np.testing.assert_array_equal(first["is_real"], [False, False, True, True])
    state = batches.get_state()
    second = next(batches)
    again = controller_batches.MixedBatches(tcfg, table, 0, dataset, holdout.TRAIN)
    again.set_state(state)
    for name, value in next(again).items():
        np.testing.assert_array_equal(value, second[name], err_msg=name)
    # A real row's path is its body's own root, turned about the start by the row's angle.
    body_P = first["body"][2, :, [0, 2]].T
    body_P = body_P - body_P[:1]
    np.testing.assert_allclose(np.linalg.norm(first["path"][2], axis=-1), np.linalg.norm(body_P, axis=-1), atol=1e-5)


@pytest.mark.slow
def test_errors_are_clear(dataset_dir, monkeypatch):
    with pytest.raises(ValueError, match="caption_dim is 64.*512 wide"):
        controller_captions.build("class", ["a person walks"], 64)
    dataset, _ = holdout.open_dataset(dataset_dir, ["clip3"])
    with pytest.raises(ValueError, match="at least window = 100 frames .*longest has 64"):
        data.long_enough(dataset, holdout.TRAIN, 100)
    from t2mjax.text import clip
    from t2mjax.text.captions import CaptionEncoder
    from t2mjax.testing.configs import tiny_clip

    encoder = CaptionEncoder(clip.init(jax.random.PRNGKey(0), tiny_clip()), tiny_clip())  # 32 wide
    monkeypatch.setattr(controller_captions, "clip_encoder", lambda bundle_dir: encoder)
    with pytest.raises(ValueError, match="CLIP text tower gives 32-wide features; the bundle does not match"):
        controller_captions.build("clip", ["a person walks"], 16, bundle_dir="some-bundle")


@pytest.mark.slow  # trains and exports
def test_a_short_run_resumes_and_exports(dataset_dir, tmp_path):
    # A schedule of its own length, so a longer budget resumes the same run; 12 procedural evaluation paths,
    # as many as clip3's held-out windows (6 and 6 mirrored), so both evaluation sets share one compile.
    tcfg = _tcfg(decay_steps=6, num_eval_paths=12)
    out = tmp_path / "run"
    common = dict(dataset_dir=dataset_dir, held_out=["clip3"], caption_kind="class", log_every=1, checkpoint_every=2,
                  progress=False)
    first, _ = train_ctrl.train(str(out), TINY, tcfg, loop.Budget(steps=3), **common)
    assert first.step == 3
    result, component = train_ctrl.train(str(out), TINY, tcfg, loop.Budget(steps=6), **common)
    assert result.resumed_from == 3 and result.step == 6
    records = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in records if "loss" in r] == [1, 2, 3, 4, 5, 6]
    assert set(result.eval_metrics) >= {"procedural/heading_error_deg_median", "held_out/waypoint_error_m_median"}
    exported = components.load(str(out / "controller"), "controller")
    assert exported.config == TINY and exported.meta["caption_features"] == {"kind": "class"}
    assert exported.meta["split"]["held_out"] == ["clip3", "clip3@mirror"] or \
        all("clip3" in clip_id for clip_id in exported.meta["split"]["held_out"])
    final = loop.host_state(result.state)["params"]
    same = jax.tree_util.tree_map(lambda a, b: np.array_equal(np.asarray(a), np.asarray(b)), exported.variables, final)
    assert all(jax.tree_util.tree_leaves(same))
    losses_seen = [r["loss"] for r in records if "loss" in r]
    assert all(np.isfinite(losses_seen))
