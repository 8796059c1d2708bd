"""Benchmark (not a test): what all-MiniLM-L6-v2 features mean on the captured corpus' captions. Each paraphrase
query is encoded, and its nearest corpus captions by cosine similarity are listed with their labels.

    .venv/bin/python -m bench.caption_neighbours [--out bench/results/caption_neighbours.md]

The corpus captions are t2mjax.data.label_captions' (every Bandai-Namco-2 content x style pair, 11 paraphrases
each). A query names the content (and, where it implies one, the style) a reader would expect; the summary
counts the queries whose nearest caption has that content / style. For comparison, the nearest caption by the
default model's rule (t2mjax.text.text_table: IDF-weighted token overlap) is listed too.
"""

import argparse
import sys

import numpy as np

from convert import minilm as convert_minilm
from t2mjax.text import minilm, text_table
from t2mjax.text.captions import SentenceEncoder
from t2mjax.data import label_captions

# (query, expected content, expected style or None): paraphrases that share few words with the templates.
QUERIES = (
    ("an old man shuffles forward", "walk", "elderly"),
    ("someone jogs quickly", "run", None),
    ("a person strolls ahead", "walk", None),
    ("a senior citizen walks slowly", "walk", "elderly"),
    ("a weary person trudges along", "walk", "exhausted"),
    ("a man sprints", "run", None),
    ("somebody dashes ahead", "run", None),
    ("an energetic guy runs", "run", "active"),
    ("a lady strolls elegantly", "walk", "feminine"),
    ("a strong man strides forward", "walk", "masculine"),
    ("a kid walking with a bounce", "walk", "youthful"),
    ("a person walking and then turning left", "walk-turn-left", None),
    ("a man veers to the right while walking", "walk-turn-right", None),
    ("someone greets people with the left hand", "wave-left-hand", None),
    ("a woman waves goodbye with her right hand", "wave-right-hand", "feminine"),
    ("someone flails both arms overhead", "wave-both-hands", None),
    ("an elderly woman waves both hands", "wave-both-hands", "elderly"),
    ("someone lifts both arms above the head", "raise-up-both-hands", None),
    ("a person puts the right arm up", "raise-up-right-hand", None),
    ("an exhausted man raises his left hand", "raise-up-left-hand", "exhausted"),
)
NEIGHBOURS = 3


def corpus():
    """The unique corpus captions (first labels kept), in label order."""
    seen = {}
    for caption in label_captions.caption_table():
        seen.setdefault(caption.text, caption)
    return list(seen.values())


def encode(encoder, texts, chunk=256):
    rows = []
    for start in range(0, len(texts), chunk):
        ids_BN, mask_BN = encoder.tokenizer.tokenize(texts[start:start + chunk])
        rows.append(np.asarray(minilm.encode_text(encoder.variables, encoder.cfg, ids_BN, mask_BN)))
    return np.concatenate(rows)


def table(encoder, captions):
    texts = [caption.text for caption in captions]
    features = encode(encoder, texts)
    queries = encode(encoder, [query for query, _, _ in QUERIES])
    overlap_cfg = text_table.TextTableConfig(captions=tuple(texts), width=1)
    overlap = text_table.TableEncoder(text_table.init(None, overlap_cfg), overlap_cfg)
    rows = []
    for (query, content, style), feature in zip(QUERIES, queries):
        cosine = features @ feature  # both L2-normalised
        order = np.argsort(-cosine, kind="stable")[:NEIGHBOURS]
        index, score = overlap.match(query)
        rows.append({"query": query, "content": content, "style": style,
                     "nearest": [(captions[i], float(cosine[i])) for i in order],
                     "overlap": (captions[index], score)})
    return rows


def agreement(rows, pick):
    contents = sum(pick(row).content == row["content"] for row in rows)
    styled = [row for row in rows if row["style"] is not None]
    styles = sum(pick(row).style == row["style"] for row in styled)
    return contents, styles, len(styled)


def markdown(rows, count):
    label = lambda caption: f"{caption.content} / {caption.style}"  # noqa: E731
    lines = [
        "# Caption neighbours: all-MiniLM-L6-v2 on the captured corpus' captions",
        "",
        f"`.venv/bin/python -m bench.caption_neighbours` (weights sha256 "
        f"{convert_minilm.KNOWN_SHA256[convert_minilm.WEIGHTS][:12]}...). "
        f"Corpus: the {count} unique captions of `t2mjax.data.label_captions.caption_table()` (10 contents x 7 "
        "styles of Bandai-Namco-2, 11 template paraphrases each). Each query is encoded with t2mjax.text.minilm and its "
        f"{NEIGHBOURS} nearest corpus captions by cosine similarity are listed with their content / style labels. "
        "Expected labels are the reader's (a style only where the query implies one). The last column is the "
        "nearest caption by the default model's rule (t2mjax.text.text_table, IDF-weighted token overlap) on the same "
        "corpus, for comparison.",
        "",
    ]
    for name, pick in (("MiniLM nearest", lambda row: row["nearest"][0][0]),
                       ("token-overlap nearest", lambda row: row["overlap"][0])):
        contents, styles, styled = agreement(rows, pick)
        lines.append(f"- {name}: content as expected for {contents} / {len(rows)} queries, style for {styles} / "
                     f"{styled} queries that imply one.")
    lines += ["", "| query | expected | MiniLM nearest (cosine, labels) | 2nd | 3rd | token-overlap nearest (score) |",
              "|---|---|---|---|---|---|"]
    for row in rows:
        expected = row["content"] + (f" / {row['style']}" if row["style"] else "")
        cells = [f"{caption.text} ({cosine:.3f}, {label(caption)})" for caption, cosine in row["nearest"]]
        overlap, score = row["overlap"]
        lines.append(f"| {row['query']} | {expected} | " + " | ".join(cells) +
                     f" | {overlap.text} ({score:.2f}, {label(overlap)}) |")
    return "\n".join(lines) + "\n"


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", help="write the markdown table here as well as to stdout")
    args = parser.parse_args(argv)
    encoder = SentenceEncoder.from_component(*convert_minilm.load_encoder())
    captions = corpus()
    text = markdown(table(encoder, captions), len(captions))
    print(text)
    if args.out:
        with open(args.out, "w") as handle:
            handle.write(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
