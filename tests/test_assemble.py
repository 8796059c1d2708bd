"""`t2mjax bundle` (t2mjax/persistence/assemble.py): a bundle from component directories plus stats, its layout read off
the stats, a text table in place of CLIP (the Engine generates from it), and a clear error for every pair of
components that does not fit together."""

import json

import jax
import numpy as np
import pytest

from t2mjax.persistence import assemble, bundle, components
from t2mjax import cli
from t2mjax.geometry import constraints
from t2mjax.text import text_table
from t2mjax.controller import ControllerConfig
from t2mjax.runtime.engine import Engine
from t2mjax.testing import synthetic
from t2mjax.testing.configs import tiny_gpt, tiny_vq
from tests.numpy_init import random_variables

CLIP_CFG = synthetic.CONFIGS["tiny"]["clip"]  # the CLIP tokenizer's vocabulary and context, tiny width
FEATURE = CLIP_CFG.embed_dim


def _stats(root_std):
    """Stats over the first 310 dims; root x and z with std `root_std` m (>= 0.3: absolute, else delta)."""
    std = np.full(bundle.NUM_ACTIVE, 0.2, np.float32)
    std[[0, 2]] = root_std
    return {"Mean": np.zeros(bundle.NUM_ACTIVE, np.float32), "Std": std,
            "ActiveDims": np.arange(bundle.NUM_ACTIVE, dtype=np.int64),
            "ConstFill": np.zeros(bundle.NUM_FEATURES - bundle.NUM_ACTIVE, np.float32)}


def _write_stats(directory, stats):
    directory.mkdir(parents=True)
    for name, array in stats.items():
        np.save(directory / f"{name}.npy", array)
    return directory


def _component(directory, kind, cfg, meta=None, seed=0):
    variables = random_variables(components.KINDS[kind].abstract(cfg), seed=seed)
    components.save(directory, kind, variables, cfg, meta or {})
    return str(directory)


@pytest.fixture(scope="module")
def parts(tmp_path_factory):
    root = tmp_path_factory.mktemp("parts")
    stats = _stats(1.4)
    vq_cfg = tiny_vq(nb_code=16)
    out = {
        "root": root,
        "stats": str(_write_stats(root / "stats", stats)),
        "delta_stats": str(_write_stats(root / "delta_stats", _stats(0.02))),
        "vq": _component(root / "vq", "vq", vq_cfg, {"stats_digest": assemble.stats_digest(stats)}),
        "controller": _component(root / "controller", "controller", ControllerConfig(
            caption_dim=FEATURE, hidden_dim=24, caption_embed_dim=8, state_embed_dim=8, next_embed_dim=12,
            memory_dim=8, memory_out_dim=8, head_hidden_dim=16, max_frames=64), {"caption_features": {"kind": "clip"}}),
        "clip": _component(root / "clip", "clip", CLIP_CFG),
    }
    out["gpt"] = _component(root / "gpt", "gpt", tiny_gpt(num_vq=16, clip_dim=FEATURE), {
        "vq_digest": assemble.component_digest(out["vq"]), "caption_features": {"kind": "clip"}})
    return out


def _args(parts, out, **overrides):
    names = {"vq": parts["vq"], "gpt": parts["gpt"], "controller": parts["controller"], "stats": parts["stats"],
             **overrides}
    argv = ["bundle", "--out", str(out)]
    for name, value in names.items():
        if value is not None:
            argv += [f"--{name}", value]
    return argv


@pytest.mark.slow
def test_a_bundle_without_clip_loads_and_says_the_engine_needs_text(parts, tmp_path, capsys):
    assert cli.main(_args(parts, tmp_path / "b")) == 0
    printed = capsys.readouterr().out
    assert "Engine needs a text component" in printed and "root mode: absolute" in printed
    loaded = bundle.load_bundle(tmp_path / "b")
    assert sorted(loaded.components) == ["controller", "gpt", "vq"]
    assert loaded.layout == {"root_mode": "absolute", "face_sign": -1.0, "fps": 30.0}
    for name, array in _stats(1.4).items():
        np.testing.assert_array_equal(loaded.stats[name], array)
    source = components.load(parts["gpt"])
    for want, got in zip(jax.tree_util.tree_leaves(source.variables), jax.tree_util.tree_leaves(loaded.variables("gpt"))):
        np.testing.assert_array_equal(got, want)
    assert loaded.components["gpt"].meta["vq_digest"] == assemble.component_digest(parts["vq"])
    assert loaded.sources["vq"]["file"] == "vq/component.json"


