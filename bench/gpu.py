"""The benchmark on a GPU, in one file: the same table as bench/run.py, absolute times on the GPU.

    python -m bench.gpu [--quick] [--batches 1,32,256,1024] [--workdir /tmp/t2mjax-bench] [--out-dir bench]
                        [--skip-streaming] [--skip-export]

writes bench/results_gpu.json and bench/RESULTS_GPU.md, then (unless skipped) bench/results/streaming_gpu.md
(bench/streaming.py on the GPU: time to the path, to the first 30 frames, the whole clip, the chunk cadence) and
bench/results/export_gpu.md (the StableHLO first pass and extend exported on the GPU, reloaded and timed
against the engine, max difference to its clip; the ONNX graphs run by onnxruntime's CPU provider through
examples/onnx_generate.py, timed, max difference). Run it from the repository root on a machine whose jax
sees a CUDA device (it stops otherwise). Everything but the device choices is bench/run.py's: the same
released-size random weights (built once in --workdir), the same stages, end to end, profile and rooflines.
On the GPU:
- JAX runs every stage on the first CUDA device; XLA_PYTHON_CLIENT_PREALLOCATE=false so that device memory
  is taken as needed rather than 75% up front (run.py's memory column stays the host RSS; this script adds
  jax's device peak_bytes_in_use and torch.cuda.max_memory_allocated to the JSON).
- The PyTorch reference models run on CUDA too (--torch-device cuda, torch.cuda.synchronize() inside each
  timed call); its recompose stays numpy on the CPU, as the published recompose does.
- The peaks are the GPU's: a 8192^3 fp32 jnp matmul (TF32 or not, as XLA's default precision picks) and
  matrix-vector bandwidth.
- Goals: end to end at batch 1 at most 20 ms, batched at least 2000 clips/s.
Written before a GPU was at hand for it: it has run on the CPU path only (run.py), not yet on a GPU.
"""

import os
import pathlib
import sys
import types

os.environ.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")

REPO = pathlib.Path(__file__).resolve().parents[1]


def _ftfy_fallback():
    """The GPU image lacks ftfy, which t2mjax.text.tokenizer imports; the benchmark's captions are plain ASCII,
    for which ftfy.fix_text is the identity, so a stand-in that returns its input changes no token."""
    try:
        import ftfy  # noqa: F401
    except ImportError:
        sys.modules["ftfy"] = types.SimpleNamespace(fix_text=lambda text, *args, **kwargs: text)
        return True
    return False


def main(argv=None):
    stubbed = _ftfy_fallback()
    import jax
    import torch

    if jax.default_backend() != "gpu":
        print(f"bench/gpu.py: jax sees no GPU (backend {jax.default_backend()!r}); run bench/run.py on a CPU",
              file=sys.stderr)
        return 2
    if not torch.cuda.is_available():
        print("bench/gpu.py: torch sees no CUDA device", file=sys.stderr)
        return 2
    from bench import run

    argv = list(sys.argv[1:] if argv is None else argv)
    extras = {flag: flag in argv for flag in ("--skip-streaming", "--skip-export")}
    argv = [a for a in argv if a not in extras]
    defaults = {"--batches": "1,32,256,1024", "--torch-device": "cuda", "--goals": "gpu", "--name": "results_gpu"}
    for flag, value in defaults.items():
        if flag not in argv:
            argv += [flag, value]
    code = run.main(argv, script="gpu.py", extra=lambda: _device_memory(jax, torch, stubbed))
    workdir = argv[argv.index("--workdir") + 1] if "--workdir" in argv else "/tmp/t2mjax-bench"
    results = REPO / "bench" / "results"
    if not extras["--skip-streaming"]:
        from bench import streaming

        stream_args = ["--runs", "15", "--workdir", workdir, "--out", str(results / "streaming_gpu.md")]
        code = streaming.main(stream_args) or code
    if not extras["--skip-export"]:
        code = _export_check(workdir, results / "export_gpu.md") or code
    return code


