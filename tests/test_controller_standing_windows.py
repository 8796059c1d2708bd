"""Windows whose body stands in place (the captured corpus' waving and hand-raising takes): their world facing is
whatever the capture had and no waypoint says it, so the controller's held-out heading error leaves them out and
its training does not chase their facing; windows that travel are scored and trained as before."""

import jax.numpy as jnp
import numpy as np
import pytest

from t2mjax.geometry import angles
from t2mjax.controller import Rollout
from t2mjax.testing.configs import tiny_controller
from train import controller_config, losses

T = 40


def _walk(length_m, heading):
    """A straight path [T, 2] of `length_m` in the psi direction `heading`, from the origin."""
    distance = np.linspace(0.0, length_m, T)
    return np.stack([distance * np.cos(heading), distance * np.sin(heading)], -1).astype(np.float32)


def _rollout(path_BT2, facing_BT):
    zeros = jnp.zeros(facing_BT.shape)
    return Rollout(P=jnp.asarray(path_BT2), head=jnp.asarray(facing_BT), delta=zeros, speed=zeros, turn=zeros)


def _batch(path_BT2, facing_BT):
    waypoints = np.zeros((len(path_BT2), 2, 3), np.float32)
    waypoints[:, 1] = [T - 1, *path_BT2[0, -1]]
    return {"path": jnp.asarray(path_BT2), "facing": jnp.asarray(facing_BT), "waypoints": jnp.asarray(waypoints),
            "mask": jnp.ones((len(path_BT2), 2), bool)}


def test_travels_is_the_path_length_against_the_threshold():
    sway = np.stack([0.002 * np.sin(np.arange(T)), np.zeros(T)], -1)  # 2 mm of sway a frame: 5 cm in all
    assert not bool(angles.travels(sway))
    assert bool(angles.travels(_walk(0.3, 1.0))) and not bool(angles.travels(_walk(0.2, 1.0)))
    np.testing.assert_array_equal(angles.travels(np.stack([_walk(2.0, 0.0), sway])), [True, False])


@pytest.mark.slow
def test_a_standing_window_has_no_heading_error_and_a_travelling_one_keeps_it():
    walk, stand = _walk(3.0, 0.5), np.zeros((T, 2), np.float32)
    paths = np.stack([walk, stand])
    predicted = np.full((2, T), 0.5, np.float32)
    gt_facing = np.stack([np.full(T, 0.5 + 0.2), np.full(T, 2.5)]).astype(np.float32)  # 0.2 rad off; arbitrary
    figures = losses.clip_metrics(_rollout(paths, predicted), _batch(paths, gt_facing), T)
    np.testing.assert_allclose(figures["heading_error_deg"][0], np.degrees(0.2), rtol=1e-5)
    assert np.isnan(figures["heading_error_deg"][1])
    np.testing.assert_array_equal(figures["travels"], [True, False])


@pytest.mark.slow
def test_training_ignores_the_facing_of_a_standing_window_only():
    ccfg, tcfg = tiny_controller(), controller_config.TrainConfig(window=T)
    facing = np.zeros((1, T), np.float32)

    def travel_term(path, gt_facing):
        batch = _batch(path[None], np.full((1, T), gt_facing, np.float32))
        return float(losses.loss_terms(_rollout(path[None], facing), batch, ccfg, tcfg, T)["travel"])

    stand = np.zeros((T, 2), np.float32)
    assert travel_term(stand, 0.0) == travel_term(stand, 2.0)  # the capture's facing: nothing to learn
    walk = _walk(3.0, 0.0)
    assert travel_term(walk, 2.0) > travel_term(walk, 0.0) + 1.0  # a travelling body's facing is still trained
