"""VQ-VAE training state: held-out metrics (MPJPE in cm on decoded joints, perplexity), orbax round trip,
JSON configs, the orig quantizer."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import orbax.checkpoint as ocp
import pytest

from t2mjax.geometry import motion, skeleton
from t2mjax import vq
from tests.conftest import CLIP_NAMES
from tests.numpy_init import random_variables
from train import optim, steps, vq_eval, vq_objective

TINY = dict(input_width=310, nb_code=32, code_dim=16, width=24, depth=2)
SMALL = dict(input_width=12, nb_code=16, code_dim=8, width=16, depth=1)
OPTIM = optim.OptimConfig(lr=1e-3, b1=0.9, b2=0.99, weight_decay=0.01, warm_up_iter=3, milestones=(1,), gamma=0.5,
                          grad_clip=0.004)


def _clip_features(examples_dir):
    data = np.load(examples_dir / CLIP_NAMES[0] / "motion.npz")
    features = np.asarray(motion.encode_features(data["posed_joints"], data["global_rot_mats"]))
    return features[:64], data["posed_joints"][:64]


@pytest.mark.slow
def test_eval_decodes_to_the_clip_joints_and_measures_cm(examples_dir):
    features, joints = _clip_features(examples_dir)
    active = np.concatenate([np.arange(0, 95), np.arange(95 + 59, 369)])  # 59 rotation dims inactive
    reduced = features[:, active]
    mean, std = reduced.mean(0), reduced.std(0) + 1e-3
    layout = vq_eval.BodyLayout.from_stats({"Mean": mean, "Std": std, "ActiveDims": active,
                                             "ConstFill": features[0, 95:95 + 59]}, root_mode="absolute")
    x = (reduced - mean) / std
    joints_of = jax.jit(layout.joints)
    np.testing.assert_allclose(np.asarray(joints_of(jnp.asarray(x[None])))[0], joints, atol=1e-5)
    moved = x.copy()
    moved[:, 5 + 3 * 6 + 1] += 0.02 / std[5 + 3 * 6 + 1]  # the head 2 cm higher in every frame
    error = float(vq_eval.mpjpe_cm(joints_of(jnp.asarray(moved[None])), joints_of(jnp.asarray(x[None]))))
    np.testing.assert_allclose(error, 2.0 / motion.J, rtol=1e-4)

    cfg = vq.VQConfig(**TINY)
    objective = vq_objective.VQObjective(vq_objective.position_dims(310, active))
    start = jax.jit(lambda variables, x: vq.ema_init(variables, cfg, x, jax.random.key(1)))
    variables = vq.inference_variables(start(random_variables(vq.abstract(cfg), std=0.1), jnp.asarray(x[None])))
    metrics = vq_eval.make_eval_step(cfg, objective, layout)(variables, jnp.asarray(x[None]))
    out = jax.jit(vq.forward, static_argnums=1)(variables, cfg, jnp.asarray(x[None]))
    expected = 100 * np.linalg.norm(np.asarray(joints_of(out.features_BTC))[0] - joints, axis=-1).mean()
    np.testing.assert_allclose(float(metrics["mpjpe_cm"]), expected, rtol=1e-4)
    counts = np.bincount(np.asarray(out.ids_BN).ravel(), minlength=cfg.nb_code)
    p = counts / counts.sum()
    np.testing.assert_allclose(float(metrics["perplexity"]), np.exp(-(p * np.log(p + 1e-7)).sum()), rtol=1e-5)
    assert int(metrics["codes_used"]) == int((counts > 0).sum()) > 1
    with pytest.raises(ValueError, match="BodyLayout.const_fill"):
        vq_eval.BodyLayout(mean, std, active, features[0, :10])


@pytest.mark.slow
def test_aligned_mpjpe_ignores_root_drift_and_bone_error_sees_stretched_bones(examples_dir):
    _, joints = _clip_features(examples_dir)
    drift = np.cumsum(np.full((len(joints), 1, 3), 0.01), axis=0)  # 1 cm per frame on each axis, every joint
    drifted = joints + drift
    assert float(vq_eval.mpjpe_cm(jnp.asarray(drifted), jnp.asarray(joints))) > 50.0
    np.testing.assert_allclose(float(vq_eval.aligned_mpjpe_cm(jnp.asarray(drifted), jnp.asarray(joints))), 0.0,
                               atol=1e-4)
    assert float(vq_eval.bone_error_cm(jnp.asarray(drifted), jnp.asarray(joints))) < 1e-4
    jaw = skeleton.JOINT_INDEX["Jaw"]  # a leaf: moving it changes one bone (head -> jaw)
    assert jaw not in skeleton.PARENTS
    raised = joints.copy()
    raised[:, jaw, 1] += 0.03
    head = raised[:, skeleton.PARENTS[jaw]]
    stretch = np.linalg.norm(raised[:, jaw] - head, axis=-1) - np.linalg.norm(joints[:, jaw] - head, axis=-1)
    np.testing.assert_allclose(float(vq_eval.aligned_mpjpe_cm(jnp.asarray(raised), jnp.asarray(joints))),
                               3.0 / motion.J, rtol=1e-4)
    np.testing.assert_allclose(float(vq_eval.bone_error_cm(jnp.asarray(raised), jnp.asarray(joints))),
                               100 * np.abs(stretch).mean() / (motion.J - 1), rtol=1e-4)


@pytest.mark.slow  # trains
def test_state_saves_and_restores_with_orbax_and_resumes_identically(tmp_path):
    cfg = vq.VQConfig(**SMALL)
    tcfg = steps.VQTrainConfig(vq_objective.VQObjective((4, 5, 6)), OPTIM)
    rng = np.random.default_rng(0)
    batches = [rng.standard_normal((2, 32, 12)).astype(np.float32) for _ in range(2)]
    state = steps.init_vq_state(jax.random.key(0), cfg, tcfg, batches[0], random_variables(vq.abstract(cfg), std=0.1))
    train_step = steps.make_vq_train_step(cfg, tcfg)
    state, _ = train_step(state, {"features": jnp.asarray(batches[0])}, jax.random.key(1))
    checkpointer = ocp.StandardCheckpointer()
    checkpointer.save(tmp_path / "state", state)
    checkpointer.wait_until_finished()
    restored = checkpointer.restore(tmp_path / "state", jax.tree_util.tree_map(ocp.utils.to_shape_dtype_struct, state))
    assert jax.tree_util.tree_structure(restored) == jax.tree_util.tree_structure(state)
    ahead, _ = train_step(state, {"features": jnp.asarray(batches[1])}, jax.random.key(2))
    resumed, _ = train_step(restored, {"features": jnp.asarray(batches[1])}, jax.random.key(2))
    jax.tree_util.tree_map(np.testing.assert_array_equal, resumed, ahead)


@pytest.mark.slow
def test_configs_round_trip_through_json_and_the_orig_quantizer_trains_its_table():
    tcfg = steps.VQTrainConfig(vq_objective.VQObjective((4, 5, 6)), OPTIM)
    assert steps.VQTrainConfig.from_dict(json.loads(json.dumps(tcfg.to_dict()))) == tcfg
    gpt_cfg = steps.GPTTrainConfig()
    assert steps.GPTTrainConfig.from_dict(json.loads(json.dumps(gpt_cfg.to_dict()))) == gpt_cfg

    cfg = vq.VQConfig(**SMALL, quantizer="orig")
    state = steps.init_vq_state(jax.random.key(0), cfg, tcfg, variables=random_variables(vq.abstract(cfg), std=0.1))
    assert "vq_stats" not in state
    x = jnp.asarray(np.random.default_rng(0).standard_normal((2, 16, 12)), jnp.float32)
    new_state, metrics = steps.make_vq_train_step(cfg, tcfg)(state, {"features": x}, jax.random.key(1))
    assert float(metrics["commit"]) > 0 and "vq_stats" not in new_state
    assert np.abs(np.asarray(new_state["params"]["quantizer"]["embedding"])
                  - np.asarray(state["params"]["quantizer"]["embedding"])).max() > 0
