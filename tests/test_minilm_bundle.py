"""A bundle whose text encoder is a minilm component: the manifest's text_encoder, the engine's caption features,
the rules that keep features and models matched, and CLIP bundles written before the field existed."""

import json
import shutil

import jax
import numpy as np
import pytest

from convert import minilm as convert_minilm
from t2mjax.persistence import bundle
from t2mjax.text import caption_features, minilm
from t2mjax.geometry import constraints
from t2mjax.text.captions import CaptionEncoder, SentenceEncoder
from t2mjax.runtime.engine import Engine
from t2mjax.testing.configs import tiny_minilm
from t2mjax.testing.synthetic import build_synthetic_bundle, synthetic_parts, synthetic_stats

LAYOUT = {"root_mode": "absolute", "face_sign": -1.0, "fps": 30.0}


def minilm_parts(gpt_kind="minilm", controller_kind="minilm"):
    """The tiny synthetic parts with a tiny random MiniLM (the real tokenizer) in place of CLIP."""
    parts = synthetic_parts("tiny")
    parts.pop("clip")
    cfg = tiny_minilm(width=parts["gpt"][1].clip_dim)
    tokenizer = json.loads(convert_minilm.locate().read(convert_minilm.TOKENIZER))
    variables = jax.tree_util.tree_map(np.asarray, jax.jit(minilm.init, static_argnums=1)(jax.random.key(5), cfg))
    parts["minilm"] = (variables, cfg, {"tokenizer": tokenizer})
    for name, kind in (("gpt", gpt_kind), ("controller", controller_kind)):
        variables, component_cfg, meta = parts[name]
        parts[name] = (variables, component_cfg, {**meta, "caption_features": {"kind": kind}})
    return parts


@pytest.fixture(scope="module")
def minilm_bundle(tmp_path_factory):
    return bundle.save_bundle(tmp_path_factory.mktemp("b") / "bundle", minilm_parts(), synthetic_stats(), LAYOUT, {})


@pytest.fixture(scope="module")
def clip_bundle(tmp_path_factory):
    return build_synthetic_bundle(tmp_path_factory.mktemp("c") / "clip")


def copy_of(loaded, tmp_path):
    return shutil.copytree(loaded.path, tmp_path / "copy")


@pytest.mark.slow
def test_the_manifest_names_the_text_encoder(minilm_bundle, clip_bundle):
    assert minilm_bundle.manifest[bundle.TEXT_ENCODER] == "minilm"
    assert clip_bundle.manifest[bundle.TEXT_ENCODER] == "clip"


@pytest.mark.slow
def test_the_engine_reads_captions_with_the_bundles_minilm(minilm_bundle):
    engine = Engine.load(minilm_bundle.path)
    assert engine.text_kind == "minilm" and isinstance(engine.captions, SentenceEncoder)
    component = minilm_bundle.components["minilm"]
    direct = SentenceEncoder.from_component(component.variables, component.config, component.meta)
    features = engine.encode(["a person walks forward", "someone jogs quickly"])
    np.testing.assert_allclose(features, direct.encode(["a person walks forward", "someone jogs quickly"]),
                               atol=1e-6, rtol=0)
    np.testing.assert_allclose(np.linalg.norm(features, axis=-1), 1.0, atol=1e-6)
    assert not engine._own_controller_features  # the controller reads the GPT's (MiniLM's) features
    clip, = engine.generate(["a person walks forward"], [constraints.parse_waypoints("0,0,0;63,1,1")], 64,
                            jax.random.key(0))
    assert clip.features.shape == (64, 369) and np.isfinite(clip.features).all()


@pytest.mark.slow
def test_a_clip_bundle_without_the_field_behaves_as_before(clip_bundle, tmp_path):
    directory = copy_of(clip_bundle, tmp_path)
    manifest = json.loads((directory / bundle.MANIFEST).read_text())
    del manifest[bundle.TEXT_ENCODER]  # as bundles written before the field
    (directory / bundle.MANIFEST).write_text(json.dumps(manifest))
    old = Engine.load(directory)
    assert old.text_kind == "clip" and type(old.captions) is CaptionEncoder
    caption = ["a person walks in a circle"]
    reference = CaptionEncoder(clip_bundle.variables("clip"), clip_bundle.config("clip")).encode(caption)
    np.testing.assert_array_equal(old.encode(caption), reference)


@pytest.mark.slow
def test_the_field_must_name_the_bundles_text_component(clip_bundle, tmp_path):
    directory = copy_of(clip_bundle, tmp_path)
    manifest = json.loads((directory / bundle.MANIFEST).read_text())
    (directory / bundle.MANIFEST).write_text(json.dumps({**manifest, bundle.TEXT_ENCODER: "minilm"}))
    with pytest.raises(ValueError, match=r"text_encoder must name the bundle's text component .* got 'minilm'"):
        bundle.load_bundle(directory)