@pytest.mark.slow
def test_a_bundle_with_clip_and_delta_stats(parts, tmp_path, capsys):
    vq_for_delta = _component(tmp_path / "vq", "vq", tiny_vq(nb_code=16),
                              {"stats_digest": assemble.stats_digest(_stats(0.02))})
    gpt = _component(tmp_path / "gpt", "gpt", tiny_gpt(num_vq=16, clip_dim=FEATURE),
                     {"vq_digest": assemble.component_digest(vq_for_delta)})
    argv = _args(parts, tmp_path / "b", vq=vq_for_delta, gpt=gpt, stats=parts["delta_stats"], clip=parts["clip"])
    assert cli.main(argv) == 0
    assert "Engine needs" not in capsys.readouterr().out
    loaded = bundle.load_bundle(tmp_path / "b")
    assert sorted(loaded.components) == ["clip", "controller", "gpt", "vq"]
    assert loaded.layout["root_mode"] == "delta"


@pytest.mark.slow
def test_an_existing_bundle_is_replaced_only_with_force(parts, tmp_path, capsys):
    assert cli.main(_args(parts, tmp_path / "b")) == 0
    assert cli.main(_args(parts, tmp_path / "b")) == 1
    assert "already exists" in capsys.readouterr().err
    assert cli.main(_args(parts, tmp_path / "b") + ["--force"]) == 0


def _error(parts, tmp_path, capsys, **overrides):
    assert cli.main(_args(parts, tmp_path / "b", **overrides)) == 1
    assert not (tmp_path / "b").exists()
    return capsys.readouterr().err


@pytest.mark.slow
def test_components_of_the_wrong_kind_are_named(parts, tmp_path, capsys):
    assert "holds a 'gpt' component, expected 'vq'" in _error(parts, tmp_path, capsys, vq=parts["gpt"])


@pytest.mark.slow
def test_code_counts_widths_and_feature_sizes_must_agree(parts, tmp_path, capsys):
    gpt = _component(tmp_path / "gpt8", "gpt", tiny_gpt(num_vq=8, clip_dim=FEATURE))
    assert "vq.nb_code 16 must equal gpt.num_vq 8" in _error(parts, tmp_path, capsys, gpt=gpt)
    gpt = _component(tmp_path / "gpt24", "gpt", tiny_gpt(num_vq=16, clip_dim=24))
    assert f"gpt.clip_dim 24 must equal controller.caption_dim {FEATURE}" in _error(parts, tmp_path, capsys, gpt=gpt)
    assert f"gpt.clip_dim 24 must equal clip.embed_dim {FEATURE}" in _error(parts, tmp_path, capsys, gpt=gpt,
                                                                         clip=parts["clip"])
    vq = _component(tmp_path / "vq300", "vq", tiny_vq(nb_code=16, input_width=300))
    assert "vq.input_width 300 must be the 310 ActiveDims" in _error(parts, tmp_path, capsys, vq=vq, gpt=_component(
        tmp_path / "gpt-any", "gpt", tiny_gpt(num_vq=16, clip_dim=FEATURE)))


@pytest.mark.slow
def test_a_vq_needs_the_stats_it_was_trained_with_and_a_gpt_its_vq(parts, tmp_path, capsys):
    err = _error(parts, tmp_path, capsys, stats=parts["delta_stats"])
    assert "are not the stats the VQ" in err
    other_vq = _component(tmp_path / "vq2", "vq", tiny_vq(nb_code=16), {"stats_digest": assemble.stats_digest(
        _stats(1.4))}, seed=3)
    assert "trained on the tokens of another VQ" in _error(parts, tmp_path, capsys, vq=other_vq)


@pytest.mark.slow
def test_missing_stats_files_and_an_fps_other_than_the_datasets(parts, tmp_path, capsys):
    partial = _write_stats(tmp_path / "partial", {k: v for k, v in _stats(1.4).items() if k != "ConstFill"})
    assert "lacks ['ConstFill.npy']" in _error(parts, tmp_path, capsys, stats=str(partial))
    dataset = tmp_path / "ds"
    stats_dir = _write_stats(dataset / "bones_stats", _stats(1.4))
    (dataset / "index.json").write_text(json.dumps({"fps": 20.0}))
    assert "at 20.0 fps, the controller at 30.0 fps" in _error(parts, tmp_path, capsys, stats=str(stats_dir))


@pytest.mark.slow
def test_a_gpt_trained_on_seeded_features_gets_a_note_beside_a_clip_tower(parts, tmp_path, capsys):
    gpt = _component(tmp_path / "gpt", "gpt", tiny_gpt(num_vq=16, clip_dim=FEATURE),
                     {"caption_features": {"kind": "seeded", "captions": ["a"]}})
    assert cli.main(_args(parts, tmp_path / "b", gpt=gpt, clip=parts["clip"])) == 0
    assert "trained on seeded caption features" in capsys.readouterr().out


