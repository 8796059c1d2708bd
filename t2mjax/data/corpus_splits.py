"""Splits of a labelled corpus that hold something out: takes within every content x style cell, or whole actors.

`takes` (the default): in every (content, style) cell, the takes are ordered by sha256(seed, content, style,
take); the first ceil(test_fraction n) go to test, the next ceil(val_fraction n) to val, the rest to train, and
at least one take of a cell stays in train (val gives way first). Every cell of 3 or more takes thus has
held-out takes, and the same labels always give the same split.

`actors`: every clip of the held-out actor (a whole group of styles, readers/bandai.ACTOR_STYLES) goes to
test; among the other actors' clips, val is chosen as in `takes` with no test share. A model trained on it has
never seen those styles.

Input: clip id -> labels ({"content", "style", "take", "actor", ...}); output: clip id -> split.
"""

import hashlib
import math

TAKES, ACTORS = "takes", "actors"
RULES = (TAKES, ACTORS)
DEFAULT_HELD_OUT_ACTOR = 2  # the feminine + youthful actor: its two styles are the furthest from "normal"


def _rank(seed, labels):
    text = f"{seed}|{labels['content']}|{labels['style']}|{labels['take']}"
    return hashlib.sha256(text.encode()).hexdigest()


def _cells(labels_by_id):
    cells = {}
    for clip_id, labels in labels_by_id.items():
        cells.setdefault((labels["content"], labels["style"]), []).append(clip_id)
    return cells


def take_split(labels_by_id, val_fraction, test_fraction, seed=0):
    """clip id -> "train" / "val" / "test": a fixed share of the takes of every content x style cell held out."""
    splits = {}
    for ids in _cells(labels_by_id).values():
        ids = sorted(ids, key=lambda clip_id: (_rank(seed, labels_by_id[clip_id]), clip_id))
        test = min(math.ceil(test_fraction * len(ids)), len(ids) - 1)
        val = min(math.ceil(val_fraction * len(ids)), len(ids) - 1 - test)
        for position, clip_id in enumerate(ids):
            splits[clip_id] = "test" if position < test else "val" if position < test + val else "train"
    return splits


def actor_split(labels_by_id, val_fraction, held_out_actor=DEFAULT_HELD_OUT_ACTOR, seed=0):
    """clip id -> split: the held-out actor's clips in test, val takes held out from the others' cells."""
    actors = sorted({labels["actor"] for labels in labels_by_id.values()}, key=str)
    if held_out_actor not in actors:
        raise ValueError(f"held_out_actor: no clip of actor {held_out_actor!r}; the clips' actors are {actors}")
    others = {k: v for k, v in labels_by_id.items() if v["actor"] != held_out_actor}
    splits = take_split(others, val_fraction, 0.0, seed)
    splits.update({k: "test" for k, v in labels_by_id.items() if v["actor"] == held_out_actor})
    return splits


def corpus_split(labels_by_id, rule, val_fraction, test_fraction, held_out_actor=DEFAULT_HELD_OUT_ACTOR, seed=0):
    """The split `rule` (TAKES or ACTORS) of a labelled corpus; {} when there are no labelled clips."""
    if rule not in RULES:
        raise ValueError(f"split rule: must be one of {RULES}, got {rule!r}")
    if not labels_by_id:
        return {}
    if rule == TAKES:
        return take_split(labels_by_id, val_fraction, test_fraction, seed)
    return actor_split(labels_by_id, val_fraction, held_out_actor, seed)
