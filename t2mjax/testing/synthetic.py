"""A synthetic bundle made in JAX alone: random variables for every component, stats from a packaged path.

The motion such a bundle makes is meaningless (random weights); it exists to exercise the whole product
without torch, a checkout or the published files. Its stats come from the packaged rest pose walked along the
packaged example root path with a leg swing, so the normalisation has realistic scales.
"""

import functools
import pathlib

import jax
import numpy as np

from t2mjax.persistence import bundle, components
from t2mjax.text import clip, tokenizer
from t2mjax.geometry import motion, skeleton
from t2mjax.geometry.angles import FACE_SIGN
from t2mjax.controller import ControllerConfig
from t2mjax.gpt import SEED_CONFIG, GPTConfig
from t2mjax.vq import VQConfig

ASSETS = pathlib.Path(__file__).resolve().parents[1] / "assets"
SIZES = ("tiny", "released")
NOTICE = "synthetic random weights: the motion is meaningless"
# Spread of the random codebook: wide enough that a random body's root wanders farther than a random
# controller path, so the first pass usually covers it.
CODEBOOK_SCALE = 4.0

CONFIGS = {
    "tiny": {
        "clip": clip.CLIPTextConfig(width=64, heads=1, layers=1, embed_dim=32),
        "vq": VQConfig(input_width=bundle.NUM_ACTIVE, nb_code=32, code_dim=16, width=32, depth=1),
        "gpt": GPTConfig(num_vq=32, embed_dim=32, clip_dim=32, block_size=20, num_layers=1, n_head=8, fc_rate=2),
        "controller": ControllerConfig(caption_dim=32, hidden_dim=24, caption_embed_dim=8, state_embed_dim=8,
                                       next_embed_dim=12, memory_dim=8, memory_out_dim=8, head_hidden_dim=16,
                                       max_frames=600),
    },
    "released": {
        "clip": clip.VIT_B32,
        "vq": VQConfig(input_width=bundle.NUM_ACTIVE),
        "gpt": SEED_CONFIG,
        "controller": ControllerConfig(max_frames=600),
    },
}


def synthetic_motion():
    """[300, 369] features: the rest pose along the packaged root path, facing along it, legs swinging."""
    path_T2 = np.load(ASSETS / "preset_root_path.npy").astype(np.float64)
    rest_J3 = skeleton.rest_joints().astype(np.float64)
    frames = len(path_T2)
    step_T2 = np.gradient(path_T2, axis=0)
    theta_T = np.arctan2(step_T2[:, 0], step_T2[:, 1])  # facing (sin, cos) along the path
    cos, sin = np.cos(theta_T), np.sin(theta_T)
    yaw_T33 = np.zeros((frames, 3, 3))
    yaw_T33[:, 0, 0], yaw_T33[:, 0, 2], yaw_T33[:, 1, 1], yaw_T33[:, 2, 0], yaw_T33[:, 2, 2] = cos, sin, 1.0, -sin, cos
    swing_T = 0.15 * np.sin(np.arange(frames) * 2 * np.pi / 30.0)
    local_TJ3 = np.repeat(rest_J3[None], frames, 0)
    for joint, sign in ((skeleton.JOINT_INDEX["LeftFoot"], 1), (skeleton.JOINT_INDEX["RightFoot"], -1),
                        (skeleton.JOINT_INDEX["LeftToeBase"], 1), (skeleton.JOINT_INDEX["RightToeBase"], -1)):
        local_TJ3[:, joint, 2] += sign * swing_T
    pelvis_T3 = np.stack([path_T2[:, 0], np.full(frames, 0.95), path_T2[:, 1]], -1)
    joints_TJ3 = np.einsum("tij,tkj->tki", yaw_T33, local_TJ3) + pelvis_T3[:, None]
    rotations_TJ33 = np.repeat(yaw_T33[:, None], skeleton.NUM_JOINTS, 1)
    return np.asarray(motion.encode_features(joints_TJ3, rotations_TJ33), np.float64)


def synthetic_stats():
    """Mean, Std (active dims), ActiveDims (the 310 dims that vary most), ConstFill (the other 59's mean)."""
    return {name: array.copy() for name, array in _synthetic_stats().items()}


@functools.lru_cache(maxsize=1)  # the root smoother compiles for the path's length once per process
def _synthetic_stats():
    features = synthetic_motion()
    mean, std = features.mean(0), features.std(0)
    active = np.sort(np.argsort(-std, kind="stable")[:bundle.NUM_ACTIVE])
    inactive = np.setdiff1d(np.arange(motion.NUM_FEATURES), active)
    return {"Mean": mean[active].astype(np.float32), "Std": np.maximum(std[active], 1e-3).astype(np.float32),
            "ActiveDims": active.astype(np.int64), "ConstFill": mean[inactive].astype(np.float32)}


def synthetic_parts(size="tiny", seed=0):
    """{name: (variables, config, meta)} with random variables (init) for each component."""
    if size not in SIZES:
        raise ValueError(f"size: must be one of {list(SIZES)}, got {size!r}")
    parts = {}
    for index, (name, cfg) in enumerate(CONFIGS[size].items()):
        key = jax.random.fold_in(jax.random.key(seed), index)
        init = jax.jit(components.KINDS[name].init, static_argnums=1)  # one compilation, not one per primitive
        variables = jax.tree_util.tree_map(np.asarray, init(key, cfg))
        if name == "vq":  # torch's EMA buffer starts at zero; a trained codebook holds distinct codes
            codebook = CODEBOOK_SCALE * np.asarray(jax.random.normal(jax.random.fold_in(key, 1), (cfg.nb_code, cfg.code_dim)))
            variables = {**variables, "vq_stats": {"codebook": codebook.astype(np.float32)}}
        meta = {"source": f"t2mjax.testing.synthetic ({size}, seed {seed}): random"}
        if name == "controller":
            meta["caption_features"] = {"kind": "clip"}  # it reads the bundle's CLIP features, as converted ones do
        parts[name] = (variables, cfg, meta)
    assert CONFIGS[size]["clip"].vocab_size == tokenizer.VOCAB_SIZE
    return parts


def build_synthetic_bundle(directory, size="tiny", seed=0, force=False):
    """Write a synthetic bundle to `directory`; returns the loaded t2mjax.persistence.bundle.Bundle."""
    layout = {"root_mode": "absolute", "face_sign": FACE_SIGN, "fps": 30.0}
    return bundle.save_bundle(directory, synthetic_parts(size, seed), synthetic_stats(), layout, {}, force=force)
