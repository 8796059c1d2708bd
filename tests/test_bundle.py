"""Bundle save/load with the tiny synthetic components: round trip, checksums, and every bad input naming its field."""

import json
import os
import shutil
import subprocess
import sys

import jax
import numpy as np
import pytest

from t2mjax.persistence import bundle, components
from t2mjax.testing.synthetic import synthetic_parts

LAYOUT = {"root_mode": "absolute", "face_sign": -1.0, "fps": 30.0}
SOURCES = {"vq": {"file": "vqvae.pth", "md5": "85a2adf008fc6c6b49af011cfc8316bc"}}


def fake_stats(mean_size=369):
    rng = np.random.default_rng(1)
    active = np.sort(rng.permutation(369)[:310]).astype(np.int64)
    return {"Mean": rng.normal(size=mean_size).astype(np.float32),
            "Std": rng.uniform(0.1, 2.0, size=mean_size).astype(np.float32),
            "ActiveDims": active, "ConstFill": rng.normal(size=59).astype(np.float32)}


@pytest.fixture(scope="module")
def parts():
    return synthetic_parts("tiny", seed=0)


@pytest.fixture(scope="module")
def saved(tmp_path_factory, parts):
    directory = tmp_path_factory.mktemp("bundles") / "model"
    bundle.save_bundle(directory, parts, fake_stats(), LAYOUT, SOURCES)
    return directory


@pytest.mark.slow
def test_round_trip(saved, parts):
    loaded = bundle.load_bundle(saved)
    for name, (variables, cfg, meta) in parts.items():
        jax.tree_util.tree_map(lambda a, b: np.testing.assert_array_equal(np.asarray(a), b),
                               loaded.variables(name), variables)
        assert loaded.config(name) == cfg and loaded.components[name].meta == meta
    for name, array in fake_stats().items():
        np.testing.assert_array_equal(loaded.stats[name], array)
        assert loaded.stats[name].dtype == array.dtype
    assert loaded.layout == LAYOUT and loaded.sources == SOURCES
    assert loaded.manifest["schema_version"] == bundle.SCHEMA_VERSION
    assert sorted(os.listdir(saved)) == sorted(["manifest.json", "clip", "vq", "gpt", "controller", "Mean.npy",
                                                "Std.npy", "ActiveDims.npy", "ConstFill.npy"])
    assert not [n for n in os.listdir(saved.parent) if n.startswith(".staging-")]
    # Every component directory is the one component format, loadable on its own.
    assert components.load(saved / "gpt").config == parts["gpt"][1]


@pytest.mark.slow
def test_310_stats_and_never_overwrite_without_force(tmp_path, parts):
    directory = tmp_path / "b"
    small = {"vq": parts["vq"]}
    bundle.save_bundle(directory, small, fake_stats(310), LAYOUT, {})
    with pytest.raises(FileExistsError, match="already exists .*force"):
        bundle.save_bundle(directory, small, fake_stats(310), LAYOUT, {})
    loaded = bundle.save_bundle(directory, small, fake_stats(310), dict(LAYOUT, root_mode="delta"), {}, force=True)
    assert loaded.layout["root_mode"] == "delta" and loaded.stats["Mean"].shape == (310,)
    assert sorted(os.listdir(tmp_path)) == ["b"]


def copy_of(saved, tmp_path):
    target = tmp_path / "copy"
    shutil.copytree(saved, target)
    return target


def edit_json(path, change):
    data = json.loads(path.read_text())
    change(data)
    path.write_text(json.dumps(data))


@pytest.mark.slow
def test_missing_manifest_and_directory(saved, tmp_path):
    directory = copy_of(saved, tmp_path)
    os.remove(directory / "manifest.json")
    with pytest.raises(FileNotFoundError, match="manifest.json: missing"):
        bundle.load_bundle(directory)
    with pytest.raises(FileNotFoundError, match="bundle: no directory"):
        bundle.load_bundle(tmp_path / "nowhere")


