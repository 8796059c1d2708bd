"""Fault injection: damaged bundles and the checkpoint files people actually have. Every case ends in a clear
one-paragraph error or a correct result; never a traceback, never a silently different output."""

import argparse
import json
import os
import pathlib
import shutil

import numpy as np
import pytest
import torch

from convert import gpt as convert_gpt
from convert import torch_io
from t2mjax.persistence import bundle, components
from t2mjax import cli
from t2mjax.runtime.engine import Engine
from t2mjax.testing.synthetic import build_synthetic_bundle
from tests import synthetic_assets


def one_paragraph(message):
    return message and "Traceback" not in message and len(message.strip().splitlines()) <= 6


@pytest.fixture(scope="module")
def saved(tmp_path_factory):
    directory = tmp_path_factory.mktemp("faults") / "bundle"
    build_synthetic_bundle(directory)
    return directory


def _files(directory):
    return sorted(p for p in directory.rglob("*") if p.is_file())


DAMAGES = {
    "truncated": lambda data: data[: len(data) // 2],
    "flipped": lambda data: data[: len(data) // 2] + bytes(b ^ 0xFF for b in data[len(data) // 2:][:64])
    + data[len(data) // 2 + 64:],
    "emptied": lambda data: b"",
}


def _expect_clear_error(directory, what):
    with pytest.raises((ValueError, FileNotFoundError)) as error:
        Engine.load(directory)
    assert one_paragraph(str(error.value)), (what, str(error.value))


@pytest.mark.slow
def test_every_damaged_or_deleted_file_is_a_clear_error(saved):
    files = _files(saved)
    assert len(files) > 20
    for path in files:
        original = path.read_bytes()
        try:
            for name, damage in DAMAGES.items():
                damaged = damage(original)
                if damaged == original:
                    continue
                path.write_bytes(damaged)
                _expect_clear_error(saved, f"{name} {path.relative_to(saved)}")
            path.unlink()
            _expect_clear_error(saved, f"deleted {path.relative_to(saved)}")
        finally:
            path.write_bytes(original)
    assert Engine.load(saved).compile_count == 0  # restored: loads again


def _edited(value):
    if isinstance(value, bool):
        return not value
    if isinstance(value, int):
        return value * 10 + 1
    if isinstance(value, float):
        return value * 1e10
    return value + "x" if isinstance(value, str) else None


@pytest.mark.slow
def test_every_config_field_edit_is_found(saved):
    present = [name for name in bundle.COMPONENTS if (saved / name).is_dir()]  # "text" is optional
    assert {"clip", "vq", "gpt", "controller"} <= set(present)
    for name in present:
        path = saved / name / components.DESCRIPTION
        original = path.read_text()
        try:
            for field, value in json.loads(original)["config"].items():
                description = json.loads(original)
                description["config"][field] = _edited(value)
                path.write_text(json.dumps(description))
                _expect_clear_error(saved, f"{name}.config.{field}")
        finally:
            path.write_text(original)


@pytest.mark.parametrize("component,field,value,message", [
    ("controller", "max_frames", 5000, r"max_frames: at most 600"),
    ("clip", "layer_norm_eps", 1e5, r"layer_norm_eps: must be a float in \(0, 0.01\)"),
    ("gpt", "n_head", 3, r"embed_dim: 32 is not divisible by n_head = 3"),
])
@pytest.mark.slow
def test_the_loader_applies_the_converter_rules_even_without_checksums(saved, tmp_path, component, field, value,
                                                                       message):
    directory = tmp_path / "edited"
    shutil.copytree(saved, directory)
    path = directory / component / components.DESCRIPTION
    description = json.loads(path.read_text())
    description["config"][field] = value
    path.write_text(json.dumps(description))
    with pytest.raises(ValueError, match=message):
        Engine.load(directory, verify=False)


@pytest.mark.slow
def test_std_zero_is_refused_even_without_checksums(saved, tmp_path):
    directory = tmp_path / "std"
    shutil.copytree(saved, directory)
    std = np.load(directory / "Std.npy")
    std[3] = 0.0
    np.save(directory / "Std.npy", std)
    with pytest.raises(ValueError, match="Std must be > 0 on every active dim"):
        Engine.load(directory, verify=False)


# ---------------------------------------------------------------------- checkpoint files from the wild


class NotHarmless:
    """A class a checkpoint might pickle; loading it would import (and could run) arbitrary code."""

    def __init__(self, value):
        self.value = value


@pytest.fixture(scope="module")
def assets(tmp_path_factory):
    return synthetic_assets.build_synthetic_assets(tmp_path_factory.mktemp("wild"), "tiny", seed=0)


def _gpt_state(assets):
    return torch.load(pathlib.Path(assets["assets"]) / synthetic_assets.GPT_FILE, weights_only=True)["trans"]


@pytest.mark.slow
def test_a_training_script_checkpoint_with_its_arguments_converts(assets, tmp_path):
    path = tmp_path / "net_last.pth"
    torch.save({"trans": _gpt_state(assets), "args": argparse.Namespace(lr=1e-4, dataname="t2m"),
                "nb_iter": np.int64(100000), "loss": np.float32(1.25), "best": np.array([1.0, 2.0]),
                "optimizer": {"state": {}, "param_groups": [{"lr": 1e-4}]}}, path)
    assert convert_gpt.main([str(path), str(tmp_path / "gpt")]) == 0
    plain = tmp_path / "plain.pth"
    torch.save({"trans": _gpt_state(assets)}, plain)
    convert_gpt.main([str(plain), str(tmp_path / "plain")])
    assert components.load(tmp_path / "gpt").config == components.load(tmp_path / "plain").config


@pytest.mark.slow
def test_an_unknown_pickled_global_is_named_and_can_be_trusted(assets, tmp_path, capsys):
    path = tmp_path / "odd.pth"
    torch.save({"trans": _gpt_state(assets), "extra": NotHarmless(3)}, path)
    assert convert_gpt.main([str(path), str(tmp_path / "a")]) == 1
    err = capsys.readouterr().err
    assert f"{path}: the checkpoint pickles tests.test_fault_injection.NotHarmless" in err
    assert torch_io.TRUST_FLAG in err and one_paragraph(err)
    assert convert_gpt.main([str(path), str(tmp_path / "a"), torch_io.TRUST_FLAG]) == 0


@pytest.mark.parametrize("damage,message", [
    (lambda data: data[:300], "not a readable PyTorch checkpoint: truncated, damaged or not written by torch.save"),
    (lambda data: np.random.default_rng(0).bytes(2000), "not a readable PyTorch checkpoint"),
    (lambda data: b"", "not a readable PyTorch checkpoint"),
])
def test_damaged_checkpoints_name_the_file(assets, tmp_path, capsys, damage, message):
    path = tmp_path / "net_last.pth"
    path.write_bytes(damage((pathlib.Path(assets["assets"]) / synthetic_assets.GPT_FILE).read_bytes()))
    assert convert_gpt.main([str(path), str(tmp_path / "out")]) == 1
    err = capsys.readouterr().err
    assert f"{path}: {message}" in err and one_paragraph(err), err
    assert not (tmp_path / "out").exists()


def _convert(assets, tmp_path, capsys):
    code = cli.main(["convert", "--assets", str(assets), "--clip", str(tmp_path / "clip-text"), "--out",
                     str(tmp_path / "bundle"), "--no-md5-check"])
    return code, capsys.readouterr().err


@pytest.mark.parametrize("file_name,change,message", [
    (synthetic_assets.VQ_FILE, lambda obj: obj[:200], "not a readable PyTorch checkpoint"),
    (synthetic_assets.GPT_FILE, lambda obj: {"model": obj["trans"]}, "entry 'model' is not a tensor"),
    (synthetic_assets.VQ_FILE, lambda obj: {"net": obj["net"], "args": argparse.Namespace(a=1), "epoch": np.int64(3)},
     None),
    (synthetic_assets.CONTROLLER_FILE, lambda obj: {k.replace("gru.", "rnn."): v for k, v in obj.items()},
     "missing keys"),
    (synthetic_assets.GPT_FILE, lambda obj: {"trans": {k.replace("ln_f", "norm"): v for k, v in obj["trans"].items()}},
     "unexpected keys"),
])
@pytest.mark.slow
def test_the_published_layouts_damaged(assets, tmp_path, capsys, file_name, change, message):
    copy = tmp_path / "assets"
    shutil.copytree(assets["assets"], copy)
    shutil.copytree(assets["clip"], tmp_path / "clip-text")
    path = copy / file_name
    if message == "not a readable PyTorch checkpoint":
        path.write_bytes(change(path.read_bytes()))
    else:
        torch.save(change(torch.load(path, weights_only=True)), path)
    code, err = _convert(copy, tmp_path, capsys)
    if message is None:
        assert code == 0 and Engine.load(tmp_path / "bundle").configs["vq"] is not None
        return
    assert code == 1 and err.startswith("t2mjax convert: error: ") and message in err, err
    assert "Traceback" not in err and not (tmp_path / "bundle").exists()


@pytest.mark.slow
def test_a_tree_without_its_metadata_says_so(saved, tmp_path):
    directory = tmp_path / "component"
    shutil.copytree(saved / "gpt", directory)
    os.remove(directory / components.TREE / "_METADATA")
    with pytest.raises(ValueError, match="missing \\['_METADATA'\\]"):
        components.load(directory)
    with pytest.raises(ValueError, match="has no readable metadata \\(its _METADATA file is missing or damaged\\)"):
        components.load(directory, verify=False)


@pytest.mark.slow
def test_an_unknown_component_version_or_kind(saved, tmp_path):
    directory = tmp_path / "component"
    shutil.copytree(saved / "vq", directory)
    path = directory / components.DESCRIPTION
    description = json.loads(path.read_text())
    for change, message in ((dict(version=2), "version 2; this t2mjax reads version 1"),
                            (dict(kind="decoder"), "kind: 'decoder' is not a component kind"),
                            (dict(format="other"), "not a t2mjax component description")):
        path.write_text(json.dumps({**description, **change}))
        with pytest.raises(ValueError, match=message):
            components.load(directory)
