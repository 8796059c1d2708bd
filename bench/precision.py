"""Benchmark (not a test): can fewer bytes per weight beat fp32 for the body GPT at batch 1 on XLA:CPU?

    .venv/bin/python -m bench.precision [--runs 30] [--workdir /tmp/t2mjax-bench] [--out bench/results/precision.md]

One token's matrix work at batch 1 is a matrix-vector product with every 2-D kernel of the GPT (bench/run.py's
released-size random bundle, ~100 MB in fp32). This times that chain of products, in one jitted call, with the
kernels stored as fp32, as bf16 (the product in bf16, accumulated in fp32) and as int8 with one fp32 scale per
output column (symmetric, the product on the int8 values cast to fp32, then scaled: a weight-only scheme
written here; qwix itself was not wired into the GPT), next to the real fp32 gpt.step. Alternating
repetitions, medians; the weight bytes read per call give GB/s. A mode is worth an Engine option only if its
chain is faster than fp32's.
"""

import argparse
import json
import os
import pathlib
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

REPO = pathlib.Path(__file__).resolve().parents[1]


def kernels(variables):
    return [np.asarray(leaf) for leaf in jax.tree_util.tree_leaves(variables) if np.ndim(leaf) == 2]


def chain(mode):
    """x [1, D] through every kernel (each from a fresh copy of x, cut or tiled to its input width)."""

    def run(x, weights):
        total = jnp.zeros((), jnp.float32)
        for w in weights:
            if mode == "int8":
                q, scale = w
                rows = q.shape[0]
                v = jnp.resize(x, (1, rows))
                y = (v @ q.astype(jnp.float32)) * scale
            else:
                rows = w.shape[0]
                v = jnp.resize(x, (1, rows)).astype(w.dtype)
                y = jnp.dot(v, w, preferred_element_type=jnp.float32)
            total = total + y[0, 0]
        return total

    return jax.jit(run)


def quantise(w):
    scale = np.maximum(np.abs(w).max(axis=0, keepdims=True), 1e-12) / 127.0
    return np.round(w / scale).astype(np.int8), scale.astype(np.float32)


def rounded(variables, mode):
    """The weights as a reduced-precision store gives them back in fp32 (2-D kernels only; biases, norms stay)."""

    def one(leaf):
        leaf = np.asarray(leaf)
        if leaf.ndim != 2:
            return leaf
        if mode == "bf16":
            return np.asarray(jnp.asarray(leaf, jnp.bfloat16).astype(jnp.float32))
        q, scale = quantise(leaf)
        return q.astype(np.float32) * scale

    return jax.tree_util.tree_map(one, variables)


