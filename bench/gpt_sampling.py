"""Benchmark: 50-token body-GPT sampling, t2mjax's cached batched sampler vs the reference's uncached sample().

Config: the published body GPT (4 blocks per half = 8 blocks, 512 d, 8 heads, block 51, num_vq 512) with
random weights. The reference (tests/reference/gpt.py) runs the original loop: batch 1, greedy, the whole
prefix recomputed at every step. t2mjax runs greedy and plain multinomial at several batch sizes, with
min_tokens = 50 so every row produces 50 tokens. Compilation is excluded (one warm-up call); each figure is
the median of --runs timed calls. Prints JSON.

    .venv/bin/python -m bench.gpt_sampling [--runs 5] [--batches 1,32,256] [--reference-runs 3]
        [--torch-threads N] [--out F]
"""

import argparse
import json
import os
import platform
import time


import jax
import numpy as np

from bench.timing import measure
from t2mjax import gpt
from t2mjax.nn.sampling import SamplerOptions

TOKENS = 50


def median_seconds(function, runs):
    """(median, all runs) in seconds; the callers have already warmed the function up."""
    summary = measure(function, runs=runs, warmup=0)
    return summary["median_ms"] / 1e3, [ms / 1e3 for ms in summary["all_ms"]]


def bench_reference(cfg, runs, seed):
    import torch

    from convert.gpt import convert_state_dict
    from tests.reference import gpt as reference

    torch.manual_seed(seed)
    model = reference.from_config(cfg)
    params, _, _ = convert_state_dict(reference.state_dict_numpy(model), cfg.n_head)
    cond = torch.from_numpy(np.random.default_rng(seed).normal(size=(1, cfg.clip_dim)).astype(np.float32))
    tokens = model.sample(cond, False)
    seconds, times = median_seconds(lambda: model.sample(cond, False), runs)
    result = {
        "impl": "reference torch sample() (uncached, batch 1, greedy)",
        "batch": 1, "tokens": int(tokens.shape[1]), "median_s": seconds, "runs_s": times,
        "ms_per_sample": 1e3 * seconds, "torch_threads": torch.get_num_threads(),
    }
    return result, params, cond.numpy(), tokens.numpy()


def bench_jax(params, cfg, batch, greedy, runs, seed):
    cond = np.random.default_rng(seed).normal(size=(batch, cfg.clip_dim)).astype(np.float32)
    options = SamplerOptions(max_tokens=TOKENS, min_tokens=TOKENS, greedy=greedy)
    key = jax.random.key(seed)

    def call():
        return jax.block_until_ready(gpt.sample(params, cfg, cond, key, options))

    start = time.perf_counter()
    output = call()
    compile_s = time.perf_counter() - start
    seconds, times = median_seconds(call, runs)
    return {
        "impl": f"t2mjax cached sampler ({'greedy' if greedy else 'multinomial'})",
        "batch": batch, "tokens": int(output.lengths.min()), "median_s": seconds, "runs_s": times,
        "ms_per_sample": 1e3 * seconds / batch, "first_call_s (compile + run)": compile_s,
    }


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--reference-runs", type=int, default=3)
    parser.add_argument("--batches", default="1,32,256")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--torch-threads", type=int, default=None, help="torch.set_num_threads for the reference")
    parser.add_argument("--out", default=None)
    args = parser.parse_args(argv)
    cfg = gpt.SEED_CONFIG
    if args.torch_threads:
        import torch

        torch.set_num_threads(args.torch_threads)
    reference_result, params, cond, reference_tokens = bench_reference(cfg, args.reference_runs, args.seed)

    # The same condition through both greedy samplers must give the same tokens (a sanity check).
    same = gpt.sample(params, cfg, cond, jax.random.key(0), SamplerOptions(max_tokens=TOKENS, greedy=True))
    agree = np.array_equal(np.asarray(same.ids[0, : int(same.lengths[0])]), reference_tokens[0])

    results = [reference_result]
    for batch in (int(b) for b in args.batches.split(",")):
        for greedy in (True, False):
            results.append(bench_jax(params, cfg, batch, greedy, args.runs, args.seed))
    for result in results[1:]:
        result["speedup_per_sample_vs_reference"] = reference_result["ms_per_sample"] / result["ms_per_sample"]
    report = {
        "config": cfg.to_dict(),
        "tokens": TOKENS,
        "greedy_tokens_match_reference": bool(agree),
        "jax_backend": jax.default_backend(),
        "jax_devices": [str(device) for device in jax.devices()],
        "cpu_count": os.cpu_count(),
        "load_average": os.getloadavg(),
        "python": platform.python_version(),
        "results": results,
    }
    text = json.dumps(report, indent=2)
    print(text)
    if args.out:
        with open(args.out, "w") as handle:
            handle.write(text + "\n")


if __name__ == "__main__":
    main()
