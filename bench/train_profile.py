"""Benchmark (not a test): where a training step's time goes, t2mjax against PyTorch, in one run.

    .venv/bin/python -m bench.train_profile [--vq-batch 4] [--gpt-batch 16] [--runs 5] [--threads 1,2]
        [--out bench/results/train_profile.md]

The VQ-VAE and the body GPT of bench/train_steps.py (same sizes, weights and batches). Each framework's step
is cut into cumulative parts, all timed in alternating rounds (bench.timing.measure_interleaved): the
forward (the loss), forward + backward (the loss and its gradients), the whole step (+ the optimizer
update; for t2mjax also the EMA codebook statistics, which the VQ's forward computes). Differences of
medians give each part's share. XLA's cost analysis of the compiled forward + backward counts the step's
FLOPs (the optimizer's are negligible); FLOPs over a variant's median is its achieved rate, set against
this machine's fp32 matmul rate measured in the same run (bench.run.machine_peaks: a 2048^3 jnp matmul).
A step at that rate cannot run much faster in fp32 on this CPU, whatever its layout.
"""

import argparse
import os
import sys
import time

import jax
import torch

from bench.run import machine_peaks, xla_counts
from bench.timing import machine, machine_line, measure_interleaved, print_section
from bench.train_steps import _sync, gpt_setup, vq_setup
from tests.reference import gpt_objective as reference_gpt_objective
from tests.reference import vq_objective as reference_vq_objective
from train import gpt_objective, steps, vq_objective

PARTS = ("forward", "forward+backward", "step")


def _jax_parts(loss_of, params, train_step, state, batch, key):
    """{part: call} for t2mjax: jitted loss, jitted value_and_grad, the project's jitted train step."""
    forward = jax.jit(loss_of)
    gradients = jax.jit(jax.value_and_grad(loss_of, has_aux=True))
    holder = {"state": state}

    def step():
        holder["state"], _ = _sync(train_step(holder["state"], batch, key))

    calls = {"forward": lambda: _sync(forward(params)), "forward+backward": lambda: _sync(gradients(params)),
             "step": step}
    for call in calls.values():
        call()  # compile outside the timed rounds
    return calls, xla_counts(jax.value_and_grad(loss_of, has_aux=True), params)[0]


def _torch_parts(model, loss_of, optimizer, threads):
    """{part: call} for PyTorch at `threads` intra-op threads: loss, loss + backward, + optimizer step."""

    def run(part):
        def call():
            torch.set_num_threads(threads)
            if part == "forward":
                with torch.no_grad():
                    loss_of()
                return
            optimizer.zero_grad()
            loss_of().backward()
            if part == "step":
                optimizer.step()

        return call

    return {part: run(part) for part in PARTS}


def vq_profile(batch_size, thread_counts):
    model, cfg, tcfg, state, x, dims = vq_setup(batch_size)
    x_jax, key = jax.numpy.asarray(x), jax.random.key(1)
    stats = state.get("vq_stats")

    def loss_of(params):
        return vq_objective.vq_loss(params, stats, cfg, tcfg.objective, x_jax, key)

    calls, flops = _jax_parts(loss_of, state["params"], steps.make_vq_train_step(cfg, tcfg), state,
                              {"features": x_jax}, key)
    ocfg = tcfg.optim
    optimizer = reference_vq_objective.adamw(model, ocfg.lr, (ocfg.b1, ocfg.b2), ocfg.weight_decay)
    x_torch = torch.from_numpy(x)
    torch_loss = lambda: reference_vq_objective.vq_loss(model, x_torch, dims)[0]  # noqa: E731
    variants = {"t2mjax": calls}
    variants.update({f"pytorch {n} thread{'s' if n > 1 else ''}": _torch_parts(model, torch_loss, optimizer, n)
                     for n in thread_counts})
    return variants, flops


