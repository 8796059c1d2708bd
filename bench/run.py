"""The benchmark, in one command: t2mjax against the PyTorch eager pipeline, stage by stage and end to end,
on this machine's CPU, with the same random weights at the released sizes, in one run.

    .venv/bin/python -m bench.run [--quick] [--batches 1,32,256] [--workdir DIR] [--wait-load 2.0 --wait-s 600]

writes bench/results.json and bench/RESULTS.md (the README includes the table). About 3 minutes with
--quick on an idle 2-core CPU, longer without.

What is measured (benchmarks, never tests; times are wall clock after warm-up, median and IQR / min-max):
- Weights: tests/synthetic_assets.py's released-size models (CLIP ViT-B/32 text tower, 8-block 512-d body GPT
  with 512 codes, 310-d VQ-VAE of width 512, the ~2 M-parameter controller), random, written once to
  --workdir in the published file layout; `convert.build_bundle` turns them into the bundle t2mjax loads,
  and bench/torch_pipeline.py loads the very same files into the PyTorch reference modules.
- Stages, at each batch size: CLIP text (clip.encode_text: the ids cut to the 16-token bucket that holds
  every caption's end), controller rollout (200 frames, 8 waypoints), body GPT
  sampling (exactly 50 tokens on both sides: t2mjax with min_tokens = max_tokens = 50, the reference's own
  sample() with END's logit at -inf; plain multinomial on both), VQ decode (50 tokens -> 200 frames),
  recompose (200 frames). The reference GPT sampler is batch 1 only, as the original is: its batched
  figure is its batch-1 rate (B calls).
- End to end, 200 frames: t2mjax's Engine.generate (new captions every call, so CLIP runs; the engine's
  frame bucket for T = 200 is 256 frames, of which it steps 200 and for which it samples ceil(200 / 4) = 50
  tokens, and rows whose body ran out of travel get follow-up rounds, counted in the JSON) and, for batches, also with captions seen before (cached features: CLIP
  skipped, as in a `t2mjax batch` job list that repeats captions). The PyTorch pipeline: the six stages in
  sequence at batch 1 (its batched rate is its batch-1 rate).
- Threads: torch.set_num_threads(os.cpu_count()) with OMP_WAIT_POLICY=PASSIVE (unless set already; see
  the comment at the imports); XLA's CPU client uses every core by default.
- Memory: the process RSS high-water mark over each measurement (bench/timing.PeakRSS: it includes the
  weights already resident and both frameworks' buffers, so read growth_mb for the stage's own working set).
- Profile: per-stage share of t2mjax's end-to-end time, measured on the engine's own jitted pieces doing
  the first pass's work, and each stage's distance from its roofline: FLOPs over this machine's measured fp32
  matmul rate (a 2048^3 jnp matmul, in this run) or bytes over its measured matrix-vector bandwidth (a
  128 MB jnp matvec, in this run), whichever is larger. FLOPs and bytes are counted analytically for the
  GPT and the controller (their loops defeat XLA's cost analysis) and by XLA's cost_analysis for the rest.
"""

import argparse
import dataclasses
import json
import os
import pathlib
import sys
import time

REPO = pathlib.Path(__file__).resolve().parents[1]
# torch's OpenMP threads spin-wait by default: on a machine whose cores are shared, a spinning thread whose
# partner was descheduled stalls every parallel region (a 51-position GPT forward went from ~60 ms to
# ~1.3 s at 2 threads under a load of 4). Passive waiting removes that without slowing the idle case much.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402

from bench.controller_rollout import sparse_inputs  # noqa: E402
from bench.timing import PeakRSS, machine, measure, measure_interleaved  # noqa: E402
from bench.torch_pipeline import TorchPipeline  # noqa: E402
from t2mjax.core import buckets  # noqa: E402
from t2mjax.text import clip, tokenizer
from t2mjax.geometry import constraints
from t2mjax import gpt, vq, warp
from t2mjax.runtime import pipeline, requests
from t2mjax import controller as ctrl  # noqa: E402
from t2mjax.runtime.engine import Engine  # noqa: E402
from t2mjax.nn.sampling import SamplerOptions  # noqa: E402

T = 200
TOKENS = T // 4
STAGES = ("clip_text", "controller", "gpt_sampling", "vq_decode", "recompose")
PUBLISHED_A100_MS = {"clip_text": 7.40, "controller": 179.73, "gpt_sampling": 217.00, "vq_decode": 1.51,
                     "recompose": 7.76, "end_to_end": 413.4}
GOALS = {"cpu": {"e2e_batch1_ms": 350.0, "e2e_speedup": 5.0, "batched_clips_per_s": 12.0},
         "gpu": {"e2e_batch1_ms": 20.0, "e2e_speedup": None, "batched_clips_per_s": 2000.0}}


