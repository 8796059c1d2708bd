"""Benchmark (not a test): training steps/s of the VQ-VAE and the body GPT at the released sizes, the jitted
t2mjax step (train/steps.py) against a PyTorch loop of the same step, same weights, in one run.

    .venv/bin/python -m bench.train_steps [--vq-batch 4] [--gpt-batch 16] [--runs 5] [--threads 1,2]
        [--out bench/results/train_steps.md [--append]]

VQ: VQConfig(input_width=310) (released sizes, 19.6 M parameters), windows of 64 frames (train_vq.py's
--window-size), SmoothL1 + 0.5 position term + 0.02 commitment, EMA codebook update, AdamW (0.9, 0.99).
GPT: gpt.SEED_CONFIG (8 blocks x 512, 26 M parameters), rows of 49 tokens + END + PAD, pkeep 0.5, AdamW (0.5, 0.9).
PyTorch: tests/reference modules with torch.optim.AdamW; the GPT loss is train_t2m_trans.py's per-sample
loop, with dropout off (t2mjax trains without dropout, see docs/TRAINING.md). One step = forward, loss,
backward, optimizer update, and for JAX the block_until_ready on the new state. The two are timed in
alternation (bench.timing.measure_interleaved), so they see the same load on a shared machine.
"""

import argparse
import json
import os
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np
import torch


from bench.timing import machine, measure_interleaved
from convert import gpt as convert_gpt
from convert import vq as convert_vq
from t2mjax import gpt
from tests.reference import gpt as reference_gpt
from tests.reference import gpt_objective as reference_gpt_objective
from tests.reference import vq_objective as reference_vq_objective
from tests.reference.vq import ReferenceVQVAE
from train import gpt_objective, steps, vq_objective

WINDOW = 64


def _sync(tree):
    jax.block_until_ready(tree)
    return tree


def _torch_variants(torch_step, thread_counts):
    """One call per torch thread count; each sets its count first (they are timed in alternation)."""

    def variant(threads):
        def call():
            torch.set_num_threads(threads)
            torch_step()

        return call

    return {f"pytorch {n} thread{'s' if n > 1 else ''}": variant(n) for n in thread_counts}


def vq_setup(batch_size, seed=0):
    """(torch model, cfg, tcfg, first state, features [B, WINDOW, 310], position dims): the same weights both sides."""
    torch.manual_seed(seed)
    model = ReferenceVQVAE(input_width=310)
    variables, cfg = convert_vq.convert_state_dict({k: v.numpy() for k, v in model.state_dict().items()})
    dims = tuple(range(5, 95))  # a stand-in for the active local positions; only the count matters here
    tcfg = steps.VQTrainConfig(vq_objective.VQObjective(dims))
    x = np.random.default_rng(seed).standard_normal((batch_size, WINDOW, 310)).astype(np.float32)
    return model, cfg, tcfg, steps.init_vq_state(jax.random.key(0), cfg, tcfg, x, variables), x, dims


def vq_calls(batch_size, thread_counts, seed=0):
    """({'t2mjax', 'pytorch N threads'...} step calls, compile seconds) for the released-size 310-d VQ-VAE."""
    model, cfg, tcfg, state, x, dims = vq_setup(batch_size, seed)
    holder = {"state": state}
    train_step = steps.make_vq_train_step(cfg, tcfg)
    batch = {"features": jnp.asarray(x)}
    start = time.perf_counter()
    _sync(train_step(holder["state"], batch, jax.random.key(1)))
    compile_s = time.perf_counter() - start

    def jax_step():
        holder["state"], metrics = _sync(train_step(holder["state"], batch, jax.random.key(1)))

    ocfg = tcfg.optim
    optimizer = reference_vq_objective.adamw(model, ocfg.lr, (ocfg.b1, ocfg.b2), ocfg.weight_decay)
    x_torch = torch.from_numpy(x)

    def torch_step():
        loss, _ = reference_vq_objective.vq_loss(model, x_torch, dims)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()

    return {"t2mjax": jax_step, **_torch_variants(torch_step, thread_counts)}, compile_s


def gpt_setup(batch_size, seed=0):
    """(torch model, cfg, tcfg, first state, batch): the seed-config body GPT, the same weights on both sides."""
    cfg = gpt.SEED_CONFIG
    model = reference_gpt.randomize_(reference_gpt.from_config(cfg), seed)  # eval(): dropout off
    variables, _, _ = convert_gpt.convert_state_dict(reference_gpt.state_dict_numpy(model), n_head=cfg.n_head)
    tcfg = steps.GPTTrainConfig()
    rng = np.random.default_rng(seed)
    batch = {"ids": jnp.asarray(rng.integers(0, cfg.num_vq, (batch_size, cfg.max_context)), jnp.int32),
             "length": jnp.full((batch_size,), cfg.max_context - 1, jnp.int32),
             "cond": jnp.asarray(rng.standard_normal((batch_size, cfg.clip_dim)), jnp.float32)}
    return model, cfg, tcfg, steps.init_gpt_state(jax.random.key(0), cfg, tcfg, variables["params"]), batch


