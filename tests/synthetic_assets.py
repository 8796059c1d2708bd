"""Synthetic published-layout assets: the PyTorch reference modules with random weights, stats from the shared clips.

    python -m tests.synthetic_assets OUT_DIR [--size tiny|released] [--seed N] [--force]

writes
    OUT_DIR/assets/ctrl_head_v18/ctrl_best.pth            tests/reference/controller.py state dict (bare)
    OUT_DIR/assets/GPT_t2m_window_walkjog_v1/net_last.pth {'trans': tests/reference/gpt.py state dict}
    OUT_DIR/assets/vqvae.pth                              {'net': tests/reference/vq.py HumanVQVAE state dict}
    OUT_DIR/assets/bones_stats/{Mean,Std,ActiveDims,ConstFill}.npy
    OUT_DIR/clip-text/pytorch_model.bin                   transformers CLIPTextModelWithProjection (random)
so that `t2mjax convert --assets OUT_DIR/assets --clip OUT_DIR/clip-text --out BUNDLE --no-md5-check` and
everything after it run end to end without the published files. The weights are random: the motion is
meaningless; only shapes, formats and the plumbing are real. The md5s are not the published ones.

Stats: the 8 shared clips cut into 120-frame pieces, encoded with motion.encode_features (absolute root
layout); the 310 dims with the
largest standard deviation are active (root x and z among them), the 59 most nearly constant are dropped and
ConstFill holds their mean. Mean.npy / Std.npy cover the active dims (310 values).
"""

import argparse
import os
import pathlib
import shutil
import sys

import numpy as np
import torch
import transformers

from t2mjax import gpt
from t2mjax.core import argtypes
from t2mjax.geometry import motion
from tests.conftest import EXAMPLES
from tests.reference import gpt as reference_gpt
from tests.reference.controller import ReferenceController
from tests.reference.vq import ReferenceVQVAE

SIZES = ("tiny", "released")
NUM_ACTIVE = 310
WINDOW_FRAMES = 120  # the shortest shared clip has 121 frames
# Spread of the random codebook: wide enough that a random body's root wanders farther than a random
# controller path, so the first pass usually covers it (the follow-up rounds are tested separately).
CODEBOOK_SCALE = 4.0

CLIP_SIZES = {
    "tiny": dict(hidden_size=64, intermediate_size=256, num_hidden_layers=1, num_attention_heads=1, projection_dim=32),
    # OpenAI ViT-B/32's text tower
    "released": dict(hidden_size=512, intermediate_size=2048, num_hidden_layers=12, num_attention_heads=8,
                     projection_dim=512),
}
GPT_SIZES = {
    # n_head 8: the converter's default (heads are not in the shapes)
    "tiny": gpt.GPTConfig(num_vq=32, embed_dim=32, clip_dim=32, block_size=20, num_layers=1, n_head=8, fc_rate=2),
    "released": gpt.SEED_CONFIG,  # 4 blocks per half, 512 d, 8 heads, block 51, 512 codes
}
VQ_SIZES = {
    "tiny": dict(input_width=NUM_ACTIVE, nb_code=32, code_dim=16, width=32, depth=1, down_t=2, stride_t=2),
    "released": dict(input_width=NUM_ACTIVE, nb_code=512, code_dim=512, width=512, depth=3, down_t=2, stride_t=2),
}
CONTROLLER_SIZES = {
    "tiny": dict(caption_dim=32, hidden_dim=24, caption_embed_dim=8, state_embed_dim=8, next_embed_dim=12,
                 memory_dim=8, memory_out_dim=8, head_hidden_dim=16),
    "released": dict(caption_dim=512),  # the reference defaults: about 2 M parameters
}

CONTROLLER_FILE = "ctrl_head_v18/ctrl_best.pth"
GPT_FILE = "GPT_t2m_window_walkjog_v1/net_last.pth"
VQ_FILE = "vqvae.pth"
STATS_DIR = "bones_stats"


def clip_features(examples_dir=EXAMPLES, window=WINDOW_FRAMES):
    """369-d features [frames, 369] of the shared clips, cut into `window`-frame pieces and encoded as one batch.

    One batched encode_features call (one shape, so the root smoother compiles once) instead of one per clip
    length; each piece's root is smoothed on its own, which is immaterial for normalisation stats.
    """
    clips = sorted(pathlib.Path(examples_dir).glob("0*/motion.npz"))
    if not clips:
        raise FileNotFoundError(f"{examples_dir}: no shared clips (*/motion.npz)")
    joints, rotations = [], []
    for path in clips:
        with np.load(path) as data:
            for start in range(0, len(data["posed_joints"]) - window + 1, window):
                joints.append(data["posed_joints"][start:start + window])
                rotations.append(data["global_rot_mats"][start:start + window])
    features = motion.encode_features(np.stack(joints), np.stack(rotations))
    return np.asarray(features, np.float64).reshape(-1, motion.NUM_FEATURES)


