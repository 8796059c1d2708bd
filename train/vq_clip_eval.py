"""VQ-VAE metrics over whole clips, as the body is decoded in use: each clip cropped to a multiple of 4 frames,
normalised, reconstructed in one pass (train/vq_eval.py: recon terms and MPJPE in cm on decoded joints).

Axis letters: B batch (1: one clip per call), T frames, C input width.
Per-clip figures are averaged with the clips' frame counts as weights; the codebook perplexity and the
number of codes used are those of the histogram over every token of the set, not a mean of per-clip ones.
"""

import jax
import numpy as np

from t2mjax import vq
from t2mjax.nn import vq_quantizer
from train import vq_features


def clip_inputs(dataset, positions, stats, mode, frames_per_token):
    """[(clip id, normalised features [1, T, C])] with T = frames // frames_per_token * frames_per_token, the
    clips in root `mode` (None: as stored, e.g. 263-d clips)."""
    inputs = []
    for position in positions:
        features = np.asarray(dataset.features(position))
        usable = len(features) // frames_per_token * frames_per_token
        if usable:
            x_TC = (vq_features.normaliser(stats).map({"features": features[:usable]})["features"] if mode is None
                    else vq_features.model_input(features[:usable], stats, mode))
            inputs.append((dataset.clips[position]["id"], x_TC[None]))
    return inputs


def make_encoder(cfg):
    """jit(variables, x_BTC) -> token ids [B, T // 4] (one compile per clip length)."""
    return jax.jit(lambda variables, x_BTC: vq.encode(variables, cfg, x_BTC))


def inference_variables(state):
    variables = {"params": state["params"]}
    if "vq_stats" in state:
        variables["vq_stats"] = {"codebook": state["vq_stats"]["codebook"]}
    return variables


def evaluate(eval_step, encode, state, cfg, clips):
    """{frames, clips, recon, position, commit, mpjpe_cm, aligned_mpjpe_cm, bone_error_cm (when the step has a
    layout), perplexity, codes_used}."""
    if not clips:
        return {}
    sums, frames, ids = {}, 0, []
    variables = inference_variables(state)
    for _, x_BTC in clips:
        metrics = jax.device_get(eval_step(state, {"features": x_BTC}))
        weight = x_BTC.shape[1]
        for name in ("recon", "position", "commit", "mpjpe_cm", "aligned_mpjpe_cm", "bone_error_cm"):
            if name in metrics:
                sums[name] = sums.get(name, 0.0) + weight * float(metrics[name])
        frames += weight
        ids.append(np.asarray(encode(variables, x_BTC)).reshape(-1))
    counts_K = vq_quantizer.code_counts(np.concatenate(ids), cfg.nb_code)
    out = {"clips": len(clips), "frames": frames, **{name: value / frames for name, value in sums.items()}}
    out["perplexity"] = float(vq_quantizer.perplexity(counts_K, cfg.quantizer))
    out["codes_used"] = int(np.sum(np.asarray(counts_K) > 0))
    return out