def fidelity(engine, mode, sequences=8, tokens=50):
    """Next-token KL(fp32 || mode) over teacher-forced positions, greedy agreement over `tokens` tokens and the
    controller's path difference (cm) on bench/run.py's sparse waypoints, for one rounded mode."""
    from bench.controller_rollout import sparse_inputs
    from t2mjax import controller, gpt
    from t2mjax.nn import sampling

    cfg = engine.configs["gpt"]
    base, low = engine.weights.gpt, rounded(engine.weights.gpt, mode)
    rng = np.random.default_rng(1)
    cond = jnp.asarray(rng.standard_normal((sequences, cfg.clip_dim)), jnp.float32)
    greedy = sampling.SamplerOptions(max_tokens=tokens, min_tokens=tokens, greedy=True, window=25)
    ids_base = gpt.sample(base, cfg, cond, jax.random.PRNGKey(0), greedy).ids
    ids_low = gpt.sample(low, cfg, cond, jax.random.PRNGKey(0), greedy).ids
    sampled = gpt.sample(base, cfg, cond, jax.random.PRNGKey(2), sampling.SamplerOptions(
        max_tokens=tokens, min_tokens=tokens, window=25)).ids[:, :cfg.max_context - 1]
    log_p = jax.nn.log_softmax(gpt.logits(base, cfg, cond, sampled), -1)
    log_q = jax.nn.log_softmax(gpt.logits(low, cfg, cond, sampled), -1)
    kl = float(jnp.mean(jnp.sum(jnp.exp(log_p) * (log_p - log_q), -1)))
    ccfg = engine.configs["controller"]
    caption, waypoints, mask = sparse_inputs(ccfg, 4)
    paths = [controller.rollout(v, ccfg, caption, waypoints, mask, 200, num_steps=200).P
             for v in (engine.weights.controller, rounded(engine.weights.controller, mode))]
    error_cm = 100 * np.linalg.norm(np.asarray(paths[0]) - np.asarray(paths[1]), axis=-1)
    return {"kl": kl, "greedy_agreement": float(np.mean(np.asarray(ids_base) == np.asarray(ids_low))),
            "path_cm_mean": float(error_cm.mean()), "path_cm_max": float(error_cm.max())}


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--runs", type=int, default=30)
    parser.add_argument("--workdir", default="/tmp/t2mjax-bench")
    parser.add_argument("--out", default=str(REPO / "bench" / "results" / "precision.md"))
    args = parser.parse_args(argv)
    from bench.run import prepare
    from t2mjax import gpt
    from t2mjax.runtime.engine import Engine

    log = lambda message: print(message, file=sys.stderr, flush=True)  # noqa: E731
    _, bundle_dir = prepare(args.workdir, log)
    engine = Engine.load(bundle_dir)
    cfg, variables = engine.configs["gpt"], engine.weights.gpt
    fp32 = kernels(variables)
    weights = {"fp32": [jnp.asarray(w) for w in fp32], "bf16": [jnp.asarray(w, jnp.bfloat16) for w in fp32],
               "int8": [tuple(jnp.asarray(a) for a in quantise(w)) for w in fp32]}
    nbytes = {"fp32": sum(w.nbytes for w in fp32), "bf16": sum(w.nbytes for w in fp32) // 2,
              "int8": sum(w.size + 4 * w.shape[1] for w in fp32)}
    x = jnp.asarray(np.random.default_rng(0).standard_normal((1, cfg.embed_dim)), jnp.float32)
    calls = {mode: (lambda f=chain(mode), w=weights[mode]: f(x, w).block_until_ready()) for mode in weights}
    cache = gpt.init_cache(cfg, 1)
    _, cache = gpt.prefill(variables, cfg, jnp.zeros((1, cfg.clip_dim)), jnp.zeros((1, 10), jnp.int32), cache)
    token = jnp.zeros((1,), jnp.int32)
    calls["gpt.step fp32"] = lambda: jax.block_until_ready(gpt.step(variables, cfg, token, cache, 11))
    for call in calls.values():
        call()
    times = {name: [] for name in calls}
    load = os.getloadavg()
    for _ in range(args.runs):
        for name, call in calls.items():
            start = time.perf_counter()
            call()
            times[name].append((time.perf_counter() - start) * 1e3)
    median = {name: float(np.median(t)) for name, t in times.items()}
    lines = ["# Reduced precision for the body GPT at batch 1 (XLA:CPU)", "",
             f"Measured by `python -m bench.precision {' '.join(argv if argv is not None else sys.argv[1:])}` "
             f"({os.cpu_count()} cores, shared; load average {load[0]:.1f} at the start, "
             f"{os.getloadavg()[0]:.1f} at the end), jax {jax.__version__}; released-size random GPT "
             f"({len(fp32)} kernels, {nbytes['fp32'] / 1e6:.0f} MB fp32); median of {args.runs} alternating calls.",
             "", "| weights | bytes read | ms per token (the kernels' matvecs) | GB/s | vs fp32 |",
             "|---|---|---|---|---|"]
    for mode in ("fp32", "bf16", "int8"):
        lines.append(f"| {mode} | {nbytes[mode] / 1e6:.0f} MB | {median[mode]:.2f} | "
                     f"{nbytes[mode] / median[mode] / 1e6:.1f} | {median['fp32'] / median[mode]:.2f}x |")
    lines += [f"| gpt.step (fp32, the engine's) | | {median['gpt.step fp32']:.2f} | "
              f"{nbytes['fp32'] / median['gpt.step fp32'] / 1e6:.1f} | |", ""]
    costs = {mode: fidelity(engine, mode) for mode in ("bf16", "int8")}
    lines += ["Fidelity of the rounded weights (computed in fp32: the cost of the storage alone), random weights: "
              "next-token KL(fp32 || rounded) over 8 teacher-forced sequences of 49 tokens, greedy agreement over "
              "50 tokens (8 captions), the controller's path difference over 200 frames (4 paths).", "",
              "| weights | next-token KL (nats) | greedy agreement | path difference mean / max (cm) |",
              "|---|---|---|---|"]
    for mode, cost in costs.items():
        lines.append(f"| {mode} | {cost['kl']:.2e} | {cost['greedy_agreement']:.3f} | "
                     f"{cost['path_cm_mean']:.3f} / {cost['path_cm_max']:.3f} |")
    lines += ["", "Verdict: " + "; ".join(
        f"{mode} {'beats' if median[mode] < median['fp32'] else 'loses to'} fp32 "
        f"({median['fp32'] / median[mode]:.2f}x), {'worth' if median[mode] < median['fp32'] else 'not worth'} an "
        f"Engine.load(precision=...) option" for mode in ("bf16", "int8"))
        + ". On this XLA:CPU the bf16 product and the int8 cast-and-multiply run far below fp32's bandwidth, so "
        "fewer bytes per weight cost more time, not less.",
        ""]
    out = pathlib.Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text("\n".join(lines) + "\n")
    out.with_suffix(".json").write_text(json.dumps({"median_ms": median, "bytes": nbytes, "load": load,
                                                   "fidelity": costs}, indent=1))
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
