"""Measurement (not a test): captions in words the corpus' caption templates do not use, each generated along a
path that suits it, and the body evaluator's content (and style) label of each generated clip.

    .venv/bin/python -m bench.free_text [--bundle DIR] [--out figures.json]

The captions are this file's FREE_TEXT: two per content label of the Bandai-Namco-2 corpus, written for this
benchmark with other verbs and nouns than t2mjax/data/label_captions.py's templates. Before generating, each is
checked against every template caption: none is a template, and the table lists the template words it shares
(articles and other function words left out). Paths: forward for walks, turns that bend the way the caption
says (a right turn bends towards -x from +z here, as the corpus' walk-turn-right clips do), a fast straight for
runs, and standing in place for the hand contents. Each clip: seed 0, the engine's foot cleanup on; the label is
the argmax of the evaluator's mean logits over the clip's valid frames (t2mjax.evaluation.body_fidelity.embed).
"""

import argparse
import json
import re
import sys

import jax
import numpy as np

from t2mjax.data import label_captions
from t2mjax.evaluation import body_fidelity
from t2mjax.geometry import constraints
from t2mjax.persistence import default_model
from t2mjax.runtime.engine import Engine

# Per path: (frames, waypoints "frame,x,z;..."); the corpus' clips of each content have about these speeds.
PATHS = {
    "forward": (150, "0,0,0;75,0,1.75;149,0,3.5"),
    "bend-right": (130, "0,0,0;65,0,3.0;129,-3.2,3.6"),
    "bend-left": (130, "0,0,0;65,0,3.0;129,3.2,3.6"),
    "sprint": (70, "0,0,0;35,0,3.8;69,0,7.6"),
    "stand": (150, "0,0,0;149,0,0"),
}
FREE_TEXT = (  # (caption, content label it asks for, path)
    ("a pedestrian strolls along the pavement at an easy pace", "walk", "forward"),
    ("somebody ambles down a long corridor", "walk", "forward"),
    ("a shopper strolls on, then veers round to his right", "walk-turn-right", "bend-right"),
    ("a hiker paces along the trail and bears off rightwards", "walk-turn-right", "bend-right"),
    ("a pedestrian strolls on, then veers round to her left", "walk-turn-left", "bend-left"),
    ("a hiker paces along the trail and bears off leftwards", "walk-turn-left", "bend-left"),
    ("an athlete sprints down the track", "run", "sprint"),
    ("a jogger dashes along at top speed", "run", "sprint"),
    ("a fan greets the crowd, flapping two palms overhead side to side", "wave-both-hands", "stand"),
    ("a child signals goodbye by swinging two palms from side to side", "wave-both-hands", "stand"),
    ("a girl says hello, her left palm swinging from side to side", "wave-left-hand", "stand"),
    ("the guide signals goodbye by swinging the left palm to and fro", "wave-left-hand", "stand"),
    ("a boy says hello, his right palm swinging from side to side", "wave-right-hand", "stand"),
    ("the guide signals goodbye by swinging the right palm to and fro", "wave-right-hand", "stand"),
    ("a fan cheers with two fists stretched high overhead", "raise-up-both-hands", "stand"),
    ("somebody surrenders, reaching toward the sky with two palms", "raise-up-both-hands", "stand"),
    ("a pupil volunteers an answer, left fist stretched high", "raise-up-left-hand", "stand"),
    ("somebody reaches toward the ceiling with the left palm", "raise-up-left-hand", "stand"),
    ("a pupil volunteers an answer, right fist stretched high", "raise-up-right-hand", "stand"),
    ("somebody reaches toward the ceiling with the right palm", "raise-up-right-hand", "stand"),
)
FUNCTION_WORDS = {"a", "an", "the", "and", "to", "of", "in", "on", "at", "by", "with", "his", "her", "then",
                  "from", "up", "is", "as", "if", "like", "way", "some", "few", "lots"}


def _words(text):
    return set(re.findall(r"[a-z]+", text.lower()))


def template_words():
    return set().union(*(_words(caption.text) for caption in label_captions.caption_table())) - FUNCTION_WORDS


def check_novel(captions):
    """{caption: sorted template words it shares}; ValueError when a caption is a template caption."""
    templates = {caption.text for caption in label_captions.caption_table()}
    used = template_words()
    for caption in captions:
        if caption in templates:
            raise ValueError(f"free text: {caption!r} is a template caption")
    return {caption: sorted(_words(caption) & used) for caption in captions}


def measure(bundle_dir, evaluator_dir=None):
    engine = Engine.load(bundle_dir)
    evaluator = body_fidelity.load(evaluator_dir)
    shared = check_novel([caption for caption, _, _ in FREE_TEXT])
    rows = []
    for caption, content, path in FREE_TEXT:
        frames, waypoints = PATHS[path]
        clip = engine.generate([caption], [constraints.parse_waypoints(waypoints)], frames,
                               [jax.random.PRNGKey(0)], cleanup=True)[0]
        valid = max(int(clip.valid_len), 2)
        _, content_logits, style_logits = body_fidelity.embed(evaluator, [np.asarray(clip.features[:valid])])
        label = evaluator.config.contents[int(np.argmax(content_logits[0]))]
        rows.append({"caption": caption, "asked": content, "path": path, "frames": frames, "valid": valid,
                     "content": label, "right": label == content,
                     "style": evaluator.config.styles[int(np.argmax(style_logits[0]))],
                     "template_words": shared[caption]})
    return {"bundle": str(bundle_dir), "right": sum(row["right"] for row in rows), "captions": len(rows),
            "rows": rows}


def table(figures):
    lines = ["| caption | asked | path | evaluator's content | right | evaluator's style | template words shared |",
             "|---|---|---|---|---|---|---|"]
    for row in figures["rows"]:
        lines.append(f"| {row['caption']} | {row['asked']} | {row['path']} | {row['content']} | "
                     f"{'yes' if row['right'] else 'no'} | {row['style']} | {', '.join(row['template_words']) or '-'} |")
    lines.append(f"\n{figures['right']} of {figures['captions']} right.")
    return "\n".join(lines)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--bundle", help="bundle directory (default: the packaged default model)")
    parser.add_argument("--evaluator", help="a motion_evaluator component (default: the shipped one)")
    parser.add_argument("--out", help="also write the figures as JSON here")
    args = parser.parse_args(argv)
    figures = measure(default_model.resolve(args.bundle), args.evaluator)
    print(table(figures))
    if args.out:
        with open(args.out, "w", encoding="utf-8") as handle:
            json.dump(figures, handle, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