def test_stats_digest_sees_values_dtypes_and_shapes():
    stats = _stats(1.4)
    assert assemble.stats_digest(stats) == assemble.stats_digest({k: v.copy() for k, v in stats.items()})
    changed = dict(stats, Std=stats["Std"].copy())
    changed["Std"][5] += 1e-6
    assert assemble.stats_digest(changed) != assemble.stats_digest(stats)
    assert assemble.stats_digest(dict(stats, Mean=stats["Mean"].astype(np.float64))) != assemble.stats_digest(stats)


TABLE_CAPTIONS = ("A person is casually walking forward slowly", "A person is doing a hip hop dance while moving around")


@pytest.fixture(scope="module")
def table_parts(tmp_path_factory):
    """Initialised tiny VQ, GPT (trained on seeded features of TABLE_CAPTIONS) and a seeded controller, as
    component directories, with a text table of those captions and the synthetic stats."""
    root = tmp_path_factory.mktemp("table-parts")
    parts = synthetic.synthetic_parts("tiny")
    metas = {"gpt": {"caption_features": {"kind": "seeded", "captions": list(TABLE_CAPTIONS)}},
             "controller": {"caption_features": {"kind": "seeded"}}}
    out = {"stats": str(_write_stats(root / "stats", synthetic.synthetic_stats()))}
    for name in ("vq", "gpt", "controller"):
        variables, cfg, _ = parts[name]
        out[name] = str(components.save(root / name, name, variables, cfg, metas.get(name, {})).path)
    table = text_table.TextTableConfig(captions=TABLE_CAPTIONS, width=parts["gpt"][1].clip_dim)
    out["text"] = str(components.save(root / "text", "text", text_table.init(None, table), table, {}).path)
    return out


@pytest.mark.slow
def test_a_bundle_with_a_text_table_and_no_clip_generates(table_parts, tmp_path, capsys):
    assert cli.main(_args(table_parts, tmp_path / "b", text=table_parts["text"])) == 0
    printed = capsys.readouterr().out
    assert "Engine needs" not in printed and "not among the GPT's training captions" not in printed
    engine = Engine.load(tmp_path / "b")
    assert sorted(engine.bundle.components) == ["controller", "gpt", "text", "vq"] and engine.text_kind == "text"
    clip = engine.generate(["someone walks slowly"], [constraints.parse_waypoints("0,0,0;63,1,1")], 64,
                           jax.random.key(0))[0]
    assert clip.features.shape == (64, 369) and np.all(np.isfinite(clip.features))
    assert TABLE_CAPTIONS[0] in clip.notes[0]


@pytest.mark.slow
def test_a_text_table_must_fit_the_gpt(table_parts, parts, tmp_path, capsys):
    clip_gpt = _component(tmp_path / "clip-gpt", "gpt", components.load(table_parts["gpt"]).config,
                          {"caption_features": {"kind": "clip"}})
    err = _error(table_parts, tmp_path, capsys, gpt=clip_gpt, text=table_parts["text"])
    assert "trained on CLIP caption features" in err and "--clip DIR instead" in err
    narrow = text_table.TextTableConfig(captions=TABLE_CAPTIONS, width=7)
    components.save(tmp_path / "narrow", "text", text_table.init(None, narrow), narrow, {})
    assert "gpt.clip_dim 32 must equal text.width 7" in _error(table_parts, tmp_path, capsys,
                                                               text=str(tmp_path / "narrow"))
    more = text_table.TextTableConfig(captions=TABLE_CAPTIONS + ("A person jogs",), width=32)
    components.save(tmp_path / "more", "text", text_table.init(None, more), more, {})
    assert cli.main(_args(table_parts, tmp_path / "b", text=str(tmp_path / "more"))) == 0
    assert "1 of the text table's captions are not among the GPT's training captions" in capsys.readouterr().out


@pytest.mark.slow
def test_clip_and_text_together_are_refused(table_parts, parts, tmp_path, capsys):
    with pytest.raises(SystemExit):
        cli.main(_args(table_parts, tmp_path / "b", text=table_parts["text"], clip=parts["clip"]))
    assert "not allowed with argument" in capsys.readouterr().err
    with pytest.raises(ValueError, match="one text encoder; give --clip DIR or --text DIR, not both"):
        assemble.assemble_bundle(tmp_path / "b", vq=table_parts["vq"], gpt=table_parts["gpt"],
                                 controller=table_parts["controller"], stats=table_parts["stats"],
                                 clip=parts["clip"], text=table_parts["text"])
