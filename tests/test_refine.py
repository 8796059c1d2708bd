"""Refinement through the recompose (t2mjax.runtime.refine) on shared clips put on paths their bodies did not walk: no
change at zero offsets (against warp.recompose), lower loss and skate, batch independence, a monotone timing,
check_grads through one step in float64, finite results on degenerate inputs, one compilation."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads

from t2mjax.geometry import motion
from t2mjax.runtime import objectives, refine
from t2mjax import warp
from tests.compile_events import counting_compiles
from tests.skate_cases import load_clips, scaled_path_controls

FRAMES = 60


def _placement(bodies, controls, waypoint_frames=(0, 30, 59)):
    """Placement of bodies [B, F, 369] on controls [(P, head, delta)] with waypoints on the path itself."""
    rows = []
    for body, (P, head, delta) in zip(bodies, controls):
        s_body, s_ctrl = warp.arc_length(motion.root(body)[:, (0, 2)]), warp.arc_length(P)
        valid = int(warp.valid_length(s_body, s_ctrl))
        tau = warp.a_warp(s_body, s_ctrl)
        tau = jnp.where(jnp.arange(len(tau)) < valid, tau, tau[valid - 1])  # held, as the passes return it
        frames = np.minimum(np.asarray(waypoint_frames), valid - 1)
        waypoints = jnp.concatenate([jnp.asarray(frames, jnp.float32)[:, None], P[frames]], axis=1)
        rows.append((body, body.shape[0] - 1.0, P, head, delta, tau, valid, waypoints, np.ones(len(frames), bool)))
    fields = [jnp.asarray(np.stack([np.asarray(row[i]) for row in rows])) for i in range(9)]
    fields[6] = fields[6].astype(jnp.int32)
    return refine.Placement(*fields)


@pytest.fixture(scope="module")
def bodies(examples_dir):
    return load_clips(examples_dir, ["05_root_path", "06_root_waypoints"], FRAMES)


@pytest.fixture(scope="module")
def placement(bodies):
    controls = [scaled_path_controls(bodies[0], 1.5, "fixed"), scaled_path_controls(bodies[1], 2.0, "follow")]
    return _placement(jnp.asarray(bodies), controls)


@pytest.fixture(scope="module")
def refined(placement):
    return refine.refine(placement, objectives.DEFAULT, steps=60)


_place = jax.jit(refine.place, static_argnums=2)


@pytest.mark.slow
def test_zero_offsets_give_the_recompose_exactly(placement):
    zero = _place(placement, refine.zero_offsets(placement, refine.PARAMETERS), refine.RefineOptions(free=refine.PARAMETERS))
    for row in range(2):
        expected, valid = warp.recompose(placement.body[row], placement.P[row], placement.head[row],
                                         placement.delta[row])
        assert int(valid) == int(placement.valid_len[row])
        # Jitted against eager: velocities are fps x differences of metre-scale floats, 30 x a few ulp.
        np.testing.assert_allclose(zero.features[row], expected, atol=2e-5, rtol=0)
        np.testing.assert_allclose(zero.joints[row], motion.features_to_joints(expected), atol=2e-6, rtol=0)
    np.testing.assert_array_equal(zero.tau, placement.tau)
    np.testing.assert_array_equal(zero.P, placement.P)


@pytest.mark.slow
def test_refinement_lowers_each_clips_loss_and_skate(placement, refined):
    weights = np.array([objective.weight for objective in objectives.DEFAULT])
    before, after = np.asarray(refined.before), np.asarray(refined.after)
    names = [objective.name for objective in objectives.DEFAULT]
    skate, waypoint = names.index("foot_skate"), names.index("waypoint_error")
    assert np.all(weights @ after < weights @ before)
    assert np.all(after[skate] < before[skate]), (before[skate], after[skate])
    assert after[skate][0] < 0.8 * before[skate][0]  # 1.5x with a facing that does not follow the body: 0.71 -> 0.49
    assert np.all(after[waypoint] < before[waypoint] + 0.01)
    assert np.all(np.asarray(refined.best_step) > 0)
    # The reported values are the metrics of the delivered clip.
    joints = motion.features_to_joints(refined.refined.features)
    np.testing.assert_allclose(objectives.foot_skate(refined.refined), after[skate], rtol=1e-6)
    np.testing.assert_allclose(refined.refined.joints, joints, atol=1e-6)
    assert np.isfinite(np.asarray(refined.refined.features)).all()


@pytest.mark.slow
def test_a_clip_does_not_depend_on_its_batch_mates(placement, refined):
    # The rows swapped (one compilation): Adam's updates are per element, so each row's path is its own.
    swapped = refine.refine(jax.tree_util.tree_map(lambda x: x[::-1], placement), objectives.DEFAULT, steps=60)
    np.testing.assert_allclose(swapped.refined.features[::-1], refined.refined.features, atol=1e-5, rtol=0)
    np.testing.assert_allclose(swapped.after[:, ::-1], refined.after, rtol=1e-5, atol=1e-7)


@pytest.mark.slow
def test_the_timing_stays_monotone_inside_the_body_and_held_after_valid_len(placement):
    offsets = refine.zero_offsets(placement)
    offsets["timing"] = jnp.asarray(np.random.default_rng(0).normal(scale=3.0, size=placement.tau.shape), jnp.float32)
    moved = _place(placement, offsets, refine.RefineOptions())
    tau = np.asarray(moved.tau)
    assert np.all(np.diff(tau, axis=1) >= 0)
    assert np.all(tau >= 0) and np.all(tau <= np.asarray(placement.body_end)[:, None])
    assert not np.allclose(tau, placement.tau)
    for row, valid in enumerate(np.asarray(placement.valid_len)):
        np.testing.assert_array_equal(tau[row, valid:], tau[row, valid - 1])


def _one_step_loss(placement, functions, weights, options, offsets):
    """The clips' loss after one gradient step from `offsets`: through the refinement's update."""
    losses = functools.partial(refine.clip_losses, placement, weights_O=weights, functions=functions, options=options)
    gradient = jax.grad(lambda o: jnp.sum(losses(o)))(offsets)
    stepped = jax.tree_util.tree_map(lambda o, g: o - 1e-3 * g, offsets, gradient)
    return jnp.sum(losses(stepped))


@pytest.mark.slow
def test_check_grads_through_one_refinement_step_float64(bodies):
    with jax.enable_x64(True):
        body = jnp.asarray(bodies[:1, :30], jnp.float64)
        placement = _placement(body, [scaled_path_controls(body[0], 1.5, "fixed")], (0, 15, 29))
        options = refine.RefineOptions(free=refine.PARAMETERS)
        offsets = jax.tree_util.tree_map(
            lambda z: jnp.asarray(np.random.default_rng(1).normal(scale=0.01, size=z.shape)),
            refine.zero_offsets(placement, refine.PARAMETERS))
        functions = tuple(objective.function for objective in objectives.DEFAULT)
        weights = jnp.asarray([objective.weight for objective in objectives.DEFAULT], jnp.float64)
        loss = jax.jit(functools.partial(_one_step_loss, placement, functions, weights, options))
        # Small steps: tau crosses body frames, toes cross 5 cm, and the recompose is piecewise smooth there.
        check_grads(loss, (offsets,), order=1, modes=["rev"], eps=1e-7, atol=1e-4, rtol=1e-4)


@pytest.mark.slow
def test_degenerate_inputs_give_finite_results(bodies):
    body = np.stack([bodies[0]] * 2)  # two rows: the fixture's shapes, so no new compilation
    body[0, :, motion.CONTACTS] = 0.0  # no contacts
    body[1, :, motion.CONTACTS] = 1.0  # every frame in contact
    controls = [scaled_path_controls(b, 1.5, "fixed") for b in body]
    placement = _placement(jnp.asarray(body), controls)
    far = placement.waypoints.at[0, 1:, 1:].add(50.0)  # unreachable: 50 m off the path
    placement = placement.replace(waypoints=far)
    result = refine.refine(placement, objectives.DEFAULT, steps=20)
    weights = np.array([objective.weight for objective in objectives.DEFAULT])
    assert np.isfinite(np.asarray(result.refined.features)).all()
    assert np.isfinite(np.asarray(result.after)).all()
    assert np.all(weights @ np.asarray(result.after) <= weights @ np.asarray(result.before))
    # T = 1 as the engine pads it: one valid frame in the frame bucket, every later frame a copy of it.
    single = placement.replace(P=jnp.broadcast_to(placement.P[:, :1], placement.P.shape),
                               tau=jnp.zeros_like(placement.tau), valid_len=jnp.ones_like(placement.valid_len),
                               waypoints=placement.waypoints.at[:, :, 0].set(0.0))
    result = refine.refine(single, objectives.DEFAULT, steps=5)
    features = np.asarray(result.refined.features)
    assert np.isfinite(features).all() and np.isfinite(np.asarray(result.after)).all()
    np.testing.assert_array_equal(features[:, 1:], np.broadcast_to(features[:, :1], features[:, 1:].shape))
    with pytest.raises(ValueError, match="at least 2 frames"):
        refine.refine(jax.tree_util.tree_map(lambda x: x[:, :1] if x.ndim > 1 else x, single), objectives.DEFAULT)


@pytest.mark.slow  # counts compilations
def test_steps_and_weights_compile_nothing_new(placement, refined):
    heavier = objectives.with_weights(objectives.DEFAULT, {"foot_skate": 10.0, "waypoint_error": 1.0})
    moved = placement.replace(P=placement.P + 0.1)  # other values, the same shapes
    with counting_compiles() as compiles:
        for steps, chosen in ((5, objectives.DEFAULT), (200, heavier), (0, heavier)):
            for inputs in (placement, moved):
                jax.block_until_ready(refine.refine(inputs, chosen, steps=steps).after)
    assert compiles.count == 0


@pytest.mark.slow
def test_bad_requests_name_the_field(placement):
    with pytest.raises(ValueError, match="steps"):
        refine.refine(placement, objectives.DEFAULT, steps=-1)
    with pytest.raises(ValueError, match="free"):
        refine.RefineOptions(free=("path", "speed"))
    with pytest.raises(ValueError, match="weight"):
        objectives.Objective("hand", objectives.foot_skate, weight=-1.0)
    with pytest.raises(ValueError, match="objectives"):
        objectives.by_name(["foot_skate", "foot_skate"])
    with pytest.raises(ValueError, match=r"weights: \['skate'\]"):
        objectives.with_weights(objectives.DEFAULT, {"skate": 1.0})
