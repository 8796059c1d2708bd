"""The text table: free text to the nearest training caption, and an engine on a bundle without CLIP."""

import jax
import numpy as np
import pytest

from t2mjax import bundle, constraints, text_table
from t2mjax.captions import seeded_feature
from t2mjax.engine import Engine
from t2mjax.testing.synthetic import synthetic_parts, synthetic_stats

CAPTIONS = ("A person is casually walking forward slowly", "A person runs forward and then leaps over an obstacle",
            "A person walking backward points to the right side with their right hand",
            "A person is doing a hip hop dance while moving around")


def encoder(width=8):
    cfg = text_table.TextTableConfig(captions=CAPTIONS, width=width)
    return text_table.TableEncoder(text_table.init(None, cfg), cfg)


@pytest.mark.parametrize("text,expected", [
    ("a person walks forward slowly", 0),
    ("someone runs and leaps", 1),
    ("walking backward", 2),
    ("hip hop dance", 3),
    (CAPTIONS[2], 2),
])
def test_free_text_finds_the_caption_it_shares_the_rare_tokens_with(text, expected):
    index, score = encoder().match(text)
    assert index == expected and 0 < score <= 1


def test_the_common_words_weigh_little_and_unknown_text_falls_back_to_the_first():
    table = encoder()
    assert table.weights[text_table._tokens("person").pop()] < table.weights[text_table._tokens("leaps").pop()]
    assert table.match("zzz qqq") == (0, 0.0)
    np.testing.assert_array_equal(table.encode(["hip hop"])[0], seeded_feature(CAPTIONS[3], 8))


def test_config_rules():
    with pytest.raises(ValueError, match="captions: must be a non-empty list"):
        text_table.TextTableConfig(captions=())
    with pytest.raises(ValueError, match="must be unique"):
        text_table.TextTableConfig(captions=("a", "a"))
    cfg = text_table.TextTableConfig.from_dict({"captions": ["a", "b"], "width": 4})
    assert cfg.captions == ("a", "b") and hash(cfg)


@pytest.fixture(scope="module")
def table_bundle(tmp_path_factory):
    parts = synthetic_parts("tiny")
    parts.pop("clip")
    cfg = text_table.TextTableConfig(captions=CAPTIONS, width=parts["gpt"][1].clip_dim)
    parts["text"] = (text_table.init(None, cfg), cfg, {"method": "nearest training caption"})
    directory = tmp_path_factory.mktemp("table") / "bundle"
    bundle.save_bundle(directory, parts, synthetic_stats(), {"root_mode": "absolute", "face_sign": -1.0, "fps": 30.0}, {})
    return directory


def test_an_engine_without_clip_says_which_caption_it_used(table_bundle):
    engine = Engine.load(table_bundle)
    assert engine.text_kind == "text"
    clip = engine.generate(["a person jogs and jumps"], [constraints.parse_waypoints("0,0,0;63,1,1")], 64,
                           jax.random.key(0))[0]
    assert clip.features.shape == (64, 369) and clip.caption == "a person jogs and jumps"
    assert clip.notes[0].startswith("caption: no CLIP in this bundle; 'a person jogs and jumps' was matched to the "
                                    f"training caption {CAPTIONS[1]!r}")


def test_a_bundle_holds_one_text_encoder(tmp_path):
    parts = synthetic_parts("tiny")
    cfg = text_table.TextTableConfig(captions=CAPTIONS, width=parts["gpt"][1].clip_dim)
    parts["text"] = (text_table.init(None, cfg), cfg, {})
    with pytest.raises(ValueError, match="one text encoder: clip or text, not both"):
        bundle.save_bundle(tmp_path / "b", parts, synthetic_stats(), {"root_mode": "absolute", "face_sign": -1.0,
                                                                      "fps": 30.0}, {})
    parts.pop("clip")
    wrong = text_table.TextTableConfig(captions=CAPTIONS, width=7)
    parts["text"] = (text_table.init(None, wrong), wrong, {})
    with pytest.raises(ValueError, match="gpt.clip_dim 32 must equal text.width 7"):
        bundle.save_bundle(tmp_path / "c", parts, synthetic_stats(), {"root_mode": "absolute", "face_sign": -1.0,
                                                                      "fps": 30.0}, {})