def gpt_calls(batch_size, thread_counts, seed=0):
    """({'t2mjax', 'pytorch N threads'...} step calls, compile seconds) for the seed-config body GPT."""
    model, cfg, tcfg, state, batch = gpt_setup(batch_size, seed)
    holder = {"state": state}
    train_step = steps.make_gpt_train_step(cfg, tcfg)
    start = time.perf_counter()
    _sync(train_step(holder["state"], batch, jax.random.key(1)))
    compile_s = time.perf_counter() - start

    def jax_step():
        holder["state"], metrics = _sync(train_step(holder["state"], batch, jax.random.key(1)))

    plan = {k: np.asarray(v) for k, v in gpt_objective.draw_plan(jax.random.key(2), batch, cfg, tcfg.objective).items()}
    ocfg = tcfg.optim
    optimizer = torch.optim.AdamW(model.parameters(), lr=ocfg.lr, betas=(ocfg.b1, ocfg.b2),
                                  weight_decay=ocfg.weight_decay)
    cond, rows = torch.from_numpy(np.array(batch["cond"])), np.asarray(batch["ids"])

    def torch_step():
        loss, _, _ = reference_gpt_objective.gpt_loss(model, cond, rows, plan, cfg.num_vq, cfg.block_size)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()

    return {"t2mjax": jax_step, **_torch_variants(torch_step, thread_counts)}, compile_s


def _rows(name, batch, stats, compile_s):
    """One table row per variant; the speed-up is against the fastest PyTorch variant."""
    best_torch = min(v["median_ms"] for k, v in stats.items() if k != "t2mjax")
    rows = []
    for variant, values in stats.items():
        ms = values["median_ms"]
        speed = f"{best_torch / ms:.2f}x" if variant == "t2mjax" else ""
        compiled = f"{compile_s:.1f}" if variant == "t2mjax" else ""
        rows.append(f"| {name} | {batch} | {variant} | {ms:,.0f} ({values['q1_ms']:,.0f}-{values['q3_ms']:,.0f}) | "
                    f"{values['min_ms']:,.0f} | {1e3 / ms:.2f} | {speed} | {compiled} |")
    return rows


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--vq-batch", type=int, default=4)
    parser.add_argument("--gpt-batch", type=int, default=16)
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--budget-s", type=float, default=120.0, help="per model; at least one timed round")
    parser.add_argument("--threads", default=f"1,{os.cpu_count()}",
                        help="torch intra-op thread counts, each timed as its own variant")
    parser.add_argument("--out", default=None, help="write the markdown table here")
    parser.add_argument("--append", action="store_true", help="add this run's section to --out instead of replacing it")
    args = parser.parse_args(argv)
    thread_counts = [int(n) for n in args.threads.split(",")]

    before = machine()
    results, rows = {}, []
    for name, make, batch in (("VQ-VAE 310-d, released sizes, 64-frame windows", vq_calls, args.vq_batch),
                              ("body GPT, SEED_CONFIG, 51 positions", gpt_calls, args.gpt_batch)):
        calls, compile_s = make(batch, thread_counts)
        stats = measure_interleaved(calls, runs=args.runs, warmup=1, budget_s=args.budget_s)
        results[name] = {"batch": batch, "compile_s": compile_s, **stats}
        rows.extend(_rows(name, batch, stats, compile_s))
        print("\n".join(rows[-len(stats):]), flush=True)
    after = machine()
    flags = os.environ.get("XLA_FLAGS")
    command = " ".join(([f'XLA_FLAGS="{flags}"'] if flags else []) + [".venv/bin/python -m bench.train_steps"]
                       + (argv if argv is not None else sys.argv[1:]))
    text = "\n".join([
        *([] if args.append else ["# Training steps: t2mjax (jitted optax step) against PyTorch (the same step, "
                                  "torch.optim.AdamW)", "", __doc__.split("\n\n", 2)[2].strip(), ""]),
        *([""] if args.append else []),
        f"## Run of {time.strftime('%Y-%m-%d %H:%M')}",
        "",
        "    " + command,
        "",
        f"Machine: {before['processor']}, {before['cpu_count']} CPUs, load average {before['load_average'][0]:.1f} "
        f"before and {after['load_average'][0]:.1f} after the run (the machine is shared); jax {jax.__version__}, "
        f"torch {torch.__version__} (intra-op threads {args.threads}; XLA uses its own pool over all cores).",
        "",
        "Median ms per step (quartiles), the fastest step, and steps/s from the median; all variants of a model",
        "are timed in alternating rounds. The speed-up is t2mjax's median against the fastest PyTorch median:",
        "",
        "| model | batch | variant | ms per step | fastest ms | steps/s | speed-up | t2mjax compile s |",
        "|---|---|---|---|---|---|---|---|",
        *rows,
        "",
        f"Runs per model: {', '.join(str(r['t2mjax']['runs']) for r in results.values())}.",
        "",
    ])
    print(json.dumps({name: {k: (v["median_ms"] if isinstance(v, dict) else v) for k, v in r.items()}
                      for name, r in results.items()}))
    if args.out:
        os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
        with open(args.out, "a" if args.append else "w") as handle:
            handle.write(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