@pytest.mark.parametrize("change,message", [
    (lambda m: m.update(schema_version=3), r"schema_version is 3, this t2mjax reads version 2"),
    (lambda m: m.update(schema_version=1), r"schema version 1 .* Rebuild it from its sources: `t2mjax convert"),
    (lambda m: m.pop("layout"), r"missing field 'layout'"),
    (lambda m: m["layout"].update(root_mode="local"), r"layout: root_mode must be one of"),
    (lambda m: m["layout"].update(face_sign=0.5), r"layout: face_sign must be -1.0 or 1.0"),
    (lambda m: m["layout"].update(fps=0), r"layout: fps must be a finite number > 0"),
    (lambda m: m["layout"].update(fps=25.0), r"controller.fps 30.0 must equal the layout's fps 25.0"),
    (lambda m: m["layout"].update(smoothing=1), r"layout: .*unexpected \['smoothing'\]"),
    (lambda m: m["sources"]["vq"].update(md5="xyz"), r"sources.vq.md5: must be 32 lowercase hex"),
    (lambda m: m["components"].update(ctrl=m["components"]["vq"]), r"components.ctrl: unknown component"),
    (lambda m: m["components"]["gpt"].update(dir="../vq"), r"components.gpt must be \{'dir': 'gpt'"),
])
@pytest.mark.slow
def test_bad_manifest_names_the_field(saved, tmp_path, change, message):
    directory = copy_of(saved, tmp_path)
    edit_json(directory / "manifest.json", change)
    with pytest.raises(ValueError, match=message):
        bundle.load_bundle(directory)


@pytest.mark.slow
def test_missing_and_changed_stats_files(saved, tmp_path):
    directory = copy_of(saved, tmp_path)
    os.remove(directory / "ConstFill.npy")
    with pytest.raises(FileNotFoundError, match="stats: ConstFill.npy missing"):
        bundle.load_bundle(directory)
    np.save(directory / "ConstFill.npy", np.zeros(59, np.float32))
    with pytest.raises(ValueError, match=r"stats.ConstFill: ConstFill.npy has sha256 .* \(the file was damaged or edited"):
        bundle.load_bundle(directory)


