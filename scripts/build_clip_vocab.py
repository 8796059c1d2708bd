"""Regenerate t2mjax/assets/clip_vocab.json.gz and clip_merges.txt.gz from OpenAI's public CLIP BPE file.

The source is `bpe_simple_vocab_16e6.txt.gz` from the `clip` package (MIT licence, OpenAI). OpenAI's
tokenizer uses only the first 48894 merges of that file (49408 ids in all): 256 byte symbols, the same 256
with the end-of-word marker `</w>`, one token per merge, then <|startoftext|> and <|endoftext|>. The files
written here are the standard vocab.json / merges.txt pair in that order, gzip-compressed.

    python scripts/build_clip_vocab.py [--source PATH] [--out-dir t2mjax/assets]
"""

import argparse
import gzip
import importlib.util
import json
import pathlib

REPO = pathlib.Path(__file__).resolve().parents[1]
VOCAB_SIZE = 49408
# The merges OpenAI keeps: 49408 ids minus 2 x 256 byte symbols minus the 2 special tokens.
NUM_MERGES = VOCAB_SIZE - 2 * 256 - 2


def default_source():
    """The BPE file inside the installed `clip` package (found without importing it: it needs its deps)."""
    spec = importlib.util.find_spec("clip")
    if spec is None or not spec.submodule_search_locations:
        raise FileNotFoundError("the `clip` package (clip-anytorch) is not installed; pass --source")
    return pathlib.Path(spec.submodule_search_locations[0]) / "bpe_simple_vocab_16e6.txt.gz"


def byte_symbols():
    """The 256 printable stand-ins for bytes, in the order OpenAI (and GPT-2) number them."""
    printable = [*range(ord("!"), ord("~") + 1), *range(ord("¡"), ord("¬") + 1), *range(ord("®"), ord("ÿ") + 1)]
    codes = printable[:]
    extra = 0
    for byte in range(256):
        if byte not in printable:
            printable.append(byte)
            codes.append(256 + extra)
            extra += 1
    return [chr(c) for c in codes]


def build(source):
    lines = gzip.open(source).read().decode("utf-8").split("\n")
    merges = [tuple(line.split()) for line in lines[1 : NUM_MERGES + 1]]  # line 0 is the version header
    if len(merges) != NUM_MERGES or any(len(m) != 2 for m in merges):
        raise ValueError(f"{source}: expected {NUM_MERGES} two-symbol merges after the header")
    symbols = byte_symbols()
    tokens = symbols + [s + "</w>" for s in symbols] + ["".join(m) for m in merges]
    tokens += ["<|startoftext|>", "<|endoftext|>"]
    vocab = {token: index for index, token in enumerate(tokens)}
    if len(vocab) != VOCAB_SIZE:
        raise ValueError(f"{source}: {len(tokens)} tokens give {len(vocab)} distinct ids, expected {VOCAB_SIZE}")
    return vocab, merges


def write_gzip(path, text):
    # mtime=0 so that regenerating gives byte-identical files.
    with open(path, "wb") as raw, gzip.GzipFile(fileobj=raw, mode="wb", mtime=0, filename="") as handle:
        handle.write(text.encode("utf-8"))


def write_assets(source, out_dir):
    vocab, merges = build(source)
    out_dir = pathlib.Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    write_gzip(out_dir / "clip_vocab.json.gz", json.dumps(vocab, ensure_ascii=False, separators=(",", ":")))
    write_gzip(out_dir / "clip_merges.txt.gz", "#version: 0.2\n" + "".join(f"{a} {b}\n" for a, b in merges))
    return vocab, merges


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--source", type=pathlib.Path, default=None, help="default: the clip package's file")
    parser.add_argument("--out-dir", type=pathlib.Path, default=REPO / "t2mjax" / "assets")
    args = parser.parse_args()
    vocab, merges = write_assets(args.source or default_source(), args.out_dir)
    print(f"wrote {len(vocab)} tokens and {len(merges)} merges to {args.out_dir}")


if __name__ == "__main__":
    main()