def stats_from_features(features):
    """Mean, Std (active dims), ActiveDims (ascending), ConstFill (inactive dims ascending)."""
    mean, std = features.mean(0), features.std(0)
    active = np.sort(np.argsort(-std, kind="stable")[:NUM_ACTIVE])
    for dim in (0, 2):  # the root mode is read from root x / z, so they must be active
        if dim not in active:
            raise ValueError(f"stats: root dim {dim} is nearly constant in the clips; cannot build the stats")
    inactive = np.setdiff1d(np.arange(motion.NUM_FEATURES), active)
    return {
        "Mean": mean[active].astype(np.float32),
        "Std": np.maximum(std[active], 1e-3).astype(np.float32),
        "ActiveDims": active.astype(np.int64),
        "ConstFill": mean[inactive].astype(np.float32),
    }


def _seeded(seed):
    torch.manual_seed(seed)
    return torch.Generator().manual_seed(seed)


def clip_model(size, seed):
    config = transformers.CLIPTextConfig(
        vocab_size=49408, max_position_embeddings=77, hidden_act="quick_gelu", layer_norm_eps=1e-5,
        bos_token_id=49406, eos_token_id=49407, attention_dropout=0.0, **CLIP_SIZES[size])
    _seeded(seed)
    return transformers.CLIPTextModelWithProjection(config).eval()


def gpt_model(size, seed):
    return reference_gpt.randomize_(reference_gpt.from_config(GPT_SIZES[size]), seed)


def vq_model(size, seed):
    generator = _seeded(seed)
    model = ReferenceVQVAE(**VQ_SIZES[size]).eval()
    with torch.no_grad():  # the EMA codebook buffer starts at zero; a trained one holds distinct codes
        codebook = model.vqvae.quantizer.codebook
        codebook.copy_(CODEBOOK_SCALE * torch.randn(codebook.shape, generator=generator))
    return model


def controller_model(size, seed):
    _seeded(seed)
    return ReferenceController(**CONTROLLER_SIZES[size]).eval()


def _save(obj, path):
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save(obj, path)


def build_synthetic_assets(out_dir, size="tiny", seed=0, examples_dir=EXAMPLES, force=False):
    """Write the synthetic assets under out_dir; returns {"assets": dir, "clip": dir}."""
    if size not in SIZES:
        raise ValueError(f"size: must be one of {SIZES}, got {size!r}")
    out_dir = pathlib.Path(out_dir).resolve()
    assets, clip_dir = out_dir / "assets", out_dir / "clip-text"
    for target in (assets, clip_dir):
        if target.exists():
            if not force:
                raise FileExistsError(f"{target}: already exists (pass --force to overwrite)")
            shutil.rmtree(target)
    stats = stats_from_features(clip_features(examples_dir))
    (assets / STATS_DIR).mkdir(parents=True)
    for name, array in stats.items():
        np.save(assets / STATS_DIR / f"{name}.npy", array)
    with torch.no_grad():
        _save(controller_model(size, seed).state_dict(), assets / CONTROLLER_FILE)
        _save({"trans": gpt_model(size, seed + 1).state_dict()}, assets / GPT_FILE)
        _save({"net": vq_model(size, seed + 2).state_dict()}, assets / VQ_FILE)
        _save(clip_model(size, seed + 3).state_dict(), clip_dir / "pytorch_model.bin")
    (assets / "README.txt").write_text(
        f"Synthetic {size} assets (tests/synthetic_assets.py, seed {seed}): random weights in the published file "
        f"layout. The motion they make is meaningless; the md5s are not the published ones.\n")
    return {"assets": str(assets), "clip": str(clip_dir)}


def main(argv=None):
    parser = argparse.ArgumentParser(prog="python -m tests.synthetic_assets", description=__doc__.split("\n\n")[0])
    parser.add_argument("out_dir")
    parser.add_argument("--size", choices=SIZES, default="tiny")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--force", action="store_true", help="replace existing assets")
    args = parser.parse_args(argv)

    def run():
        paths = build_synthetic_assets(args.out_dir, args.size, args.seed, force=args.force)
        print(f"assets: {paths['assets']}\nclip: {paths['clip']}")

    return argtypes.exit_status(run)


if __name__ == "__main__":
    sys.exit(main())


# ---------------------------------------------------------------------- the tests' shared tiny bundle

_SESSION = {}


def session_bundle(tmp_path_factory):
    """Tiny synthetic assets converted with `t2mjax convert` (cli.main, in-process), once per test session.

    Returns {"assets", "clip", "bundle", "convert_output"}; memoised here so that every test module that uses
    it shares one build.
    """
    if "tiny" not in _SESSION:
        import contextlib
        import io

        from t2mjax import cli

        root = tmp_path_factory.mktemp("synthetic-tiny")
        paths = build_synthetic_assets(root, "tiny", seed=0)
        bundle_dir = str(root / "bundle")
        stdout = io.StringIO()
        with contextlib.redirect_stdout(stdout):
            code = cli.main(["convert", "--assets", paths["assets"], "--clip", paths["clip"], "--out", bundle_dir,
                             "--no-md5-check"])
        if code != 0:
            raise RuntimeError(f"t2mjax convert failed with exit code {code}: {stdout.getvalue()}")
        _SESSION["tiny"] = dict(paths, bundle=bundle_dir, convert_output=stdout.getvalue())
    return _SESSION["tiny"]