@pytest.mark.slow
def test_flipped_bytes_in_a_weight_file_are_found(saved, tmp_path):
    directory = copy_of(saved, tmp_path)
    files = sorted(p for p in (directory / "gpt" / "params").rglob("*") if p.is_file() and p.stat().st_size > 256)
    target = max(files, key=lambda p: p.stat().st_size)
    data = bytearray(target.read_bytes())
    data[len(data) // 2:len(data) // 2 + 64] = bytes(b ^ 0xFF for b in data[len(data) // 2:len(data) // 2 + 64])
    target.write_bytes(bytes(data))
    with pytest.raises(ValueError, match=r"gpt.*files differ from the checksums .*changed \["):
        bundle.load_bundle(directory)


@pytest.mark.slow
def test_an_edited_config_is_found_and_verify_false_skips_the_checksums(saved, tmp_path):
    directory = copy_of(saved, tmp_path)
    edit_json(directory / "clip" / "component.json", lambda d: d["config"].update(matmul_precision="default"))
    with pytest.raises(ValueError, match=r"components.clip: component.json has sha256 .* \(the file was damaged or edited"):
        bundle.load_bundle(directory)
    assert bundle.load_bundle(directory, verify=False).config("clip").matmul_precision == "default"


def bad_stats(name, value):
    stats = fake_stats()
    stats[name] = value
    return stats


@pytest.mark.parametrize("stats,message", [
    (bad_stats("Mean", np.zeros(300, np.float32)), r"stats: Mean must have shape \(369,\) or \(310,\)"),
    (bad_stats("Std", np.ones(310, np.float32)), r"stats: Std shape \(310,\) must equal Mean shape \(369,\)"),
    (bad_stats("Std", -np.ones(369, np.float32)), r"stats: Std must be > 0 on every active dim"),
    (bad_stats("Std", np.zeros(369, np.float32)), r"stats: Std must be > 0 on every active dim"),
    (bad_stats("Mean", np.full(369, np.nan, np.float32)), r"stats: Mean has non-finite values"),
    (bad_stats("ActiveDims", np.arange(309)), r"stats: ActiveDims must have shape \(310,\)"),
    (bad_stats("ActiveDims", np.arange(310) * 0 + np.arange(310) % 300), r"310 unique indices, got 300"),
    (bad_stats("ActiveDims", np.arange(310) + 60), r"stats: ActiveDims must lie in \[0, 369\)"),
    (bad_stats("ActiveDims", np.arange(310).astype(np.float32)), r"stats: ActiveDims must be integer"),
    (bad_stats("ConstFill", np.zeros(60, np.float32)), r"stats: ConstFill must have shape \(59,\)"),
    ({k: v for k, v in fake_stats().items() if k != "Std"}, r"stats: expected exactly .* missing \['Std'\]"),
])
@pytest.mark.slow
def test_bad_stats_name_the_field(tmp_path, parts, stats, message):
    with pytest.raises(ValueError, match=message):
        bundle.save_bundle(tmp_path / "b", {"vq": parts["vq"]}, stats, LAYOUT, {})
    assert not (tmp_path / "b").exists()


@pytest.mark.slow
def test_std_zero_on_an_inactive_dim_is_allowed(tmp_path, parts):
    stats = fake_stats()
    inactive = np.setdiff1d(np.arange(369), stats["ActiveDims"])
    stats["Std"][inactive[0]] = 0.0  # a constant dim the VQ-VAE does not model
    bundle.save_bundle(tmp_path / "b", {"vq": parts["vq"]}, stats, LAYOUT, {})


@pytest.mark.slow
def test_tree_that_does_not_match_its_config(saved, tmp_path):
    directory = copy_of(saved, tmp_path)
    edit_json(directory / "controller" / "component.json", lambda d: d["config"].update(hidden_dim=25))
    with pytest.raises(ValueError, match=r"controller component .*does not match its config\nshape/dtype: "):
        bundle.load_bundle(directory, verify=False)


@pytest.mark.slow
def test_inconsistent_components(tmp_path, parts):
    gpt_variables, gpt_cfg, meta = parts["gpt"]
    other = dict(parts)
    other["vq"] = parts["vq"][:1] + (parts["vq"][1].__class__(**{**parts["vq"][1].to_dict(), "nb_code": 16}),) + \
        parts["vq"][2:]
    with pytest.raises(ValueError, match=r"components: vq.nb_code 16 must equal gpt.num_vq 32"):
        bundle.save_bundle(tmp_path / "b", other, fake_stats(), LAYOUT, {})


@pytest.mark.slow
def test_bad_save_arguments(tmp_path, parts):
    with pytest.raises(ValueError, match=r"components: unknown names \['body'\]"):
        bundle.save_bundle(tmp_path / "b", {"body": parts["vq"]}, fake_stats(), LAYOUT, {})
    with pytest.raises(ValueError, match=r"sources.vq: must be a dict with exactly the keys"):
        bundle.save_bundle(tmp_path / "b", {"vq": parts["vq"]}, fake_stats(), LAYOUT, {"vq": {"file": "vqvae.pth"}})
    assert not (tmp_path / "b").exists()


@pytest.mark.slow  # a subprocess
def test_loading_never_needs_torch_or_transformers(saved):
    code = ("import sys; sys.modules['torch'] = None; sys.modules['transformers'] = None\n"
            "from t2mjax.runtime.engine import Engine\n"
            f"engine = Engine.load({str(saved)!r})\n"
            "loaded = [m for m, v in sys.modules.items() if v is not None]\n"
            "assert not [m for m in loaded if m.split('.')[0] in ('torch', 'transformers', 'tests', 'bench')], loaded\n"
            "print(sorted(engine.bundle.components))\n")
    # Run outside the checkout, so that tests/ and bench/ are not even importable.
    result = subprocess.run([sys.executable, "-c", code], cwd=saved.parent, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip().splitlines()[-1] == str(sorted(set(bundle.COMPONENTS) - {"text", "minilm"}))


@pytest.mark.slow  # a subprocess
def test_the_demo_synthetic_bundle_is_built_and_runs_without_torch(tmp_path):
    code = ("import sys; sys.modules['torch'] = None; sys.modules['transformers'] = None\n"
            "import jax\n"
            "from t2mjax.geometry import constraints\n"
            "from t2mjax.demo import synthetic\n"
            "from t2mjax.runtime.engine import Engine\n"
            f"path = synthetic.synthetic_bundle({str(tmp_path)!r}, log=lambda message: None)\n"
            "clip = Engine.load(str(path)).generate(['a person walks'], [constraints.parse_waypoints('0,0,0;63,1,2')],\n"
            "                                       64, jax.random.key(0))[0]\n"
            "print(clip.features.shape)\n")
    result = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stderr[-3000:]
    assert result.stdout.strip().splitlines()[-1] == "(64, 369)"
