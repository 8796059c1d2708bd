"""Measurement (not a test): clips sampled from a trained body GPT + VQ, decoded to joints, bone lengths checked.

    .venv/bin/python -m bench.body_sample --vq runs/body/vq/vq --gpt runs/body/gpt/gpt [--seeds 4] [--out r.json]

Axis letters: B batch, N tokens, T frames, J joints.
For each training caption the GPT recorded (meta["caption_features"], kind "seeded") and each seed: gpt.sample
with its published sampler defaults, vq decode, de-normalise with the stats the VQ was trained with (RUN/stats
beside the component), motion.features_to_joints (train/vq_eval.BodyLayout.joints). The figure is the mean over
frames and bones of |bone length - the rest skeleton's| in cm (somaskel30_rest_joints.npy, skeleton.bone_lengths).
"""

import argparse
import json
import os
import sys

import jax
import numpy as np

from t2mjax.persistence import assemble, components
from t2mjax.text import captions
from t2mjax import gpt, vq
from t2mjax.geometry import skeleton
from train import vq_eval


def measure(vq_dir, gpt_dir, seeds=4):
    vq_c, gpt_c = components.load(vq_dir, kind="vq"), components.load(gpt_dir, kind="gpt")
    spec = gpt_c.meta.get("caption_features", {})
    if spec.get("kind") != "seeded":
        raise ValueError(f"gpt: {gpt_dir} records caption_features {spec!r}; this measurement needs kind 'seeded'")
    stats = assemble.read_stats(os.path.join(os.path.dirname(os.path.abspath(vq_dir)), "stats"))
    layout = vq_eval.BodyLayout.from_stats(stats)
    rest_J3 = skeleton.rest_joints()
    rest = skeleton.bone_lengths(rest_J3)
    texts = list(spec["captions"])
    cond_BC = np.stack([captions.seeded_feature(text, gpt_c.config.clip_dim) for text in texts])
    vq_vars = vq.inference_variables(vq_c.variables)
    rows = []
    for seed in range(seeds):
        out = gpt.sample(gpt_c.variables, gpt_c.config, cond_BC, jax.random.key(seed))
        ids_BN, lengths_B = np.asarray(out.ids), np.asarray(out.lengths)
        for b, text in enumerate(texts):
            n = int(lengths_B[b])
            if n == 0:
                rows.append({"caption": text, "seed": seed, "tokens": 0})
                continue
            x_1TC = vq.decode(vq_vars, vq_c.config, ids_BN[b:b + 1, :n])
            joints_TJ3 = np.asarray(layout.joints(x_1TC))[0]
            error_TB = np.abs(skeleton.bone_lengths(joints_TJ3) - rest[None])
            rows.append({"caption": text, "seed": seed, "tokens": n, "frames": int(joints_TJ3.shape[0]),
                         "bone_error_cm": float(100 * error_TB.mean()),
                         "bone_error_max_cm": float(100 * error_TB.max())})
    decoded = [row for row in rows if row["tokens"]]
    weights = np.array([row["frames"] for row in decoded], np.float64)
    mean = float(np.average([row["bone_error_cm"] for row in decoded], weights=weights)) if decoded else float("nan")
    return {"vq": os.path.abspath(vq_dir), "gpt": os.path.abspath(gpt_dir), "clips": len(rows),
            "decoded": len(decoded), "empty": len(rows) - len(decoded), "bone_error_cm": mean,
            "bone_error_cm_worst_clip": max((row["bone_error_cm"] for row in decoded), default=float("nan")),
            "rows": rows}


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--vq", required=True, help="a trained VQ component (its run's stats/ beside it)")
    parser.add_argument("--gpt", required=True, help="a GPT component trained on seeded caption features")
    parser.add_argument("--seeds", type=int, default=4, help="sampling keys per caption (default 4)")
    parser.add_argument("--out", default=None, help="write the JSON here too")
    args = parser.parse_args(argv)
    result = measure(args.vq, args.gpt, args.seeds)
    text = json.dumps(result, indent=2)
    if args.out:
        with open(args.out, "w") as handle:
            handle.write(text + "\n")
    summary = {name: result[name] for name in ("clips", "decoded", "empty", "bone_error_cm", "bone_error_cm_worst_clip")}
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
