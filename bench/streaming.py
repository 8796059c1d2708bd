"""Benchmark (not a test): Engine.stream at batch 1 on the released-size random bundle of bench/run.py.

    .venv/bin/python -m bench.streaming [--runs 15] [--chunk 30] [--workdir /tmp/t2mjax-bench] [--out FILE.md]

Times, per call, from the call to: the controller path (the stream's first item), the first chunk that ends at
or past frame 30 ("first 30 frames"), each later chunk (the cadence), and the last one (the whole clip); and the
same request through Engine.generate, timed in alternation with the streams (one call of each per round), so a
slow spell of this shared machine falls on both. Two caption cases: a new caption every call (CLIP runs) and
one caption seen before (cached features). 200 frames along bench/run.py's waypoints (a point every 30 frames).
Writes bench/results/streaming.md (and .json beside it) unless --out says otherwise.
"""

import argparse
import json
import os
import pathlib
import sys
import time

import jax
import numpy as np

REPO = pathlib.Path(__file__).resolve().parents[1]
T = 200
FIRST = 30


def _one_stream(engine, caption, path, key, chunk):
    start = time.perf_counter()
    marks = {"chunks": []}
    for item in engine.stream(caption, path, T, key, chunk=chunk):
        now = (time.perf_counter() - start) * 1e3
        if not hasattr(item, "start"):
            marks["path_ms"] = now
            continue
        marks["chunks"].append({"ms": now, "stop": item.stop, "tokens": item.tokens, "round": item.round})
        if item.stop >= FIRST and "first_ms" not in marks:
            marks["first_ms"] = now
        if item.last:
            marks["clip_ms"] = now
            marks["tokens"] = len(item.clip.tokens)
            marks["rounds"] = item.clip.follow_up_rounds
    return marks


def _summary(values):
    values = np.asarray(values, np.float64)
    return {"median": float(np.median(values)), "q1": float(np.percentile(values, 25)),
            "q3": float(np.percentile(values, 75)), "min": float(values.min()), "runs": int(values.size)}


def measure(engine, path, runs, chunk, cached, log):
    counter = iter(range(10 ** 6))

    def caption():
        return "a person walks forward and turns" if cached else f"a person walks forward, take {next(counter)}"

    key = jax.random.PRNGKey(1)
    _one_stream(engine, caption(), path, key, chunk)  # warm-up: compiles
    engine.generate([caption()], [path], T, key, cleanup=False)  # what the stream yields
    streams, generates = [], []
    for index in range(runs):
        streams.append(_one_stream(engine, caption(), path, key, chunk))
        start = time.perf_counter()
        engine.generate([caption()], [path], T, key, cleanup=False)  # what the stream yields
        generates.append((time.perf_counter() - start) * 1e3)
        log(f"  {'cached' if cached else 'new   '} run {index}: first {FIRST} frames {streams[-1]['first_ms']:.1f} ms, "
            f"clip {streams[-1]['clip_ms']:.1f} ms, generate {generates[-1]:.1f} ms")
    gaps = [b["ms"] - a["ms"] for s in streams for a, b in zip(s["chunks"], s["chunks"][1:])]
    return {"path_ms": _summary([s["path_ms"] for s in streams]),
            "first_30_frames_ms": _summary([s["first_ms"] for s in streams]),
            "whole_clip_ms": _summary([s["clip_ms"] for s in streams]),
            "generate_ms": _summary(generates), "chunk_gap_ms": _summary(gaps),
            "chunks": streams[-1]["chunks"], "tokens": streams[-1]["tokens"], "rounds": streams[-1]["rounds"]}


def render(results):
    lines = [f"# Streaming (Engine.stream), batch 1, {T} frames, chunks of {results['chunk']} frames", "",
             f"Measured by `{results['command']}` on {results['cpu']} ({os.cpu_count()} cores, shared), jax "
             f"{jax.__version__}; load average {results['load'][0]:.1f} at the start, {results['load_end'][0]:.1f} "
             f"at the end. Released-size random weights (bench/run.py's bundle). ms from the call: median "
             f"(quartiles) of {results['runs']} calls after a warm-up; Engine.generate on the same request timed in "
             f"alternation.", "",
             "| caption | path | first 30 frames | whole clip (stream) | Engine.generate | gap between chunks |",
             "|---|---|---|---|---|---|"]
    for label, r in results["cases"].items():
        cell = lambda s: f"{s['median']:.1f} ({s['q1']:.1f}-{s['q3']:.1f})"  # noqa: E731
        lines.append(f"| {label} | {cell(r['path_ms'])} | {cell(r['first_30_frames_ms'])} | {cell(r['whole_clip_ms'])} "
                     f"| {cell(r['generate_ms'])} | {cell(r['chunk_gap_ms'])} |")
    last = results["cases"]["cached"]
    lines += ["", f"Chunks of the last cached call (ms from the call, last frame, body tokens then, round): "
              + ", ".join(f"{c['ms']:.0f} ms -> {c['stop']} ({c['tokens']} tok, r{c['round']})" for c in last["chunks"])
              + f"; {last['tokens']} tokens, {last['rounds']} follow-up rounds.", ""]
    return "\n".join(lines) + "\n"


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--runs", type=int, default=15)
    parser.add_argument("--chunk", type=int, default=FIRST)
    parser.add_argument("--workdir", default="/tmp/t2mjax-bench")
    parser.add_argument("--out", default=str(REPO / "bench" / "results" / "streaming.md"))
    args = parser.parse_args(argv)
    log = lambda message: print(message, file=sys.stderr, flush=True)  # noqa: E731
    from bench.controller_rollout import sparse_inputs
    from bench.run import prepare, waypoint_lists
    from bench.timing import machine
    from t2mjax.runtime.engine import Engine

    _, bundle_dir = prepare(args.workdir, log)
    engine = Engine.load(bundle_dir)
    _, waypoints, _ = sparse_inputs(engine.configs["controller"], 1)
    path = waypoint_lists(waypoints)[0]
    load = list(os.getloadavg())
    cases = {label: measure(engine, path, args.runs, args.chunk, cached, log)
             for label, cached in (("new", False), ("cached", True))}
    results = {"command": "python -m bench.streaming " + " ".join(argv if argv is not None else sys.argv[1:]),
               "cpu": machine().get("processor"), "load": load, "load_end": list(os.getloadavg()), "runs": args.runs,
               "chunk": args.chunk, "cases": cases}
    out = pathlib.Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(render(results))
    out.with_suffix(".json").write_text(json.dumps(results, indent=1) + "\n")
    print(render(results))
    return 0


if __name__ == "__main__":
    sys.exit(main())
