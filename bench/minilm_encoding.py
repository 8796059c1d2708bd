"""Benchmark (not a test): caption encoding with all-MiniLM-L6-v2, t2mjax (JAX) against transformers' BertModel
(PyTorch, tests/reference/minilm.py) on the same weights, at batch 1 and batch 256, in one run.

    .venv/bin/python -m bench.minilm_encoding [--batches 1,256] [--runs 5] [--out result.json]

The weights are the installed package's (convert/minilm.py). Captions are motion captions of 6-20 tokens built
from a fixed vocabulary (seeded). Each timed call starts from caption strings and ends with float32 features
on the host, tokenisation included:
- jax_batched: SentenceTokenizer + minilm.encode_text on the whole batch (padded to a power of two and a length
  bucket), jitted, compiled before timing;
- jax_engine: a fresh t2mjax.text.captions.SentenceEncoder (no cache hits) encoding the batch the engine's way, in
  fixed chunks of captions.CHUNK rows of one length bucket (what makes a caption's feature independent of its
  batch mates; one caption per call before CHUNK grew past 1);
- torch: the reference's tokenizer + BertModel + mean pooling + L2 norm under no_grad.
The three run in alternation (bench.timing.measure_interleaved), so a shared machine's drift hits them alike.
Threads as bench/run.py: torch.set_num_threads(os.cpu_count()) with OMP_WAIT_POLICY=PASSIVE.
"""

import argparse
import json
import os
import sys
import tempfile
import time

# As bench/run.py: torch's spin-waiting OpenMP threads stall on a shared machine (1.2 s for one caption at a
# load of 11); passive waiting removes that.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import jax  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402

from bench.timing import machine, measure_interleaved  # noqa: E402
from convert import minilm as convert_minilm  # noqa: E402
from t2mjax.text import minilm  # noqa: E402
from t2mjax.text.captions import SentenceEncoder  # noqa: E402
from tests.reference import minilm as reference  # noqa: E402

SUBJECTS = ("a person", "someone", "an old man", "a young woman", "the dancer", "a tired soldier", "a child")
ACTIONS = ("walks forward", "jogs quickly", "runs in a circle", "shuffles slowly", "turns left and walks back",
           "sneaks on tiptoe", "marches proudly", "limps with a hurt leg", "skips happily", "walks backwards")
ENDINGS = ("", " then stops", " and waves with the right hand", " while looking around nervously",
           ", stops, and sits down on the ground")


def captions(count, seed=0):
    rng = np.random.default_rng(seed)
    return [f"{SUBJECTS[rng.integers(len(SUBJECTS))]} {ACTIONS[rng.integers(len(ACTIONS))]}"
            f"{ENDINGS[rng.integers(len(ENDINGS))]}" for _ in range(count)]


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--batches", default="1,256")
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--warmup", type=int, default=1)
    parser.add_argument("--budget-s", type=float, default=60.0)
    parser.add_argument("--out", help="write the JSON here as well as to stdout")
    args = parser.parse_args(argv)
    torch.set_num_threads(os.cpu_count())  # XLA's CPU client uses every core too

    variables, cfg, meta = convert_minilm.load_encoder()
    variables = jax.device_put(variables)
    encoder = SentenceEncoder.from_component(variables, cfg, meta)
    folder = reference.extract(convert_minilm.locate().archive, tempfile.mkdtemp(prefix="minilm-bench-"))
    model, tokenizer = reference.load_model(folder), reference.load_tokenizer(folder)

    def jax_batched(texts):
        ids_BN, mask_BN = encoder.tokenizer.tokenize(texts)
        return np.asarray(minilm.encode_text(variables, cfg, ids_BN, mask_BN))

    def jax_engine(texts):
        return SentenceEncoder(variables, cfg, encoder.tokenizer).encode(texts)

    results = []
    for batch in (int(b) for b in args.batches.split(",")):
        texts = captions(batch, seed=batch)
        t0 = time.perf_counter()
        jax_out = jax_batched(texts)
        first_call_s = time.perf_counter() - t0
        engine_out = jax_engine(texts)  # compiles each length bucket the batch needs
        torch_out = reference.sentence_features(model, tokenizer, texts)
        timings = measure_interleaved({
            "jax_batched": lambda: jax_batched(texts),
            "jax_engine": lambda: jax_engine(texts),
            "torch": lambda: reference.sentence_features(model, tokenizer, texts),
        }, args.runs, args.warmup, args.budget_s)
        lengths = encoder.tokenizer.tokenize(texts)[1].sum(-1)
        row = {"batch": batch, "tokens_min_max": [int(lengths.min()), int(lengths.max())],
               "jax_batched_first_call_s": first_call_s,
               "max_abs_diff_batched_vs_torch": float(np.abs(jax_out - torch_out).max()),
               "max_abs_diff_engine_vs_torch": float(np.abs(engine_out - torch_out).max()), **timings}
        row["torch_over_jax_batched"] = row["torch"]["median_ms"] / row["jax_batched"]["median_ms"]
        row["torch_over_jax_engine"] = row["torch"]["median_ms"] / row["jax_engine"]["median_ms"]
        results.append(row)
        print(f"batch {batch}: jax batched {row['jax_batched']['median_ms']:.1f} ms, jax engine "
              f"{row['jax_engine']['median_ms']:.1f} ms, torch {row['torch']['median_ms']:.1f} ms", file=sys.stderr)

    report = {
        "what": "all-MiniLM-L6-v2 caption encoding, captions -> normalised 384-d features, same weights",
        "weights_sha256": meta["source"]["sha256"],
        "jax_device": str(jax.devices()[0]), "jax_version": jax.__version__,
        "torch_version": torch.__version__, "torch_threads": torch.get_num_threads(),
        "omp_wait_policy": os.environ.get("OMP_WAIT_POLICY"),
        "cpu_count": os.cpu_count(), "machine": machine(), "load_average_at_end": os.getloadavg(),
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