# ------------------------------------------------------------------------------------------ set-up

def prepare(workdir, log):
    """Released-size synthetic assets and their bundle under workdir (built once, reused after)."""
    from convert.build_bundle import build_bundle
    from tests.synthetic_assets import build_synthetic_assets

    workdir = pathlib.Path(workdir)
    paths = {"assets": str(workdir / "assets"), "clip": str(workdir / "clip-text")}
    bundle_dir = workdir / "bundle"
    done = workdir / "READY"
    if not done.exists():
        log(f"building released-size random assets and their bundle in {workdir} (once)")
        paths = build_synthetic_assets(workdir, "released", seed=0, force=True)
        build_bundle(paths["assets"], paths["clip"], str(bundle_dir), force=True, verify_md5=False, log=log)
        done.write_text("assets, clip-text and bundle are complete\n")
    return paths, str(bundle_dir)


def captions_for(batch, tag):
    return [f"a person walks forward and turns, take {tag} row {b}" for b in range(batch)]


def waypoint_lists(waypoints_BK3):
    return [constraints.from_waypoints([(int(f), float(x), float(z)) for f, x, z in rows]) for rows in waypoints_BK3]


def machine_peaks(quick):
    """Measured fp32 matmul rate (GFLOP/s) and matrix-vector bandwidth (GB/s) through jnp on this CPU.

    The bandwidth is measured at two working-set sizes: 128 MiB (far beyond L2, like the body GPT's 100 MB of
    weights read once per token) and 8 MiB (the controller's weights, read once per frame).
    """
    n = 8192 if jax.default_backend() == "gpu" else 2048
    a = jax.random.normal(jax.random.key(0), (n, n), jnp.float32)
    b = jax.random.normal(jax.random.key(1), (n, n), jnp.float32)
    matmul = jax.jit(jnp.matmul)
    mm = measure(lambda: matmul(a, b).block_until_ready(), runs=5 if quick else 10, warmup=2)
    peaks = {"matmul_n": n, "matmul_gflops": 2 * n ** 3 / (mm["median_ms"] * 1e-3) / 1e9,
             "matmul_best_gflops": 2 * n ** 3 / (mm["min_ms"] * 1e-3) / 1e9}
    for label, (rows, cols) in (("matvec", (8192, 4096)), ("matvec_8mib", (2048, 1024))):
        w = jax.random.normal(jax.random.key(2), (rows, cols), jnp.float32)
        x = jax.random.normal(jax.random.key(3), (cols,), jnp.float32)
        repeats = 10 if rows * cols > 1 << 22 else 200
        mv = measure(lambda: matmul(w, x).block_until_ready(), runs=repeats if quick else 2 * repeats, warmup=2)
        peaks[f"{label}_shape"] = [rows, cols]
        peaks[f"{label}_gbps"] = 4 * rows * cols / (mv["median_ms"] * 1e-3) / 1e9
        peaks[f"{label}_best_gbps"] = 4 * rows * cols / (mv["min_ms"] * 1e-3) / 1e9
    return peaks


# ------------------------------------------------------------------------------------------ analytic counts

def gpt_counts(cfg, batch, tokens, cached=True):
    """(FLOPs, weight bytes) of sampling `tokens` tokens: cached (one position per step) or uncached (the
    whole prefix recomputed each step, the head on every position, as the reference does)."""
    d, blocks, vocab = cfg.embed_dim, 2 * cfg.num_layers, cfg.num_vq + 1
    block_weights = 12 * d * d  # q, k, v, proj + the 4x MLP
    flops = 0.0
    for step in range(tokens + (0 if cached else 1)):
        context = step + 1  # the condition plus the tokens so far
        positions = 1 if cached else context
        flops += positions * (blocks * (2 * block_weights + 4 * context * d) + 2 * d * vocab)
    weight_bytes = 4 * (blocks * block_weights + d * vocab) * (tokens + (0 if cached else 1))
    return batch * flops, weight_bytes


def controller_counts(params, batch, steps):
    """(FLOPs, weight bytes): every weight but the caption projection (applied once) is used once per step."""
    leaves = jax.tree_util.tree_leaves_with_path(params)
    per_step = sum(int(np.prod(x.shape)) for path, x in leaves if "caption_proj" not in jax.tree_util.keystr(path))
    return 2.0 * per_step * steps * batch, 4 * per_step * steps


def xla_counts(function, *args):
    """(FLOPs, bytes accessed) from XLA's cost analysis of the compiled function."""
    analysis = jax.jit(function).lower(*args).compile().cost_analysis()
    if isinstance(analysis, (list, tuple)):
        analysis = analysis[0]
    return float(analysis.get("flops", 0.0)), float(analysis.get("bytes accessed", 0.0))


