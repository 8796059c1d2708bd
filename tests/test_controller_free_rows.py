"""Free rows of the controller's training (only the start given, so the caption sets the pace), and the rollout's
per-row start heading: a NaN keeps the heading its waypoints give."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from t2mjax import controller as ctrl
from t2mjax.controller import Rollout
from t2mjax.text import caption_features
from t2mjax.testing.configs import tiny_controller
from tests import body_data
from train import controller_batches, controller_captions, holdout, losses, waypoints
from train.controller_config import TrainConfig

WINDOW = 24
TINY = tiny_controller(caption_dim=caption_features.CLASS_DIM, max_waypoints=WINDOW)


def test_start_heading_points_at_the_first_far_point_or_keeps_the_facing():
    T = 10
    walk = np.stack([np.zeros(T), np.linspace(0.0, 0.9, T)], -1)  # along +z: psi = pi / 2
    stand = np.full((T, 2), 0.3)  # never 0.2 m from its start
    facing = np.array([[0.0] * T, [1.25] * T])
    heading = waypoints.start_heading(np.stack([walk, stand]).astype(np.float32), facing)
    np.testing.assert_allclose(heading, [np.pi / 2, 1.25], atol=1e-6)
    # The first point at least FREE_LOOKAHEAD_M away decides, not the end: a path that bends later.
    bend = np.array([[0, 0], [0.1, 0], [0.25, 0], [0.25, 2.0]], np.float32)[None]
    np.testing.assert_allclose(waypoints.start_heading(bend, np.zeros((1, 4))), [0.0], atol=1e-6)


def test_start_only_keeps_one_waypoint_at_frame_zero_for_the_chosen_rows():
    path = np.arange(2 * 5 * 2, dtype=np.float32).reshape(2, 5, 2)
    wps, mask = waypoints.waypoints_from_path(path[0], [0, 2, 4], 5)
    wps, mask = np.stack([wps, wps]), np.stack([mask, mask])
    cut, cut_mask = waypoints.start_only(wps, mask, path, np.array([False, True]))
    np.testing.assert_array_equal(cut[0], wps[0])
    np.testing.assert_array_equal(cut_mask[0], mask[0])
    np.testing.assert_array_equal(cut_mask[1], [True, False, False, False, False])
    np.testing.assert_array_equal(cut[1, 0], [0.0, *path[1, 0]])
    assert not cut[1, 1:].any() and mask[1].sum() == 3  # the input is not changed


def test_a_nan_start_heading_keeps_the_derived_one():
    params = ctrl.init(jax.random.PRNGKey(0), TINY)
    caption = jnp.zeros((2, TINY.caption_dim))
    wps = jnp.array([[[0, 0, 0], [10, 0, 2.0]], [[0, 0, 0], [10, 2.0, 0]]], jnp.float32)
    mask = jnp.ones((2, 2), bool)
    derived = ctrl.rollout(params, TINY, caption, wps, mask, 12, num_steps=12)
    mixed = ctrl.rollout(params, TINY, caption, wps, mask, 12, num_steps=12, start_heading_B=jnp.array([jnp.nan, 3.0]))
    np.testing.assert_allclose(mixed.head[0], derived.head[0], atol=1e-6)
    given = ctrl.rollout(params, TINY, caption, wps, mask, 12, num_steps=12, start_heading_B=jnp.array([1.0, 3.0]))
    np.testing.assert_allclose(mixed.head[1], given.head[1], atol=1e-6)
    assert not np.allclose(mixed.head[1], derived.head[1], atol=1e-3)


def test_a_free_row_follows_the_gt_to_the_end_and_is_not_asked_to_arrive():
    T = 30
    walk = np.stack([np.linspace(0.0, 1.5, T), np.zeros(T)], -1)[None].astype(np.float32)  # 1.5 m/s at 30 fps
    wps, mask = waypoints.start_only(*[x[None] for x in waypoints.waypoints_from_path(walk[0], [0, 29], T)], walk,
                                     np.array([True]))
    batch = {"path": jnp.asarray(walk), "facing": jnp.zeros((1, T)), "waypoints": jnp.asarray(wps),
             "mask": jnp.asarray(mask)}
    tcfg = TrainConfig(window=T)
    stands = Rollout(P=jnp.zeros((1, T, 2)), head=jnp.zeros((1, T)), delta=jnp.zeros((1, T)),
                     speed=jnp.zeros((1, T)), turn=jnp.zeros((1, T)))
    step = 1.5 / (T - 1)
    walks = stands.replace(P=jnp.asarray(walk), speed=jnp.full((1, T), step))
    free = dict(batch, free=jnp.array([True]))
    # Free: standing is wrong (the GT walks on), walking is right; the arrival term is silent either way.
    assert float(losses.loss_terms(stands, free, TINY, tcfg, T)["path"]) > 0.5
    assert float(losses.loss_terms(walks, free, TINY, tcfg, T)["path"]) < 1e-6
    assert float(losses.loss_terms(walks, free, TINY, tcfg, T)["arrive"]) == 0.0
    # Without the flag the single frame-0 waypoint asks the rollout to stay where it started.
    assert float(losses.loss_terms(walks, batch, TINY, tcfg, T)["arrive"]) > 1.0


@pytest.mark.slow
def test_free_rows_are_real_rows_with_their_start_and_heading(tmp_path):
    dataset, _ = holdout.open_dataset(body_data.build_dataset(tmp_path).directory, ["clip3"])
    table = controller_captions.build("seeded", controller_batches.training_captions(dataset, holdout.TRAIN), 512)
    tcfg = TrainConfig(batch_size=6, window=WINDOW, real_share=0.5, num_eval_paths=4, real_stride=8)
    plain = next(controller_batches.MixedBatches(tcfg, table, 0, dataset, holdout.TRAIN))
    assert not plain["free"].any() and np.isnan(plain["start_heading"]).all()
    free = next(controller_batches.MixedBatches(TrainConfig(**{**tcfg.to_dict(), "free_share": 1.0}), table, 0,
                                                dataset, holdout.TRAIN))
    np.testing.assert_array_equal(free["free"], free["is_real"])
    for name in ("path", "facing", "caption"):  # the free draw comes last: the rest of the batch is unchanged
        np.testing.assert_array_equal(free[name], plain[name], err_msg=name)
    np.testing.assert_array_equal(free["mask"][~free["free"]], plain["mask"][~plain["is_real"]])
    assert (free["mask"][free["free"]].sum(axis=1) == 1).all() and not free["waypoints"][free["free"], 0, 0].any()
    np.testing.assert_allclose(free["start_heading"][free["free"]],
                               waypoints.start_heading(free["path"], free["facing"])[free["free"]])
    assert np.isnan(free["start_heading"][~free["free"]]).all()


def test_free_pace_makes_the_prior_neutral_only_when_no_waypoint_follows_the_start():
    standing, free = TINY, dataclasses.replace(TINY, free_pace=True)
    params = ctrl.init(jax.random.PRNGKey(1), standing)
    caption = jnp.zeros((2, TINY.caption_dim))
    wps = jnp.array([[[0, 0, 0], [0, 0, 0]], [[0, 0, 0], [20, 0.5, 0.5]]], jnp.float32)
    mask = jnp.array([[True, False], [True, True]])
    stands = ctrl.rollout(params, standing, caption, wps, mask, 30, num_steps=30)
    paces = ctrl.rollout(params, free, caption, wps, mask, 30, num_steps=30)
    np.testing.assert_allclose(paces.P[1], stands.P[1], atol=1e-6)  # a waypoint to pursue: the same rollout
    assert float(jnp.sum(stands.speed[0])) < 0.05  # the standing prior: about 1e-3 speed_scale a frame
    # softplus(o0) * speed_scale a frame: o0 alone sets it, here the untrained head's.
    np.testing.assert_allclose(paces.speed[0], TINY.speed_scale * jax.nn.softplus(
        _head_out(params, free, caption, wps, mask)), rtol=1e-5)


def _head_out(params, cfg, caption, wps, mask):
    """o0 of each frame of row 0, recomputed from the rollout's own step with a zero speed prior."""
    def no_prior(cfg_, relative, open_):
        return jnp.zeros(open_.shape[:1]), jnp.zeros(open_.shape[:1])

    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(ctrl, "pursuit_prior", no_prior)
        plain = ctrl.rollout(params, dataclasses.replace(cfg, free_pace=False), caption, wps, mask, 30, num_steps=30)
    return jnp.log(jnp.expm1(plain.speed[0] / cfg.speed_scale))
