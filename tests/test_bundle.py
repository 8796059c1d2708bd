"""Bundle save/load round trip with tiny fake component trees, and every bad input naming its field."""

import dataclasses
import json
import os
import shutil
import subprocess
import sys

import jax
import numpy as np
import pytest

from t2mjax import bundle
from tests.conftest import REPO


@dataclasses.dataclass(frozen=True)
class TinyConfig:
    width: int = 4
    layers: tuple = (2, 3)

    def to_dict(self):
        return dataclasses.asdict(self)


def fake_trees(width=4):
    rng = np.random.default_rng(0)
    return {
        "clip": {"token_embedding": {"embedding": rng.normal(size=(7, width)).astype(np.float32)}},
        "vq": {"decoder": {"conv": {"kernel": rng.normal(size=(3, width, width)).astype(np.float32),
                                    "bias": np.zeros(width, np.float32)}}},
        "gpt": {"blocks_0": {"scale": np.ones(width, np.float32)}, "step": np.array(3, np.int32)},
        "controller": {"gru": {"kernel": rng.normal(size=(width, 3 * width)).astype(np.float32)}},
    }


def fake_stats(mean_size=369):
    rng = np.random.default_rng(1)
    active = np.sort(rng.permutation(369)[:310]).astype(np.int64)
    return {"Mean": rng.normal(size=mean_size).astype(np.float32),
            "Std": rng.uniform(0.1, 2.0, size=mean_size).astype(np.float32),
            "ActiveDims": active, "ConstFill": rng.normal(size=59).astype(np.float32)}


LAYOUT = {"root_mode": "absolute", "face_sign": -1.0, "fps": 30}
SOURCES = {"vq": {"file": "vqvae.pth", "md5": "85a2adf008fc6c6b49af011cfc8316bc"}}


def components(trees):
    return {"clip": (trees["clip"], TinyConfig()), "vq": (trees["vq"], {"width": 4}),
            "gpt": (trees["gpt"], TinyConfig(width=8)), "controller": (trees["controller"], {"hidden": 16})}


def shapes(trees):
    return jax.tree_util.tree_map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype), trees)


@pytest.fixture(scope="module")
def saved(tmp_path_factory):
    directory = tmp_path_factory.mktemp("bundles") / "model"
    trees = fake_trees()
    bundle.save_bundle(directory, components(trees), fake_stats(), LAYOUT, SOURCES)
    return directory, trees


def test_round_trip(saved):
    directory, trees = saved
    loaded = bundle.load_bundle(directory, shapes(trees))
    jax.tree_util.tree_map(lambda a, b: np.testing.assert_array_equal(np.asarray(a), b), loaded.params, trees)
    assert loaded.kinds == {"clip": "TinyConfig", "vq": "dict", "gpt": "TinyConfig", "controller": "dict"}
    assert loaded.configs["gpt"] == {"width": 8, "layers": [2, 3]}  # tuples come back as JSON lists
    assert loaded.configs["controller"] == {"hidden": 16}
    for name, array in fake_stats().items():
        np.testing.assert_array_equal(loaded.stats[name], array)
        assert loaded.stats[name].dtype == array.dtype
    assert loaded.layout == LAYOUT and loaded.sources == SOURCES
    assert loaded.manifest["schema_version"] == bundle.SCHEMA_VERSION
    assert not [n for n in os.listdir(directory.parent) if n.startswith(".bundle-staging-")]


def test_callable_expected_trees_gets_kind_and_config(saved):
    directory, trees = saved
    calls = []

    def expected(name, kind, config):
        calls.append((name, kind, config))
        return shapes(trees)[name]

    bundle.load_bundle(directory, expected)
    assert sorted(c[0] for c in calls) == sorted(bundle.COMPONENTS)
    assert ("vq", "dict", {"width": 4}) in calls


