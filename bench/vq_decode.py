"""Benchmark (not a test): VQ-VAE decode of N tokens, jitted JAX against the PyTorch reference, same weights.

    .venv/bin/python -m bench.vq_decode [--tokens 50] [--batches 1,32,256] [--runs 5] [--out result.json]

Random weights at the released sizes (310-d, width 512, 512 codes). Per batch size: median / min wall time
of `--runs` calls after warm-up for torch eager (no_grad), JAX `decode` (jit, exact length) and JAX
`decode_padded` at the token bucket (the shape a multi-length batch runs at); JAX compile time; and the max
abs difference between the two outputs. A measurement stops early once it has used `--budget-s` seconds
(at least one timed run), so large batches on a small CPU finish; `runs` in the JSON says how many it took.
"""

import argparse
import json
import os
import platform
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np
import torch


from bench.timing import measure
from convert.vq import convert_state_dict
from t2mjax.core import buckets
from t2mjax import vq
from tests.reference.vq import ReferenceVQVAE


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--tokens", type=int, default=50)
    parser.add_argument("--batches", default="1,32,256")
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--warmup", type=int, default=1)
    parser.add_argument("--budget-s", type=float, default=30.0)
    parser.add_argument("--input-width", type=int, default=310)
    parser.add_argument("--out", help="write the JSON here as well as to stdout")
    args = parser.parse_args(argv)

    torch.manual_seed(0)
    ref = ReferenceVQVAE(input_width=args.input_width).eval()
    with torch.no_grad():
        ref.vqvae.quantizer.codebook.normal_(0.0, 0.1)
    variables, cfg = convert_state_dict({k: v.numpy() for k, v in ref.state_dict().items()})
    variables = jax.device_put(variables)
    decode = jax.jit(vq.decode, static_argnums=1)
    decode_padded = jax.jit(vq.decode_padded, static_argnums=1)
    bucket = buckets.token_bucket(args.tokens)

    results = []
    rng = np.random.default_rng(0)
    for batch in (int(b) for b in args.batches.split(",")):
        ids = rng.integers(0, cfg.nb_code, size=(batch, args.tokens))
        ids_jax = jnp.asarray(ids, jnp.int32)
        padded_ids, lengths = vq.pad_token_rows(list(ids), max_tokens=bucket)
        padded_ids, lengths = jnp.asarray(padded_ids), jnp.asarray(lengths)
        ids_torch = torch.from_numpy(ids)

        t0 = time.perf_counter()
        jax_out = np.asarray(decode(variables, cfg, ids_jax))
        compile_s = time.perf_counter() - t0
        with torch.no_grad():
            torch_out = ref.decode(ids_torch).numpy()
        row = {
            "batch": batch,
            "jax_first_call_s": compile_s,
            "max_abs_diff": float(np.abs(jax_out - torch_out).max()),
            "jax": measure(lambda: decode(variables, cfg, ids_jax).block_until_ready(), args.runs, args.warmup, args.budget_s),
            "jax_padded": measure(
                lambda: decode_padded(variables, cfg, padded_ids, lengths).block_until_ready(),
                args.runs, args.warmup, args.budget_s,
            ),
        }
        with torch.no_grad():
            row["torch"] = measure(lambda: ref.decode(ids_torch), args.runs, args.warmup, args.budget_s)
        row["speedup_jax_vs_torch"] = row["torch"]["median_ms"] / row["jax"]["median_ms"]
        results.append(row)
        print(f"batch {batch}: jax {row['jax']['median_ms']:.1f} ms, padded {row['jax_padded']['median_ms']:.1f} ms, "
              f"torch {row['torch']['median_ms']:.1f} ms", file=sys.stderr)

    report = {
        "what": f"VQ decode {args.tokens} tokens -> {4 * args.tokens} frames, random weights, released sizes",
        "config": cfg.to_dict(),
        "padded_bucket_tokens": bucket,
        "jax_device": str(jax.devices()[0]),
        "jax_version": jax.__version__,
        "torch_version": torch.__version__,
        "torch_threads": torch.get_num_threads(),
        "cpu_count": os.cpu_count(),
        "machine": platform.machine(),
        "load_average_at_end": os.getloadavg(),
        "results": results,
    }
    text = json.dumps(report, indent=2)
    print(text)
    if args.out:
        with open(args.out, "w") as handle:
            handle.write(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