def gpt_profile(batch_size, thread_counts):
    model, cfg, tcfg, state, batch = gpt_setup(batch_size)
    key = jax.random.key(1)
    plan = gpt_objective.draw_plan(key, batch, cfg, tcfg.objective)

    def loss_of(params):
        return gpt_objective.plan_loss(params, cfg, batch, plan)

    calls, flops = _jax_parts(loss_of, state["params"], steps.make_gpt_train_step(cfg, tcfg), state, batch, key)
    ocfg = tcfg.optim
    optimizer = torch.optim.AdamW(model.parameters(), lr=ocfg.lr, betas=(ocfg.b1, ocfg.b2),
                                  weight_decay=ocfg.weight_decay)
    plan_np = {k: jax.device_get(v) for k, v in plan.items()}
    cond, rows = torch.from_numpy(jax.device_get(batch["cond"]).copy()), jax.device_get(batch["ids"])
    torch_loss = lambda: reference_gpt_objective.gpt_loss(model, cond, rows, plan_np, cfg.num_vq,  # noqa: E731
                                                          cfg.block_size)[0]
    variants = {"t2mjax": calls}
    variants.update({f"pytorch {n} thread{'s' if n > 1 else ''}": _torch_parts(model, torch_loss, optimizer, n)
                     for n in thread_counts})
    return variants, flops


def _table(name, batch, variants, stats, flops, peak_gflops):
    rows = []
    for variant in variants:
        ms = {part: stats[f"{variant} / {part}"]["median_ms"] for part in PARTS}
        backward, update = ms["forward+backward"] - ms["forward"], ms["step"] - ms["forward+backward"]
        rate = flops / (ms["forward+backward"] * 1e-3) / 1e9
        rows.append(f"| {name} | {batch} | {variant} | {ms['forward']:,.0f} | {backward:,.0f} | {update:,.0f} | "
                    f"{ms['step']:,.0f} | {rate:,.0f} | {rate / peak_gflops:.0%} |")
    return rows


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--vq-batch", type=int, default=4)
    parser.add_argument("--gpt-batch", type=int, default=16)
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--budget-s", type=float, default=120.0, help="per model; at least one timed round")
    parser.add_argument("--threads", default=f"1,{os.cpu_count()}")
    parser.add_argument("--out", default=None, help="append this run's markdown section to this file")
    args = parser.parse_args(argv)
    thread_counts = [int(n) for n in args.threads.split(",")]

    before = machine()
    peaks = machine_peaks(quick=True)
    rows = []
    for name, profile, batch in (("VQ-VAE 310-d, 64-frame windows", vq_profile, args.vq_batch),
                                 ("body GPT, SEED_CONFIG", gpt_profile, args.gpt_batch)):
        variants, flops = profile(batch, thread_counts)
        calls = {f"{variant} / {part}": call for variant, parts in variants.items() for part, call in parts.items()}
        stats = measure_interleaved(calls, runs=args.runs, warmup=1, budget_s=args.budget_s)
        rows.append(f"| {name} | {batch} | XLA cost analysis | {flops / 1e9:,.1f} GFLOP per forward + backward "
                    "| | | | | |")
        rows.extend(_table(name, batch, variants, stats, flops, peaks["matmul_gflops"]))
        print("\n".join(rows[-len(variants) - 1:]), flush=True)
    after = machine()
    command = " ".join([".venv/bin/python -m bench.train_profile"] + (argv if argv is not None else sys.argv[1:]))
    text = "\n".join([
        f"## Profile of {time.strftime('%Y-%m-%d %H:%M')}",
        "",
        "    " + command,
        "",
        f"{machine_line(before, after)}; jax {jax.__version__}, torch {torch.__version__}. "
        f"Measured in this run: fp32 matmul {peaks['matmul_gflops']:.0f} GFLOP/s (2048^3 jnp matmul, median; "
        f"best {peaks['matmul_best_gflops']:.0f}).",
        "",
        "Median ms of each part (differences of the cumulative parts' medians, timed in alternating rounds), and the",
        "forward + backward's achieved rate (XLA's FLOP count over that variant's forward + backward median):",
        "",
        "| model | batch | variant | forward ms | backward ms | optimizer ms | step ms | GFLOP/s | of matmul peak |",
        "|---|---|---|---|---|---|---|---|---|",
        *rows,
        "",
    ])
    print_section(text, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