@pytest.mark.parametrize("gpt_kind,controller_kind,message", [
    ("clip", "minilm", "the gpt was trained on 'clip' caption features, but the bundle's text encoder is a minilm"),
    ("minilm", "seeded", "the controller was trained on 'seeded' caption features, but the bundle's text encoder"),
])
@pytest.mark.slow
def test_features_must_be_the_ones_the_models_were_trained_on(tmp_path, gpt_kind, controller_kind, message):
    with pytest.raises(ValueError, match=message):
        bundle.save_bundle(tmp_path / "b", minilm_parts(gpt_kind, controller_kind), synthetic_stats(), LAYOUT, {})


def test_a_minilm_trained_gpt_needs_the_minilm_component(tmp_path):
    parts = synthetic_parts("tiny")
    variables, cfg, meta = parts["gpt"]
    parts["gpt"] = (variables, cfg, {**meta, "caption_features": {"kind": "minilm"}})
    with pytest.raises(ValueError, match="the gpt was trained on all-MiniLM-L6-v2 caption features .* no minilm"):
        bundle.save_bundle(tmp_path / "b", parts, synthetic_stats(), LAYOUT, {})


@pytest.mark.slow
def test_one_text_encoder_and_matching_widths(tmp_path):
    parts = minilm_parts()
    parts["clip"] = synthetic_parts("tiny")["clip"]
    with pytest.raises(ValueError, match="one text encoder: clip or minilm, not both"):
        bundle.save_bundle(tmp_path / "b", parts, synthetic_stats(), LAYOUT, {})
    parts = minilm_parts()
    variables, cfg, meta = parts["minilm"]
    narrow = tiny_minilm(width=16)
    parts["minilm"] = (minilm.init(jax.random.key(0), narrow), narrow, meta)
    with pytest.raises(ValueError, match="gpt.clip_dim 32 must equal minilm.width 16"):
        bundle.save_bundle(tmp_path / "b", parts, synthetic_stats(), LAYOUT, {})


def test_minilm_features_need_a_minilm_encoder(clip_bundle):
    clip_encoder = CaptionEncoder(clip_bundle.variables("clip"), clip_bundle.config("clip"))
    with pytest.raises(ValueError, match="its caption features are all-MiniLM-L6-v2's"):
        caption_features.controller_caption_features(["a person walks"], {"caption_features": {"kind": "minilm"}},
                                                     32, clip_encoder)


@pytest.mark.slow
def test_the_packaged_apache_model_keeps_its_nearest_caption_rule():
    from t2mjax.persistence import default_model
    from t2mjax.text import text_table

    engine = Engine.load(default_model.model_dir("t2mjax-small"))
    assert bundle.TEXT_ENCODER not in engine.bundle.manifest  # written before the field
    assert engine.text_kind == "text" and isinstance(engine.captions, text_table.TableEncoder)
    index, _ = engine.captions.match("a person walks forward")
    assert engine.captions.cfg.captions[index] == "A person walks forward and picks something up from the ground"
    np.testing.assert_array_equal(engine.encode(["a person walks forward"])[0], engine.captions.table[index])


@pytest.mark.slow
def test_t2mjax_bundle_assembles_a_minilm_bundle(tmp_path, capsys):
    from t2mjax.persistence import assemble, components
    from t2mjax import cli

    parts = minilm_parts()
    paths = {}
    for name, (variables, cfg, meta) in parts.items():
        paths[name] = str(components.save(tmp_path / name, name, variables, cfg, meta).path)
    stats_dir = tmp_path / "stats"
    stats_dir.mkdir()
    for name, array in synthetic_stats().items():
        np.save(stats_dir / f"{name}.npy", array)
    argv = ["bundle", "--out", str(tmp_path / "b"), "--stats", str(stats_dir)]
    for name in ("vq", "gpt", "controller", "minilm"):
        argv += [f"--{name}", paths[name]]
    assert cli.main(argv) == 0
    assert bundle.load_bundle(tmp_path / "b").manifest[bundle.TEXT_ENCODER] == "minilm"
    clip_dir = str(components.save(tmp_path / "clip", "clip", *synthetic_parts("tiny")["clip"]).path)
    with pytest.raises(ValueError, match="the gpt was trained on all-MiniLM-L6-v2 caption features"):
        assemble.assemble_bundle(tmp_path / "c", vq=paths["vq"], gpt=paths["gpt"], controller=paths["controller"],
                                 stats=str(stats_dir), clip=clip_dir)
