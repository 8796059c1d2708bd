"""Benchmark (not a test): the cost of batch-independent caption features, by chunk size, in one run.

    .venv/bin/python -m bench.caption_chunks [--chunks 1,4,8,16] [--batches 1,256] [--runs 3] [--out FILE.md]

t2mjax.text.captions encodes new captions in fixed chunks of captions.CHUNK rows (so a caption's bits never depend
on its batch mates or the batch size). This times a fresh CaptionEncoder (no cache hits) over B new captions
for each chunk size, against clip.encode_text on the whole batch at once (the batch-dependent floor), all in
alternating rounds (bench.timing.measure_interleaved). The CLIP text tower is ViT-B/32's at its released size
with random weights (as bench/run.py's), captions as bench/run.py's (16-token bucket). Times from caption
strings to float32 features on the host.
"""

import argparse
import itertools
import sys
import time

import jax
import numpy as np

from bench.timing import machine, machine_line, measure_interleaved, print_section
from t2mjax.text import captions, clip, tokenizer


def _texts(batch, counter):
    tag = next(counter)
    return [f"a person walks forward and turns, take {tag} row {b}" for b in range(batch)]


def calls_for(variables, cfg, batch, chunks):
    """{variant: call}: each call encodes `batch` captions never seen before."""
    counter = itertools.count()

    def chunked(chunk):
        def call():
            captions.CHUNK = chunk
            captions.CaptionEncoder(variables, cfg).encode(_texts(batch, counter))

        return call

    def whole():
        np.asarray(clip.encode_text(variables, cfg, tokenizer.tokenize(_texts(batch, counter))))

    calls = {f"CaptionEncoder, CHUNK {chunk}": chunked(chunk) for chunk in chunks}
    calls["clip.encode_text, whole batch"] = whole
    return calls


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--chunks", default="1,4,8,16")
    parser.add_argument("--batches", default="1,256")
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--budget-s", type=float, default=120.0)
    parser.add_argument("--out", default=None, help="append this run's markdown section to this file")
    args = parser.parse_args(argv)
    chunks = [int(c) for c in args.chunks.split(",")]
    cfg = clip.CLIPTextConfig()
    variables = clip.init(jax.random.key(0), cfg)
    default_chunk = captions.CHUNK
    before = machine()
    rows = []
    for batch in (int(b) for b in args.batches.split(",")):
        runs = args.runs * 5 if batch == 1 else args.runs
        stats = measure_interleaved(calls_for(variables, cfg, batch, chunks), runs=runs, warmup=1,
                                    budget_s=args.budget_s)
        for name, values in stats.items():
            ms = values["median_ms"]
            rows.append(f"| {batch} | {name} | {ms:,.1f} ({values['q1_ms']:,.1f}-{values['q3_ms']:,.1f}) | "
                        f"{batch / ms * 1e3:,.1f} | {values['runs']} |")
        print("\n".join(rows[-len(stats):]), flush=True)
    captions.CHUNK = default_chunk
    after = machine()
    command = " ".join([".venv/bin/python -m bench.caption_chunks"] + (argv if argv is not None else sys.argv[1:]))
    text = "\n".join([
        f"## Run of {time.strftime('%Y-%m-%d %H:%M')}",
        "",
        "    " + command,
        "",
        f"{machine_line(before, after)}; jax {jax.__version__}. captions.CHUNK in "
        f"this code: {default_chunk}. Median ms (quartiles) from new caption strings to features:",
        "",
        "| batch | variant | ms | captions/s | runs |",
        "|---|---|---|---|---|",
        *rows,
        "",
    ])
    print_section(text, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
