"""Corpus splits: takes held out in every content x style cell (default), whole actors held out (option)."""

import itertools

import pytest

from t2mjax.data import corpus_splits, label_captions
from t2mjax.data.readers import bandai

TAKES_PER_CELL = 41  # about the corpus' 2,902 clips / 70 cells


def _labels(takes=TAKES_PER_CELL):
    return {f"c/{content}_{style}_{take:03d}": {"content": content, "style": style, "take": take,
                                                 "actor": bandai.ACTOR_OF_STYLE[style]}
            for content, style in itertools.product(label_captions.DEFAULT_CONTENTS, label_captions.DEFAULT_STYLES)
            for take in range(1, takes + 1)}


def _by_cell(labels, splits):
    cells = {}
    for clip_id, clip_labels in labels.items():
        cells.setdefault((clip_labels["content"], clip_labels["style"]), []).append(splits[clip_id])
    return cells


def test_every_cell_holds_out_the_same_share_of_its_takes():
    labels = _labels()
    splits = corpus_splits.take_split(labels, 0.05, 0.05)
    assert splits.keys() == labels.keys()
    for cell, assigned in _by_cell(labels, splits).items():
        assert (assigned.count("test"), assigned.count("val"), assigned.count("train")) == (3, 3, 35), cell


def test_take_split_is_deterministic_and_seeded():
    labels = _labels()
    first = corpus_splits.take_split(labels, 0.1, 0.1)
    assert corpus_splits.take_split(dict(reversed(labels.items())), 0.1, 0.1) == first
    other_seed = corpus_splits.take_split(labels, 0.1, 0.1, seed=1)
    assert other_seed != first
    assert sorted(other_seed.values()) == sorted(first.values())  # the same shares, other takes


def test_small_cells_keep_a_train_take():
    for takes, expected in ((1, (0, 0, 1)), (2, (1, 0, 1)), (3, (1, 1, 1))):
        labels = {k: v for k, v in _labels(takes).items() if v["content"] == "run" and v["style"] == "normal"}
        assigned = list(corpus_splits.take_split(labels, 0.05, 0.05).values())
        assert (assigned.count("test"), assigned.count("val"), assigned.count("train")) == expected


def test_actor_split_holds_out_whole_style_groups():
    labels = _labels()
    for actor, held_out_styles in enumerate(bandai.ACTOR_STYLES):
        splits = corpus_splits.actor_split(labels, 0.05, held_out_actor=actor)
        test_styles = {labels[k]["style"] for k, split in splits.items() if split == "test"}
        train_styles = {labels[k]["style"] for k, split in splits.items() if split == "train"}
        assert test_styles == set(held_out_styles) and not test_styles & train_styles
        for (content, style), assigned in _by_cell(labels, splits).items():
            if style in held_out_styles:
                assert set(assigned) == {"test"}
            else:
                assert assigned.count("val") == 3 and "test" not in assigned
        assert corpus_splits.actor_split(labels, 0.05, held_out_actor=actor) == splits


def test_bad_rule_and_actor_are_named():
    with pytest.raises(ValueError, match="split rule: must be one of"):
        corpus_splits.corpus_split(_labels(1), "styles", 0.05, 0.05)
    with pytest.raises(ValueError, match="held_out_actor: no clip of actor 5"):
        corpus_splits.corpus_split(_labels(1), corpus_splits.ACTORS, 0.05, 0.05, held_out_actor=5)
    assert corpus_splits.corpus_split({}, corpus_splits.TAKES, 0.05, 0.05) == {}