# ------------------------------------------------------------------------------------------ measuring

def timed(call, runs, warmup=1, budget_s=None):
    with PeakRSS() as peak:
        result = measure(call, runs=runs, warmup=warmup, budget_s=budget_s)
    result["memory"] = peak.result
    return result


class Bench:
    def __init__(self, engine, torch_pipe, args, log):
        self.engine, self.torch, self.args, self.log = engine, torch_pipe, args, log
        self.cfg = engine.configs
        self.runs = 3 if args.quick else 7
        self.big_runs = 1 if args.quick else 3
        self.budget = 8.0 if args.quick else 30.0
        self.vq_decode = jax.jit(vq.decode, static_argnums=1)
        self.recompose = jax.jit(warp.recompose, static_argnames=("face_sign", "fps"))
        self.rollout = jax.jit(ctrl.rollout, static_argnames=("cfg", "num_steps"))

    def runs_for(self, batch):
        # Batch-1 calls take well under a second, and this machine's neighbours make single calls swing by
        # a third: more runs (still within the time budget) give a median that one burst cannot move.
        if batch == 1:
            return 5 * self.runs
        return self.runs if batch <= 32 else self.big_runs

    def inputs(self, batch):
        """Shared inputs: token ids, caption features, waypoints, the paths, a body to recompose."""
        ids = tokenizer.tokenize(captions_for(batch, "stage"))
        feats = np.asarray(clip.encode_text(self.engine.captions.variables, self.cfg["clip"], ids))
        _, waypoints, mask = sparse_inputs(self.cfg["controller"], batch)
        out = self.rollout(self.engine.weights.controller, self.cfg["controller"], feats, waypoints, mask, T, num_steps=T)
        P, head, delta = (np.asarray(x) for x in (out.P, out.head, out.delta))
        codes = np.random.default_rng(batch).integers(0, self.cfg["vq"].nb_code, size=(batch, TOKENS)).astype(np.int32)
        body = self.torch.body(np.asarray(self.vq_decode(self.engine.weights.vq, self.cfg["vq"], jnp.asarray(codes))))
        return dict(ids=ids, feats=feats, waypoints=waypoints, mask=mask, P=P, head=head, delta=delta, codes=codes,
                    body=body)

    def jax_stages(self, batch, x):
        e, cfg, runs = self.engine, self.cfg, self.runs_for(batch)
        options = SamplerOptions(max_tokens=TOKENS, min_tokens=TOKENS)
        key = jax.random.key(0)
        fs, fps = float(e.layout["face_sign"]), float(e.layout["fps"])
        body, P, head, delta = (jnp.asarray(x[k]) for k in ("body", "P", "head", "delta"))
        calls = {
            "clip_text": lambda: clip.encode_text(e.captions.variables, cfg["clip"], x["ids"]).block_until_ready(),
            "controller": lambda: jax.block_until_ready(self.rollout(e.weights.controller, cfg["controller"], x["feats"],
                                                                     x["waypoints"], x["mask"], T, num_steps=T)),
            "gpt_sampling": lambda: jax.block_until_ready(gpt.sample(e.weights.gpt, cfg["gpt"], x["feats"], key, options)),
            "vq_decode": lambda: self.vq_decode(e.weights.vq, cfg["vq"], jnp.asarray(x["codes"])).block_until_ready(),
            "recompose": lambda: jax.block_until_ready(self.recompose(body, P, head, delta, face_sign=fs, fps=fps)),
        }
        out = {}
        for name, call in calls.items():
            out[name] = timed(call, runs, warmup=1, budget_s=self.budget)
            self.log(f"  jax   B={batch:3d} {name:13s} {out[name]['median_ms']:9.1f} ms")
        return out

    def torch_stages(self, batch, x):
        tp, runs = self.torch, self.runs_for(batch)
        big = batch > 32
        warmup = 0 if (big and self.args.quick) else 1
        generator = torch.Generator(tp.device).manual_seed(0)
        feats_t = torch.tensor(x["feats"])
        calls = {
            "clip_text": lambda: tp.clip_text(x["ids"]),
            "controller": lambda: tp.rollout(x["feats"], x["waypoints"], x["mask"], T),
            "gpt_sampling": lambda: tp.sample_tokens(feats_t[:1], generator),  # batch 1 only, as the original
            "vq_decode": lambda: tp.decode(x["codes"]),
            "recompose": lambda: tp.recompose(x["body"], x["P"], x["head"], x["delta"]),
        }
        calls = {name: (lambda call=call: (call(), tp.synchronize())) for name, call in calls.items()}
        out = {}
        for name, call in calls.items():
            if name == "gpt_sampling":
                out[name] = timed(call, self.runs_for(1), warmup=1, budget_s=self.budget)
                out[name]["measured_batch"] = 1
                out[name]["note"] = "batch-1 sampler: the batch's time is B x this"
                sample = tp.sample_tokens(feats_t[:1], generator).cpu()
                out[name]["tokens"] = int(sample.shape[1])
            else:
                out[name] = timed(call, runs, warmup=warmup, budget_s=self.budget)
            self.log(f"  torch B={batch:3d} {name:13s} {out[name]['median_ms']:9.1f} ms")
        return out

    def jax_end_to_end(self, batch, waypoints, cached):
        """Engine.generate: (the timed call, what its warm-up call says about the clips)."""
        e = self.engine
        lists = waypoint_lists(waypoints)
        counter = iter(range(10 ** 6))
        fixed = captions_for(batch, "cached")

        def call():
            captions = fixed if cached else captions_for(batch, f"e2e{next(counter)}")
            return e.generate(captions, lists, T, jax.random.PRNGKey(1), cleanup=False)  # the reference has none

        clips = call()  # warm-up (compiles), also what the rounds and valid lengths are read from
        return call, {"follow_up_rounds_mean": float(np.mean([c.follow_up_rounds for c in clips])),
                      "valid_len_mean": float(np.mean([c.valid_len for c in clips])), "compile_count": e.compile_count}

    def jax_one_pass(self, batch, waypoints, mask):
        """New captions -> tokenize -> CLIP -> pipeline.first_pass_jit (controller, GPT, VQ, recompose): the
        engine's single jitted pass without its follow-up rounds, the same work as the PyTorch pipeline's."""
        e = self.engine
        spec = e.spec(buckets.frame_bucket(T, e.max_frames))
        waypoints_d, mask_d = pipeline_waypoints(e, waypoints, mask)
        T_B = jnp.full((batch,), T, jnp.int32)
        keys = jnp.asarray(requests.row_keys(jax.random.PRNGKey(1), batch, batch))
        counter = iter(range(10 ** 6))

        def call():
            ids = tokenizer.tokenize(captions_for(batch, f"pass{next(counter)}"))
            feats = clip.encode_text(e.captions.variables, self.cfg["clip"], ids)
            request = pipeline.Request(feats, waypoints_d, mask_d, T_B, keys)
            return jax.block_until_ready(pipeline.first_pass_jit(spec, e.weights, request))

        out = call()
        return call, {"valid_len_mean": float(np.mean(np.asarray(out.valid_len))),
                      "needs_more_fraction": float(np.mean(np.asarray(out.needs_more)))}

    def torch_end_to_end(self, waypoints, mask):
        counter = iter(range(10 ** 6))
        call = lambda: self.torch.generate(captions_for(1, f"torch{next(counter)}"), waypoints[:1], mask[:1], T,  # noqa: E731
                                           seed=next(counter))
        out = call()
        return call, {"valid_len_mean": float(out["valid_len"].mean()),
                      "note": "batch 1 (its GPT sampler is batch-1 only); batched throughput = this rate"}

    def end_to_end(self, batch, x, with_torch):
        """Every end-to-end variant at this batch, timed in alternation (one call of each per round), so that
        a slow spell of this shared machine falls on all of them alike and their ratios hold."""
        calls, extras = {}, {}
        calls["end_to_end"], extras["end_to_end"] = self.jax_end_to_end(batch, x["waypoints"], cached=False)
        calls["end_to_end_one_pass"], extras["end_to_end_one_pass"] = self.jax_one_pass(batch, x["waypoints"], x["mask"])
        if batch > 1:
            calls["end_to_end_cached"], extras["end_to_end_cached"] = self.jax_end_to_end(batch, x["waypoints"], cached=True)
        if with_torch:
            calls["torch"], extras["torch"] = self.torch_end_to_end(x["waypoints"], x["mask"])
        budget = self.budget * (2 + len(calls))
        with PeakRSS() as peak:
            results = measure_interleaved(calls, runs=self.runs_for(batch), warmup=1 if batch <= 32 else 0,
                                          budget_s=budget)
        for name, result in results.items():
            result.update(extras[name])
            result["memory"] = peak.result  # one region for all the alternated calls
            result["clips_per_s"] = (1 if name == "torch" else batch) / (result["median_ms"] * 1e-3)
            result["timed_in_alternation_with"] = sorted(set(calls) - {name})
        return results

    # -------------------------------------------------------------------- the engine's own pieces

    def engine_profile(self, batch, x, peaks):
        """The first pass's pieces as the engine runs them for T = 200, jitted alone, and each one's roofline.

        The same work as pipeline.first_pass: the controller stepped to the batch's T (the bucket's later frames
        skipped), the body GPT limited to ceil(T / 4) tokens per row, the VQ decode of those tokens, recompose.
        """
        e, cfg = self.engine, self.cfg
        spec = e.spec(buckets.frame_bucket(T, e.max_frames))
        weights = e.weights
        feats = jnp.asarray(x["feats"])
        waypoints, mask = pipeline_waypoints(e, x["waypoints"], x["mask"])
        T_B = jnp.full((batch,), T, jnp.int32)
        request = pipeline.Request(feats, waypoints, mask, T_B, jnp.asarray(requests.row_keys(jax.random.PRNGKey(1), batch, batch)))
        start_tau = jnp.zeros((batch,), jnp.float32)
        key = jax.random.PRNGKey(1)
        options = spec.options(spec.first_tokens, spec.first_tokens)

        controller_fn = jax.jit(lambda w, r: pipeline.controller_paths(spec, w, r))
        gpt_fn = jax.jit(lambda v, f, k, t: gpt.sample(v, spec.gpt, f, k, options, limits_B=pipeline.tokens_for(spec.vq, t)))
        paths = controller_fn(weights, request)
        sampled = gpt_fn(weights.gpt, feats, key, T_B)
        tokens = int(np.max(np.asarray(sampled.lengths)))
        decode_fn = jax.jit(lambda w, i, n: pipeline.decode_body(spec, w, i, n))
        body, frames = decode_fn(weights, sampled.ids, sampled.lengths)
        place_fn = jax.jit(lambda b, n, P, h, d, t, s: pipeline.place_on_path(spec, b, n, P, h, d, t, s))

        pieces = {
            "clip_text": (lambda: clip.encode_text(e.captions.variables, cfg["clip"], x["ids"]).block_until_ready()),
            "controller": (lambda: jax.block_until_ready(controller_fn(weights, request))),
            "gpt_sampling": (lambda: jax.block_until_ready(gpt_fn(weights.gpt, feats, key, T_B))),
            "vq_decode": (lambda: jax.block_until_ready(decode_fn(weights, sampled.ids, sampled.lengths))),
            "recompose": (lambda: jax.block_until_ready(place_fn(body, frames, *paths, T_B, start_tau))),
        }
        runs = self.runs_for(batch)
        times = {name: measure(call, runs=runs, warmup=1, budget_s=self.budget) for name, call in pieces.items()}

        # What clip.encode_text runs: the batch padded to its bucket, the ids cut to the context bucket.
        context = buckets.context_bucket(int(np.max(np.argmax(x["ids"], axis=-1))), cfg["clip"].context_length)
        ids_run = np.pad(x["ids"][:, :context], ((0, buckets.power_of_two(batch) - batch), (0, 0)))
        gpt_flops, gpt_bytes = gpt_counts(spec.gpt, batch, tokens)
        ctrl_flops, ctrl_bytes = controller_counts(weights.controller, batch, T)
        counts = {
            "clip_text": xla_counts(lambda p, i: clip._encode(p, cfg["clip"], i), e.captions.variables, ids_run),
            "controller": (ctrl_flops, ctrl_bytes),
            "gpt_sampling": (gpt_flops, gpt_bytes),
            "vq_decode": xla_counts(lambda w, i, n: pipeline.decode_body(spec, w, i, n), weights, sampled.ids,
                                    sampled.lengths),
            "recompose": xla_counts(lambda b, n, P, h, d, t, s: pipeline.place_on_path(spec, b, n, P, h, d, t, s),
                                    body, frames, *paths, T_B, start_tau),
        }
        total = sum(times[name]["median_ms"] for name in STAGES)
        stages = {}
        for name in STAGES:
            flops, moved = counts[name]
            compute_ms = flops / (peaks["matmul_gflops"] * 1e9) * 1e3
            bandwidth = peaks["matvec_8mib_gbps" if name == "controller" else "matvec_gbps"]
            memory_ms = moved / (bandwidth * 1e9) * 1e3
            floor = max(compute_ms, memory_ms)
            ms = times[name]["median_ms"]
            stages[name] = {"median_ms": ms, "iqr_ms": times[name]["iqr_ms"], "share": ms / total,
                            "flops": flops, "bytes": moved, "compute_floor_ms": compute_ms, "memory_floor_ms": memory_ms,
                            "bound": "compute" if compute_ms >= memory_ms else "memory",
                            "roofline_ms": floor, "x_from_roofline": ms / floor if floor > 0 else None,
                            "achieved_gflops": flops / (ms * 1e-3) / 1e9}
        return {
            "batch": batch, "frames_bucket": spec.frames, "tokens": tokens, "controller_steps": T,
            "clip_context": context, "stages": stages, "sum_ms": total,
            "bottleneck": max(STAGES, key=lambda n: stages[n]["median_ms"]),
            "counts_from": {"gpt_sampling": "analytic (KV cache: one position per step; weights read once per step)",
                            "controller": "analytic (2 FLOPs per weight per step; weights read once per step)",
                            "clip_text": "XLA cost_analysis", "vq_decode": "XLA cost_analysis",
                            "recompose": "XLA cost_analysis"},
        }


