"""A tiny built dataset for the body trainers' tests, and their tiny sizes.

Clips are crops of t2mjax.testing.synthetic's walk (the rest pose along the packaged root path, legs
swinging; realistic root scales), each with a small offset of its own and its own caption, stored as
369-d .npy sources (no encoding) and mirrored, all in the train split. All clips have one length, so an
evaluation compiles once.
"""

import json

import numpy as np

from t2mjax.data import build, store
from t2mjax.testing import synthetic

FRAMES = 64
CLIPS = 4
VQ_SIZES = dict(nb_code=16, code_dim=8, width=16, depth=1, dilation_growth_rate=3, mu=0.99, quantizer="ema_reset")
VQ_RECIPE = dict(window=16, batch_size=4, commit=0.02, loss_vel=0.5, recons_loss="l1_smooth", root_mode="delta",
                 root_weight=10.0)
GPT_SIZES = dict(embed_dim=16, num_layers=1, n_head=2, fc_rate=2, block_size=12)
GPT_RECIPE = dict(batch_size=4, pkeep=0.8, windowed=True, window=None, fresh_start_prob=0.25, caption_drop=0.25)


def caption(index):
    return f"a person walks along path number {index}"


def build_dataset(root):
    """root/src with CLIPS clips (+ captions) -> root/ds, mirrored; returns the MotionDataset."""
    motion_TC = synthetic.synthetic_motion().astype(np.float32)
    rng = np.random.default_rng(0)
    source = root / "src"
    source.mkdir(parents=True)
    for index in range(CLIPS):
        start = 40 * index
        clip_TC = motion_TC[start:start + FRAMES].copy()
        # A constant offset per clip: every dim varies over the dataset, yet a window stays learnable (iid
        # per-frame noise would dominate the normalised features of the dims the walk leaves still).
        clip_TC[:, 5:] += rng.normal(0.0, 0.01, (1, clip_TC.shape[1] - 5)).astype(np.float32)
        np.save(source / f"clip{index}.npy", clip_TC)
        (source / f"clip{index}.json").write_text(json.dumps({"text": caption(index)}))
    build.build_dataset([source], root / "ds", mirror_clips=True, val_fraction=0.0, test_fraction=0.0)
    return store.MotionDataset(root / "ds")


def metrics(run_dir):
    """The training lines of RUN/metrics.jsonl, by step."""
    lines = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]
    return {line["step"]: line for line in lines if "loss" in line}
