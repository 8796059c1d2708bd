"""The benchmark on a GPU, in one file: the same table as bench/run.py, absolute times on the GPU.

    python -m bench.gpu [--quick] [--batches 1,32,256,1024] [--workdir /tmp/t2mjax-bench] [--out-dir bench]

writes bench/results_gpu.json and bench/RESULTS_GPU.md. Run it from the repository root on a machine whose jax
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
    """The GPU image lacks ftfy, which t2mjax.tokenizer imports; the benchmark's captions are plain ASCII,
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
    defaults = {"--batches": "1,32,256,1024", "--torch-device": "cuda", "--goals": "gpu", "--name": "results_gpu"}
    for flag, value in defaults.items():
        if flag not in argv:
            argv += [flag, value]
    code = run.main(argv, script="gpu.py", extra=lambda: _device_memory(jax, torch, stubbed))
    return code


def _device_memory(jax, torch, stubbed):
    stats = jax.devices()[0].memory_stats() or {}
    return {"jax_device_peak_bytes_in_use": stats.get("peak_bytes_in_use"),
            "jax_device_bytes_limit": stats.get("bytes_limit"),
            "torch_cuda_max_memory_allocated": torch.cuda.max_memory_allocated(),
            "gpu_name": torch.cuda.get_device_name(0), "ftfy_stand_in": stubbed}


if __name__ == "__main__":
    sys.exit(main())