def test_310_stats_and_never_overwrite_without_force(tmp_path):
    directory = tmp_path / "b"
    trees = fake_trees()
    small = {"vq": components(trees)["vq"]}
    bundle.save_bundle(directory, small, fake_stats(310), LAYOUT, {})
    with pytest.raises(FileExistsError, match="already exists .*force"):
        bundle.save_bundle(directory, small, fake_stats(310), LAYOUT, {})
    layout = dict(LAYOUT, root_mode="delta")
    loaded = bundle.save_bundle(directory, small, fake_stats(310), layout, {}, force=True)
    assert loaded.layout["root_mode"] == "delta" and loaded.stats["Mean"].shape == (310,)
    assert sorted(os.listdir(tmp_path)) == ["b"]


def copy_of(saved, tmp_path):
    directory, _ = saved
    target = tmp_path / "copy"
    shutil.copytree(directory, target)
    return target


def edit_manifest(directory, change):
    path = directory / "manifest.json"
    manifest = json.loads(path.read_text())
    change(manifest)
    path.write_text(json.dumps(manifest))


def test_missing_manifest_and_directory(saved, tmp_path):
    directory = copy_of(saved, tmp_path)
    os.remove(directory / "manifest.json")
    with pytest.raises(FileNotFoundError, match="manifest.json: missing"):
        bundle.load_bundle(directory, shapes(saved[1]))
    with pytest.raises(FileNotFoundError, match="bundle: no directory"):
        bundle.load_bundle(tmp_path / "nowhere", shapes(saved[1]))


@pytest.mark.parametrize("change,message", [
    (lambda m: m.update(schema_version=2), r"schema_version is 2, this t2mjax reads version 1"),
    (lambda m: m.pop("layout"), r"missing field 'layout'"),
    (lambda m: m["layout"].update(root_mode="local"), r"layout: root_mode must be one of"),
    (lambda m: m["layout"].update(face_sign=0.5), r"layout: face_sign must be -1.0 or 1.0"),
    (lambda m: m["layout"].update(fps=0), r"layout: fps must be a finite number > 0"),
    (lambda m: m["layout"].update(smoothing=1), r"layout: .*unexpected \['smoothing'\]"),
    (lambda m: m["sources"]["vq"].update(md5="xyz"), r"sources.vq.md5: must be 32 lowercase hex"),
    (lambda m: m["components"].update(ctrl=m["components"]["vq"]), r"components.ctrl: unknown component"),
    (lambda m: m["components"]["gpt"].update(tree="../vq"), r"components.gpt.tree must be 'gpt'"),
])
def test_bad_manifest_names_the_field(saved, tmp_path, change, message):
    directory = copy_of(saved, tmp_path)
    edit_manifest(directory, change)
    with pytest.raises(ValueError, match=message):
        bundle.load_bundle(directory, shapes(saved[1]))


def test_missing_and_changed_stats_files(saved, tmp_path):
    directory = copy_of(saved, tmp_path)
    os.remove(directory / "ConstFill.npy")
    with pytest.raises(FileNotFoundError, match="stats: ConstFill.npy missing"):
        bundle.load_bundle(directory, shapes(saved[1]))
    np.save(directory / "ConstFill.npy", np.zeros(59, np.float32))
    with pytest.raises(ValueError, match="stats: ConstFill.npy md5 .* differs from the manifest"):
        bundle.load_bundle(directory, shapes(saved[1]))


def bad_stats(name, value):
    stats = fake_stats()
    stats[name] = value
    return stats