def pipeline_waypoints(engine, waypoints_BK3, mask_BK):
    """The waypoints padded to the engine's waypoint bucket, as Engine.generate pads them."""
    count = buckets.waypoint_bucket(waypoints_BK3.shape[1], engine.max_waypoints)
    batch = waypoints_BK3.shape[0]
    w = np.zeros((batch, count, 3), np.float32)
    m = np.zeros((batch, count), bool)
    w[:, :waypoints_BK3.shape[1]], m[:, :mask_BK.shape[1]] = waypoints_BK3, mask_BK
    return jnp.asarray(w), jnp.asarray(m)


# ------------------------------------------------------------------------------------------ report

def wait_for_load(threshold, wait_s, log):
    start = time.time()
    while os.getloadavg()[0] > threshold and time.time() - start < wait_s:
        log(f"load {os.getloadavg()[0]:.2f} > {threshold}: waiting ({time.time() - start:.0f} s of {wait_s:.0f} s)")
        time.sleep(30)
    return {"threshold": threshold, "waited_s": time.time() - start, "load_at_start": list(os.getloadavg())}


def _fmt(ms):
    return f"{ms:,.1f}" if ms < 1e4 else f"{ms:,.0f}"


def _spread(r):
    return f"{_fmt(r['median_ms'])} ({_fmt(r['q1_ms'])}-{_fmt(r['q3_ms'])})" if r["runs"] > 1 else f"{_fmt(r['median_ms'])} (1 run)"


