"""Controller training: data, waypoint modes, procedural paths, losses, a few steps, resume."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from t2mjax import components, motion
from t2mjax.controller import Rollout
from t2mjax.testing.configs import tiny_controller
from train import controller as train_ctrl
from train import data, losses, paths, waypoints

TINY = tiny_controller(caption_dim=data.CAPTION_DIM)


def _tiny_train_config(**overrides):
    values = dict(batch_size=4, clip_frames=32, num_eval_paths=4, log_every=1, checkpoint_every=2,
                  eval_every_s=1e9, lr=3e-3)
    values.update(overrides)
    return train_ctrl.TrainConfig(**values)


def test_procedural_paths_follow_their_classes():
    generated = paths.generate_paths(200, 150, seed=0)
    again = paths.generate_paths(200, 150, seed=0)
    np.testing.assert_array_equal(generated["path"], again["path"])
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
        low, high = paths.SPEED_RANGES[name]
        assert speed[chosen].max() <= high + 1e-3
        expected = np.pi if name == "walk backward" else 0.0
        # Facing = travel (+ pi backward) on moving frames, up to the one-frame lag of the discrete step.
        error = np.abs(np.angle(np.exp(1j * (relative[chosen] - expected))))[moving[chosen]]
        assert np.median(error) < 0.02
    still = ~moving
    facing_change = np.abs(np.diff(facing, axis=1))
    assert still.mean() > 0.05  # stops exist
    assert np.any(facing_change[still] > np.radians(2.0))  # turns in place: facing changes while still
    assert np.degrees(facing_change).mean() < 1.2  # GT itself is smooth enough for the jitter target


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
    assert mask.sum() == len(frames)
    with pytest.raises(ValueError, match="unknown waypoint mode"):
        waypoints.sample_frames(rng, T, "everything")


def test_clip_directory_formats(tmp_path):
    rng = np.random.default_rng(0)
    features = rng.normal(size=(30, motion.NUM_FEATURES)).astype(np.float32)
    np.save(tmp_path / "a.npy", features)
    np.save(tmp_path / "a.caption.npy", np.ones(data.CAPTION_DIM, np.float32))
    np.savez(tmp_path / "b.npz", features=features, caption="A person jogs in a circle")
    np.save(tmp_path / "rest.npy", np.zeros((30, 3), np.float32))
    clips, skipped = data.load_clip_dir(tmp_path)
    assert [c["name"] for c in clips] == ["a.npy", "b.npz"] and skipped == ["rest.npy (shape (30, 3), not [T, 369])"]
    np.testing.assert_array_equal(clips[0]["caption_feat"], 1.0)
    np.testing.assert_array_equal(clips[1]["caption_feat"], data.class_feature("jog"))
    np.testing.assert_allclose(clips[0]["path"], features[:, [0, 2]])
    theta = np.arctan2(features[:, 4], features[:, 3])
    np.testing.assert_allclose(np.cos(clips[0]["facing"]), np.cos(np.pi / 2 - theta), atol=1e-5)
    np.savez(tmp_path / "c.npz", features=features)
    with pytest.raises(ValueError, match="no caption feature"):
        data.load_clip_dir(tmp_path)


def test_shared_clip_gives_smoothed_root_and_heading(examples_dir):
    clip = data.load_clip(examples_dir / "06_root_waypoints")
    with np.load(examples_dir / "06_root_waypoints" / "motion.npz") as raw:
        pelvis = raw["posed_joints"][:, 0, [0, 2]]
    assert clip["path"].shape == (len(pelvis), 2)
    assert np.abs(clip["path"] - pelvis).max() < 0.15  # the smoothed root stays near the pelvis
    assert clip["caption_feat"].shape == (data.CAPTION_DIM,)
    assert np.all(np.isfinite(clip["facing"]))


def test_losses_vanish_on_the_ground_truth():
    generated = paths.generate_paths(6, 60, seed=3)
    tcfg = _tiny_train_config(clip_frames=60)
    batch = train_ctrl.assemble(np.random.default_rng(0), generated["path"], generated["facing"],
                                np.zeros((6, data.CAPTION_DIM), np.float32), [0, 0, 1, 0, 0], 60)
    travel, moving = losses.gt_travel(batch["path"], TINY.fps, tcfg.moving_speed)
    step = jnp.linalg.norm(jnp.diff(batch["path"], axis=1), axis=-1)
    out = Rollout(P=batch["path"], head=travel, delta=batch["facing"] - travel,
                  speed=jnp.concatenate([step[:, :1], step], 1), turn=jnp.zeros((6, 60)))
    terms = losses.loss_terms(out, batch, TINY, tcfg, 60)
    assert float(terms["path"]) < 1e-5 and float(terms["waypoint"]) < 1e-5
    assert float(terms["travel"]) < 1e-3
    shifted = out.replace(P=out.P + 0.5)
    assert float(losses.loss_terms(shifted, batch, TINY, tcfg, 60)["path"]) > 0.4


def test_a_few_steps_reduce_the_loss():
    tcfg = _tiny_train_config()
    state = train_ctrl.initial_state(TINY, tcfg)
    train_step = train_ctrl.make_train_step(TINY, tcfg)
    batch = train_ctrl.BatchSource(tcfg).batch(0)
    first = None
    for _ in range(25):
        state, loss, _, _ = train_step(state, batch, jnp.float32(tcfg.lr))
        first = float(loss) if first is None else first
    assert np.isfinite(float(loss)) and float(loss) < 0.9 * first


def test_resume_continues_from_the_saved_step(tmp_path):
    tcfg = _tiny_train_config()
    out = str(tmp_path / "run")
    _, state = train_ctrl.train(out, TINY, tcfg, steps=3, progress=False)
    assert int(state["step"]) == 3
    summary, state = train_ctrl.train(out, TINY, tcfg, steps=5, progress=False)
    assert int(state["step"]) == 5
    records = [json.loads(line) for line in open(tmp_path / "run" / "metrics.jsonl")]
    assert {"resumed_from_step": 3} in records
    steps_logged = [r["step"] for r in records if "loss" in r]
    assert steps_logged == [1, 2, 3, 4, 5]  # the second run did not start over
    assert set(summary) >= {"waypoint_error_m_median", "heading_error_deg_median", "jitter_deg_per_frame_median"}
    exported = components.load(f"{out}/controller", "controller")  # the exported tree is the final one
    cfg, params = exported.config, exported.variables
    assert cfg == TINY
    same = jax.tree_util.tree_map(lambda a, b: np.array_equal(np.asarray(a), np.asarray(b)), params, state["params"])
    assert all(jax.tree_util.tree_leaves(same))
