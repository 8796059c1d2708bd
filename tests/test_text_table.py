"""The text table: free text to the nearest training caption, and an engine on a bundle without CLIP."""

import jax
import numpy as np
import pytest

from t2mjax.persistence import bundle
from t2mjax.text import caption_features, text_table
from t2mjax.geometry import constraints
from t2mjax import controller as ctrl
from t2mjax.text.captions import seeded_feature
from t2mjax.runtime.engine import Engine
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


def with_controller_features(parts, kind, **changes):
    variables, cfg, meta = parts["controller"]
    if changes:
        cfg = cfg.__class__(**{**cfg.to_dict(), **changes})
        variables = jax.jit(ctrl.init, static_argnums=1)(jax.random.key(3), cfg)
    parts["controller"] = (variables, cfg, {**meta, "caption_features": {"kind": kind}})
    return parts


@pytest.fixture(scope="module")
def table_bundle(tmp_path_factory):
    parts = with_controller_features(synthetic_parts("tiny"), "seeded")
    parts.pop("clip")
    cfg = text_table.TextTableConfig(captions=CAPTIONS, width=parts["gpt"][1].clip_dim)
    parts["text"] = (text_table.init(None, cfg), cfg, {"method": "nearest training caption"})
    directory = tmp_path_factory.mktemp("table") / "bundle"
    bundle.save_bundle(directory, parts, synthetic_stats(), {"root_mode": "absolute", "face_sign": -1.0, "fps": 30.0}, {})
    return directory


@pytest.mark.slow
def test_an_engine_without_clip_says_which_caption_it_used(table_bundle):
    engine = Engine.load(table_bundle)
    assert engine.text_kind == "text"
    clip = engine.generate(["a person jogs and jumps"], [constraints.parse_waypoints("0,0,0;63,1,1")], 64,
                           jax.random.key(0))[0]
    assert clip.features.shape == (64, 369) and clip.caption == "a person jogs and jumps"
    assert clip.notes[0].startswith("caption: no CLIP in this bundle; 'a person jogs and jumps' was matched to the "
                                    f"training caption {CAPTIONS[1]!r}")


@pytest.mark.slow
def test_a_bundle_holds_one_text_encoder(tmp_path):
    parts = with_controller_features(synthetic_parts("tiny"), "seeded")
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


@pytest.mark.slow
def test_a_controller_of_caption_classes_in_a_clip_bundle(tmp_path):
    parts = with_controller_features(synthetic_parts("tiny"), "class", caption_dim=caption_features.CLASS_DIM)
    bundle.save_bundle(tmp_path / "b", parts, synthetic_stats(), {"root_mode": "absolute", "face_sign": -1.0,
                                                                  "fps": 30.0}, {})
    engine = Engine.load(tmp_path / "b")
    assert engine.controller_kind == "class"
    rows = [constraints.parse_waypoints("0,0,0;63,2,2")] * 2
    jog, walk = engine.generate(["a person jogs", "a person walks"], rows, 64, jax.random.key(0))
    controller = jax.jit(ctrl.rollout, static_argnames=("cfg", "num_steps"))
    feature = caption_features.class_feature("jog")[None]
    arrays = rows[0].to_arrays(64, 16)
    expected = controller(engine.bundle.variables("controller"), engine.configs["controller"], feature,
                          arrays[0][None], arrays[1][None], 64, num_steps=64).P[0]
    np.testing.assert_allclose(jog.path, expected, atol=1e-5)
    assert np.abs(jog.path - walk.path).max() > 1e-4  # the classes steer differently
    with pytest.raises(ValueError, match="controller.caption_dim 32 must be 512: its caption features are the "
                                         "caption classes'"):
        bundle.save_bundle(tmp_path / "c", with_controller_features(synthetic_parts("tiny"), "class"),
                           synthetic_stats(), {"root_mode": "absolute", "face_sign": -1.0, "fps": 30.0}, {})
    parts = with_controller_features(synthetic_parts("tiny"), "clip")
    parts.pop("clip")
    cfg = text_table.TextTableConfig(captions=CAPTIONS, width=parts["gpt"][1].clip_dim)
    parts["text"] = (text_table.init(None, cfg), cfg, {})
    with pytest.raises(ValueError, match="trained on CLIP caption features .* but the bundle has no clip component"):
        bundle.save_bundle(tmp_path / "d", parts, synthetic_stats(), {"root_mode": "absolute", "face_sign": -1.0,
                                                                      "fps": 30.0}, {})
