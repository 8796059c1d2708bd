"""The text component of a bundle trained on seeded caption features: a table of the GPT's training captions.

    python -m train.text_table --gpt RUN/gpt --out RUN/text [--force]

Axis letters: N table captions, C caption feature width.
The captions are the ones the GPT component records in meta["caption_features"] (t2mjax/text/caption_features.py);
the width is its clip_dim, so each row is exactly the feature the GPT saw for that caption in training.
"""

import argparse
import sys

from t2mjax.persistence import components
from t2mjax.text import text_table
from t2mjax.core import argtypes


def gpt_captions(gpt_dir):
    """(captions, width) of a GPT component trained on seeded caption features; ValueError otherwise."""
    gpt = components.load(gpt_dir, kind="gpt")
    spec = gpt.meta.get("caption_features", {})
    if spec.get("kind") != "seeded" or not spec.get("captions"):
        raise ValueError(f"gpt: {gpt_dir} records caption_features {spec!r}; a text table needs a GPT trained on "
                         "seeded features of its captions (train gpt --caption-features seeded)")
    return tuple(spec["captions"]), int(gpt.config.clip_dim)


def build(gpt_dir, out, force=False):
    """Write the text component `out` for the GPT at `gpt_dir`; returns its TextTableConfig."""
    captions, width = gpt_captions(gpt_dir)
    cfg = text_table.TextTableConfig(captions=captions, width=width)
    variables = text_table.init(None, cfg)
    components.save(out, "text", variables, cfg, {"source": f"train.text_table from {gpt_dir}",
                                                  "caption_features": {"kind": "seeded"}}, force=force)
    return cfg


def main(argv=None):
    parser = argparse.ArgumentParser(prog="python -m train.text_table", description=__doc__.split("\n\n")[0])
    parser.add_argument("--gpt", required=True, help="GPT component directory trained on seeded caption features")
    parser.add_argument("--out", required=True, help="text component directory to create")
    parser.add_argument("--force", action="store_true", help="replace an existing directory")
    args = parser.parse_args(argv)

    def run():
        cfg = build(args.gpt, args.out, args.force)
        print(f"wrote {args.out}: {len(cfg.captions)} captions, width {cfg.width}")

    return argtypes.exit_status(run, "train.text_table: error")


if __name__ == "__main__":
    sys.exit(main())