def render_markdown(results):
    lines = []
    env = results["machine"]
    lines.append(f"Measured by `bench/{results.get('script', 'run.py')}{' --quick' if results['quick'] else ''}` on "
                 f"{results['jax_devices'][0]} (host: {env['cpu_count']} CPU cores, {env['processor']}; PyTorch on "
                 f"{results['torch_device']}), jax {results['versions']['jax']} / torch {results['versions']['torch']} "
                 f"(torch threads {results['torch_threads']}, OMP_WAIT_POLICY={results['omp_wait_policy']}), load average {env['load_average'][0]:.1f} at the "
                 f"start and {results['load_average_at_end'][0]:.1f} at the end (the machine is shared: figures "
                 f"from a loaded machine are slower than idle ones). Random weights at the released sizes, the "
                 f"same on both sides; 200 frames; GPT: exactly {TOKENS} tokens on both sides. Times in ms: "
                 f"median (quartiles) of the timed runs after warm-up.")
    lines.append("")
    lines.append("| stage | batch | t2mjax ms | PyTorch ms | speed-up | t2mjax clips/s | PyTorch clips/s | A100 published ms |")
    lines.append("|---|---|---|---|---|---|---|---|")
    for row in results["rows"]:
        published = PUBLISHED_A100_MS.get(row["stage"]) if row["batch"] == 1 else None
        lines.append(f"| {row['stage']} | {row['batch']} | {_spread(row['jax'])} | "
                     f"{_spread(row['torch']) if row.get('torch') else '-'}{row.get('torch_mark', '')} | "
                     f"{row['speedup']:.1f}x | {row['jax_clips_per_s']:,.1f} | {row['torch_clips_per_s']:,.1f} | "
                     f"{published if published is not None else ''} |")
    lines.append("")
    lines.append("`*` the reference GPT sampler and the PyTorch pipeline are batch 1 only (as the original): their "
                 "batched time is B x the batch-1 median shown. End to end (t2mjax) is `Engine.generate` with new "
                 "captions each call (CLIP included; its follow-up rounds included where a body ran out of travel: "
                 "see follow_up_rounds_mean in results.json); `end_to_end_one_pass` is tokenize + CLIP + one "
                 "`pipeline.first_pass_jit` (the PyTorch pipeline's work, no follow-up); `end_to_end_cached` reuses "
                 "captions (CLIP skipped). The end-to-end variants of a batch, and the PyTorch pipeline with the batch-1 ones, "
                 "are timed in alternation (one call of each per round), so a slow spell of the machine falls on all "
                 "of them. The engine runs T = 200 in its 256-frame bucket, stepping the controller "
                 "200 frames and sampling 50 body tokens (the per-row limit; the bucket's other frames are skipped).")
    goals = results["goals"]
    lines.append("")
    lines.append("| goal | target | measured | met |")
    lines.append("|---|---|---|---|")
    for name, goal in goals.items():
        lines.append(f"| {goal['what']} | {goal['target']} | {goal['measured']:.1f} | {'yes' if goal['met'] else 'no'} |")
    for profile in results["profile"]:
        lines.append("")
        lines.append(f"Profile, t2mjax, batch {profile['batch']} (the first pass's jitted pieces as the engine runs "
                     f"them for T = {T} in its {profile['frames_bucket']}-frame bucket: {profile['controller_steps']} "
                     f"controller steps, {profile['tokens']} body tokens, CLIP on {profile['clip_context']} token "
                     f"positions). Peaks measured in this run: "
                     f"{results['peaks']['matmul_gflops']:.0f} GFLOP/s fp32 matmul, "
                     f"{results['peaks']['matvec_gbps']:.1f} GB/s matvec at 128 MiB "
                     f"({results['peaks']['matvec_8mib_gbps']:.1f} GB/s at 8 MiB, used for the controller). "
                     f"Bottleneck: **{profile['bottleneck']}**.")
        lines.append("")
        lines.append("| stage | ms | share | GFLOP | MB moved | bound | roofline ms | x from roofline |")
        lines.append("|---|---|---|---|---|---|---|---|")
        for name, s in profile["stages"].items():
            lines.append(f"| {name} | {_fmt(s['median_ms'])} | {100 * s['share']:.0f}% | {s['flops'] / 1e9:.2f} | "
                         f"{s['bytes'] / 1e6:.0f} | {s['bound']} | {_fmt(s['roofline_ms'])} | "
                         f"{s['x_from_roofline']:.1f} |")
    return "\n".join(lines) + "\n"