@pytest.mark.parametrize("stats,message", [
    (bad_stats("Mean", np.zeros(300, np.float32)), r"stats: Mean must have shape \(369,\) or \(310,\)"),
    (bad_stats("Std", np.ones(310, np.float32)), r"stats: Std shape \(310,\) must equal Mean shape \(369,\)"),
    (bad_stats("Std", -np.ones(369, np.float32)), r"stats: Std must be >= 0"),
    (bad_stats("Mean", np.full(369, np.nan, np.float32)), r"stats: Mean has non-finite values"),
    (bad_stats("ActiveDims", np.arange(309)), r"stats: ActiveDims must have shape \(310,\)"),
    (bad_stats("ActiveDims", np.arange(310) * 0 + np.arange(310) % 300), r"310 unique indices, got 300"),
    (bad_stats("ActiveDims", np.arange(310) + 60), r"stats: ActiveDims must lie in \[0, 369\)"),
    (bad_stats("ActiveDims", np.arange(310).astype(np.float32)), r"stats: ActiveDims must be integer"),
    (bad_stats("ConstFill", np.zeros(60, np.float32)), r"stats: ConstFill must have shape \(59,\)"),
    ({k: v for k, v in fake_stats().items() if k != "Std"}, r"stats: expected exactly .* missing \['Std'\]"),
])
def test_bad_stats_name_the_field(tmp_path, stats, message):
    trees = fake_trees()
    with pytest.raises(ValueError, match=message):
        bundle.save_bundle(tmp_path / "b", {"vq": components(trees)["vq"]}, stats, LAYOUT, {})
    assert not (tmp_path / "b").exists()


def test_inconsistent_stats_file_on_disk(saved, tmp_path):
    directory = copy_of(saved, tmp_path)
    np.save(directory / "ActiveDims.npy", np.arange(310) % 200)
    edit_manifest(directory, lambda m: m["stats"]["ActiveDims"].pop("md5"))
    with pytest.raises(ValueError, match="stats: ActiveDims must be 310 unique indices"):
        bundle.load_bundle(directory, shapes(saved[1]))


def test_tree_that_does_not_match_its_config(saved):
    directory, trees = saved
    expected = shapes(fake_trees(width=5))
    with pytest.raises(ValueError, match=r"components.clip .*does not match its config\nshape/dtype: "
                                         r"\['token_embedding'\]\['embedding'\]: got \(\(7, 4\)"):
        bundle.load_bundle(directory, expected)
    renamed = shapes(trees)
    renamed["gpt"] = {"blocks_1": renamed["gpt"]["blocks_0"], "step": renamed["gpt"]["step"]}
    with pytest.raises(ValueError, match=r"components.gpt .*\nmissing: \['blocks_1'\]"):
        bundle.load_bundle(directory, renamed)


def test_expected_components_must_match(saved):
    directory, trees = saved
    expected = shapes(trees)
    expected.pop("clip")
    with pytest.raises(ValueError, match=r"components: bundle has .* not expected \['clip'\]"):
        bundle.load_bundle(directory, expected)


def test_bad_save_arguments(tmp_path):
    trees = fake_trees()
    vq = components(trees)["vq"]
    with pytest.raises(ValueError, match=r"components: unknown names \['body'\]"):
        bundle.save_bundle(tmp_path / "b", {"body": vq}, fake_stats(), LAYOUT, {})
    with pytest.raises(ValueError, match=r"components.vq.config: not JSON-serialisable"):
        bundle.save_bundle(tmp_path / "b", {"vq": (trees["vq"], {"width": np.float32(1)})}, fake_stats(), LAYOUT, {})
    with pytest.raises(ValueError, match=r"sources.vq: must be a dict with exactly the keys"):
        bundle.save_bundle(tmp_path / "b", {"vq": vq}, fake_stats(), LAYOUT, {"vq": {"file": "vqvae.pth"}})
    assert not (tmp_path / "b").exists()


def test_loading_never_needs_torch(saved):
    directory, _ = saved
    code = ("import sys; sys.modules['torch'] = None\n"
            "from t2mjax import bundle\n"
            "from tests.test_bundle import fake_trees, shapes\n"
            f"loaded = bundle.load_bundle({str(directory)!r}, shapes(fake_trees()))\n"
            "assert 'torch' not in [m for m, v in sys.modules.items() if v is not None]\n"
            "print(sorted(loaded.params))\n")
    result = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == str(sorted(bundle.COMPONENTS))
