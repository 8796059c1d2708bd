"""Measurement (not a test): a trained VQ-VAE's reconstruction of whole clips, per clip and per split.

    .venv/bin/python -m bench.vq_recon --vq runs/body/vq/vq --dataset runs/data/shared [--out r.json]

Each clip is cropped to a multiple of 4 frames and reconstructed in one pass, as train/vq.py evaluates
(train/vq_clip_eval.py); the stats are the run's (RUN/stats beside the component), the root mode and the
held-out split are the component's meta (its clip ids). Figures per clip: MPJPE on global joints (the integrated root
included), MPJPE root-aligned per frame (the field's reconstruction MPJPE, MoMask's `calculate_mpjpe`), the
root joint's own error, and the decoded bones' length error against the clip's. Split figures are
frame-weighted means.
"""

import argparse
import json
import os
import sys

import jax
import numpy as np

from t2mjax.persistence import assemble, components
from t2mjax import vq
from t2mjax.data import store
from train import vq_clip_eval, vq_eval

METRICS = ("mpjpe_cm", "aligned_mpjpe_cm", "root_cm", "bone_error_cm")


def measure(vq_dir, dataset_dir):
    component = components.load(vq_dir, kind="vq")
    stats = assemble.read_stats(os.path.join(os.path.dirname(os.path.abspath(vq_dir)), "stats"))
    layout = vq_eval.BodyLayout.from_stats(stats)
    dataset = store.MotionDataset(dataset_dir)
    split = component.meta.get("split")
    if not split:
        raise ValueError(f"vq: {vq_dir} records no meta['split']; it was not trained by `t2mjax train vq`")
    position_of = {clip["id"]: position for position, clip in enumerate(dataset.clips)}
    missing = [clip_id for name in ("train", "held_out") for clip_id in split[name] if clip_id not in position_of]
    if missing:
        raise ValueError(f"dataset: {dataset_dir} lacks clips the VQ's split names, e.g. {missing[:3]}")
    mode = component.meta.get("root_mode")
    cfg = component.config
    variables = vq.inference_variables(component.variables)

    @jax.jit
    def scores(x_BTC):
        pred = layout.joints(vq.forward(variables, cfg, x_BTC).features_BTC)
        true = layout.joints(x_BTC)
        return {"mpjpe_cm": vq_eval.mpjpe_cm(pred, true), "aligned_mpjpe_cm": vq_eval.aligned_mpjpe_cm(pred, true),
                "root_cm": vq_eval.mpjpe_cm(pred[..., :1, :], true[..., :1, :]),
                "bone_error_cm": vq_eval.bone_error_cm(pred, true)}

    result = {"vq": os.path.abspath(vq_dir), "dataset": os.path.abspath(dataset_dir),
              "steps": component.meta.get("steps"), "root_mode": mode, "splits": {}, "clips": []}
    for name in ("train", "held_out"):
        rows = []
        positions = [position_of[clip_id] for clip_id in split[name]]
        for clip_id, x_1TC in vq_clip_eval.clip_inputs(dataset, positions, stats, mode, cfg.frames_per_token):
            row = {"clip": clip_id, "split": name, "frames": int(x_1TC.shape[1]),
                   **{key: float(value) for key, value in jax.device_get(scores(x_1TC)).items()}}
            rows.append(row)
        result["clips"] += rows
        if rows:
            weights = np.array([row["frames"] for row in rows], np.float64)
            result["splits"][name] = {"clips": len(rows), "frames": int(weights.sum()),
                                      **{key: float(np.average([row[key] for row in rows], weights=weights))
                                         for key in METRICS}}
    return result


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--vq", required=True, help="a trained VQ component (its run's stats/ beside it)")
    parser.add_argument("--dataset", required=True, help="the t2mjax.data dataset it was trained on")
    parser.add_argument("--out", default=None, help="write the JSON here too")
    args = parser.parse_args(argv)
    result = measure(args.vq, args.dataset)
    text = json.dumps(result, indent=2)
    if args.out:
        with open(args.out, "w") as handle:
            handle.write(text + "\n")
    for row in result["clips"]:
        print(f"{row['split']:>8} {row['clip'][-40:]:>40} {row['frames']:4d} frames  " +
              "  ".join(f"{key} {row[key]:6.2f}" for key in METRICS))
    print(json.dumps(result["splits"]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
