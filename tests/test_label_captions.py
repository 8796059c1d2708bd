"""Captions from the Bandai-Namco-2 labels: vocabularies, paraphrases, mirroring, label records."""

import pytest

from t2mjax.data import label_captions, mirror
from tests.conftest import SHARED

SAMPLE_CFG = SHARED / "data" / "bandai-namco-2" / "sample" / "cfg"


def test_sample_cfg_gives_the_known_vocabulary():
    vocabulary = label_captions.read_vocabulary(SAMPLE_CFG)
    assert vocabulary.contents == label_captions.DEFAULT_CONTENTS
    assert vocabulary.styles == label_captions.DEFAULT_STYLES
    assert len(vocabulary.contents) == 10 and len(vocabulary.styles) == 7


def test_every_pair_has_several_distinct_captions_naming_no_other_pair():
    table = label_captions.caption_table()
    pairs = {(c.content, c.style) for c in table}
    assert len(pairs) == 70
    texts = [c.text for c in table]
    assert len(texts) == len(set(texts)), "a caption text belongs to two label pairs"
    for content, style in pairs:
        captions = label_captions.captions_for(content, style)
        assert len(captions) >= 5 and len(set(captions)) == len(captions)
        assert all(c == c.strip() and c.islower() for c in captions)


def test_side_words_follow_the_content_label():
    for caption in label_captions.captions_for("wave-left-hand", "elderly"):
        assert "left" in caption.split() and "right" not in caption.split()
    for caption in label_captions.captions_for("walk-turn-right", "normal"):
        assert "right" in caption.split() and "left" not in caption.split()
    for caption in label_captions.captions_for("wave-both-hands", "active"):
        assert "left" not in caption and "right" not in caption


@pytest.mark.parametrize("content", label_captions.DEFAULT_CONTENTS)
def test_mirroring_a_caption_gives_a_caption_of_the_mirrored_content(content):
    other = label_captions.mirrored_content(content)
    assert label_captions.mirrored_content(other) == content
    for style in label_captions.DEFAULT_STYLES:
        mirrored = tuple(mirror.mirror_caption(c) for c in label_captions.captions_for(content, style))
        assert mirrored == label_captions.captions_for(other, style)


def test_mirrored_content_swaps_sides_only():
    assert label_captions.mirrored_content("wave-left-hand") == "wave-right-hand"
    assert label_captions.mirrored_content("walk-turn-right") == "walk-turn-left"
    assert label_captions.mirrored_content("raise-up-left-hand") == "raise-up-right-hand"
    assert label_captions.mirrored_content("run") == "run"


def test_records_name_the_pair_they_came_from():
    records = label_captions.labelled_captions("run", "exhausted")
    assert {(r.content, r.style) for r in records} == {("run", "exhausted")}
    assert tuple(r.text for r in records) == label_captions.captions_for("run", "exhausted")


def test_unknown_labels_are_named():
    with pytest.raises(ValueError, match="content: unknown label 'swim'"):
        label_captions.captions_for("swim", "normal")
    with pytest.raises(ValueError, match="style: unknown label 'angry'"):
        label_captions.captions_for("walk", "angry")


def test_cfg_files_are_read_in_order_and_checked(tmp_path):
    (tmp_path / "content_label.txt").write_text("dataset-2_run\nwalk\n")
    (tmp_path / "style_label.txt").write_text("dataset-2_normal")
    vocabulary = label_captions.read_vocabulary(tmp_path)
    assert vocabulary.contents == ("run", "walk") and vocabulary.styles == ("normal",)
    assert {c.content for c in label_captions.caption_table(vocabulary)} == {"run", "walk"}
    (tmp_path / "style_label.txt").write_text("dataset-2_normal\ndataset-2_sleepy\n")
    with pytest.raises(ValueError, match=r"styles: no caption templates for \['sleepy'\]"):
        label_captions.read_vocabulary(tmp_path)
    (tmp_path / "style_label.txt").write_text("normal\nnormal\n")
    with pytest.raises(ValueError, match="without repeats"):
        label_captions.read_vocabulary(tmp_path)
    (tmp_path / "style_label.txt").write_text("\n\n")
    with pytest.raises(ValueError, match="style_label.txt: no labels"):
        label_captions.read_vocabulary(tmp_path)