def _timed(function, runs=10):
    """(first call ms, median ms of `runs` more): the first includes the compilation."""
    import time

    import numpy as np

    start = time.perf_counter()
    function()
    first = (time.perf_counter() - start) * 1e3
    times = []
    for _ in range(runs):
        start = time.perf_counter()
        function()
        times.append((time.perf_counter() - start) * 1e3)
    return first, float(np.median(times)) if times else float("nan")


def _export_check(workdir, out_path):
    """Export the released-size bundle's 256-frame, 16-waypoint bucket both ways; time and compare with the engine."""
    import importlib.util
    import tempfile

    import jax
    import numpy as np

    from bench.controller_rollout import sparse_inputs
    from bench.run import prepare, waypoint_lists
    from t2mjax.runtime.engine import Engine
    from t2mjax.export import onnx_graphs, request, stablehlo

    log = lambda message: print(message, file=sys.stderr, flush=True)  # noqa: E731
    _, bundle_dir = prepare(workdir, log)
    engine = Engine.load(bundle_dir)
    _, waypoints, _ = sparse_inputs(engine.configs["controller"], 1)
    path, caption, key, T = waypoint_lists(waypoints)[0], "a person walks forward and turns", jax.random.PRNGKey(1), 200
    # The exported passes end at the recompose: compare them with the engine's clip before the cleanup.
    clip = engine.generate([caption], [path], T, key, cleanup=False)[0]
    engine_first, engine_ms = _timed(lambda: engine.generate([caption], [path], T, key, cleanup=False))
    arrays, frames = request.request_arrays(engine, caption, path, T, key, waypoints=16)
    lines = [f"# Export on {jax.devices()[0].device_kind} (released-size random weights, T = {T}, batch 1)", "",
             f"Measured by `python -m bench.gpu` ({'; '.join(sys.argv[1:]) or 'defaults'}). Engine.generate: "
             f"{engine_ms:.1f} ms median ({engine_first:.0f} ms first call); {clip.follow_up_rounds} follow-up "
             f"rounds.", "", "| artefact | export s | first call ms | median ms | max abs difference to the engine |",
             "|---|---|---|---|---|"]
    with tempfile.TemporaryDirectory() as scratch:
        scratch = pathlib.Path(scratch)
        spec = importlib.util.spec_from_file_location("stablehlo_generate", REPO / "examples" / "stablehlo_generate.py")
        runner = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(runner)
        exported_s, _ = _timed(lambda: stablehlo.export_stablehlo(engine, scratch / "hlo", [frames], [16], log), 0)
        out = {}
        first, median = _timed(lambda: out.update(runner.generate(scratch / "hlo", {**arrays, "frames": frames})))
        lines.append(f"| StableHLO first pass + extend (jax.export) | {exported_s / 1e3:.1f} | {first:.0f} | "
                     f"{median:.1f} | {np.abs(out['features'][0, :T] - clip.features).max():.2e} |")
        spec = importlib.util.spec_from_file_location("onnx_generate", REPO / "examples" / "onnx_generate.py")
        onnx_runner = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(onnx_runner)
        exported_s, _ = _timed(lambda: onnx_graphs.export_onnx(engine, scratch / "onnx", [frames], [16], log), 0)
        sessions = onnx_runner.Graphs(scratch / "onnx")  # the first call loads them; the median reuses them
        first, median = _timed(lambda: out.update(onnx_runner.generate(scratch / "onnx", {**arrays, "frames": frames},
                                                                         sessions)), 3)
        lines.append(f"| ONNX graphs, onnxruntime CPU provider, host loop | {exported_s / 1e3:.1f} | {first:.0f} | "
                     f"{median:.1f} | {np.abs(out['features'] - clip.features).max():.2e} |")
    out_path.parent.mkdir(parents=True, exist_ok=True)
    out_path.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


def _device_memory(jax, torch, stubbed):
    stats = jax.devices()[0].memory_stats() or {}
    return {"jax_device_peak_bytes_in_use": stats.get("peak_bytes_in_use"),
            "jax_device_bytes_limit": stats.get("bytes_limit"),
            "torch_cuda_max_memory_allocated": torch.cuda.max_memory_allocated(),
            "gpu_name": torch.cuda.get_device_name(0), "ftfy_stand_in": stubbed}


if __name__ == "__main__":
    sys.exit(main())