def build_rows(stage_results, e2e):
    rows = []
    for batch, sides in stage_results.items():
        for name in STAGES:
            j, t = sides["jax"][name], sides["torch"][name]
            torch_ms = t["median_ms"] * (batch if name == "gpt_sampling" else 1)
            rows.append({"stage": name, "batch": batch, "jax": j, "torch": t,
                         "torch_mark": " *" if name == "gpt_sampling" and batch > 1 else "",
                         "speedup": torch_ms / j["median_ms"],
                         "jax_clips_per_s": batch / (j["median_ms"] * 1e-3),
                         "torch_clips_per_s": batch / (torch_ms * 1e-3)})
    for batch, sides in e2e.items():
        t = sides["torch"]
        for label in ("end_to_end", "end_to_end_one_pass", "end_to_end_cached"):
            if label not in sides:
                continue
            j = sides[label]
            rows.append({"stage": label, "batch": batch, "jax": j, "torch": t, "torch_mark": " *" if batch > 1 else "",
                         "speedup": batch * t["median_ms"] / j["median_ms"], "jax_clips_per_s": j["clips_per_s"],
                         "torch_clips_per_s": t["clips_per_s"]})
    return rows


def main(argv=None, script="run.py", extra=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="fewer repeats (a few minutes on 2 cores)")
    parser.add_argument("--batches", default="1,32,256")
    parser.add_argument("--workdir", default="/tmp/t2mjax-bench", help="where the random assets and bundle are kept")
    parser.add_argument("--out-dir", default=str(REPO / "bench"))
    parser.add_argument("--wait-load", type=float, default=None, help="wait until the 1-min load is below this")
    parser.add_argument("--wait-s", type=float, default=600.0)
    parser.add_argument("--torch-device", default="cpu", help="where the PyTorch reference models run")
    parser.add_argument("--goals", choices=sorted(GOALS), default="cpu")
    parser.add_argument("--name", default="results", help="output stem: NAME.json and NAME.md in capitals (results -> results.json, RESULTS.md)")
    args = parser.parse_args(argv)
    log = lambda message: print(message, file=sys.stderr, flush=True)  # noqa: E731
    batches = [int(b) for b in args.batches.split(",")]

    threads = os.cpu_count()
    torch.set_num_threads(threads)
    paths, bundle_dir = prepare(args.workdir, log)
    engine = Engine.load(bundle_dir)
    torch_pipe = TorchPipeline.from_assets(paths, root_mode=engine.layout["root_mode"], device=args.torch_device)
    load_wait = wait_for_load(args.wait_load, args.wait_s, log) if args.wait_load else None
    started = time.time()
    env = machine()
    bench = Bench(engine, torch_pipe, args, log)
    peaks = machine_peaks(args.quick)
    log(f"peaks: {peaks['matmul_gflops']:.0f} GFLOP/s matmul, {peaks['matvec_gbps']:.1f} GB/s matvec")

    stage_results, e2e, profiles, torch_e2e = {}, {}, [], None
    for batch in batches:
        x = bench.inputs(batch)
        stage_results[batch] = {"jax": bench.jax_stages(batch, x), "torch": bench.torch_stages(batch, x)}
        timed_e2e = bench.end_to_end(batch, x, with_torch=torch_e2e is None)
        # The PyTorch pipeline is batch 1 only: timed once, alongside the batch-1 runs, its rate stands for all.
        torch_e2e = timed_e2e.pop("torch", torch_e2e)
        e2e[batch] = timed_e2e
        for label, result in timed_e2e.items():
            rounds = result.get("follow_up_rounds_mean")
            log(f"  jax   B={batch:3d} {label:22s} {result['median_ms']:9.1f} ms"
                + (f" (follow-up rounds per clip {rounds:.2f})" if rounds is not None else ""))
        if batch == batches[0]:
            log(f"  torch B=  1 end_to_end             {torch_e2e['median_ms']:9.1f} ms")
        e2e[batch]["torch"] = torch_e2e
        if batch in (1, max(batches)):
            profiles.append(bench.engine_profile(batch, x, peaks))

    e2e_1 = e2e.get(1, {}).get("end_to_end")
    biggest = max(batches)
    targets = GOALS[args.goals]
    goals = {}
    for label, what in (("end_to_end", "Engine.generate"), ("end_to_end_one_pass", "one jitted pass")):
        if not e2e_1:
            break
        ms = e2e[1][label]["median_ms"]
        goals[f"e2e_batch1_ms_{label}"] = {"what": f"end to end, batch 1, 200 frames (ms), {what}",
                                           "target": f"<= {targets['e2e_batch1_ms']:g}", "measured": ms,
                                           "met": ms <= targets["e2e_batch1_ms"]}
        speedup = torch_e2e["median_ms"] / ms
        goals[f"e2e_speedup_{label}"] = {"what": f"end to end speed-up over PyTorch, batch 1, {what}",
                                         "target": f">= {targets['e2e_speedup']:g}x" if targets["e2e_speedup"] else "(none)",
                                         "measured": speedup,
                                         "met": targets["e2e_speedup"] is None or speedup >= targets["e2e_speedup"]}
    if biggest > 1:
        kinds = {"end_to_end": "Engine.generate, new captions", "end_to_end_one_pass": "one jitted pass, new captions",
                 "end_to_end_cached": "Engine.generate, captions cached"}
        for key, kind in kinds.items():
            if key in e2e[biggest]:
                rate = e2e[biggest][key]["clips_per_s"]
                goals[f"batch{biggest}_{key}"] = {
                    "what": f"batch {biggest} throughput, clips/s ({kind})",
                    "target": f">= {targets['batched_clips_per_s']:g}", "measured": rate,
                    "met": rate >= targets["batched_clips_per_s"]}
    results = {
        "script": script, "quick": args.quick,
        "device_memory": extra() if extra else None, "T": T, "gpt_tokens": TOKENS, "batches": batches, "machine": env,
        "load_wait": load_wait, "load_average_at_end": list(os.getloadavg()), "wall_s": time.time() - started,
        "torch_threads": torch.get_num_threads(), "torch_device": args.torch_device,
        "omp_wait_policy": os.environ.get("OMP_WAIT_POLICY"),
        "versions": {"jax": jax.__version__, "torch": torch.__version__, "numpy": np.__version__},
        "jax_devices": [str(d) for d in jax.devices()], "peaks": peaks,
        "configs": {name: cfg.to_dict() for name, cfg in engine.configs.items()},
        "controller_parameters": int(ctrl.num_parameters(engine.weights.controller)),
        "stages": {str(b): v for b, v in stage_results.items()},
        "end_to_end": {str(b): v for b, v in e2e.items()},
        "profile": profiles, "goals": goals, "published_a100_ms": PUBLISHED_A100_MS,
        "method": __doc__.split("\n\n", 2)[2],
    }
    results["rows"] = build_rows(stage_results, e2e)
    out_dir = pathlib.Path(args.out_dir)
    (out_dir / f"{args.name}.json").write_text(json.dumps(results, indent=1, default=_json_default) + "\n")
    markdown = render_markdown(results)
    markdown_name = "RESULTS.md" if args.name == "results" else f"{args.name.upper()}.md"
    (out_dir / markdown_name).write_text(f"# Benchmark results ({results['jax_devices'][0]})\n\n" + markdown)
    print(markdown)
    return 0


def _json_default(value):
    if dataclasses.is_dataclass(value):
        return dataclasses.asdict(value)
    if isinstance(value, (np.integer, np.floating)):
        return value.item()
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")


if __name__ == "__main__":
    sys.exit(main())
