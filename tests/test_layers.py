"""The architecture of t2mjax/ (scripts/architecture.py, docs/ARCHITECTURE.md): every module in a layer, no import
from a lower layer to a higher one, no import cycle, nothing of train/convert/bench/tests/torch/transformers; and
the checker itself, run on crafted package trees, finds each kind of breach. Pure AST: nothing is imported."""

import importlib.util
import pathlib
import textwrap

import pytest

REPO = pathlib.Path(__file__).resolve().parents[1]


def _load_architecture():
    spec = importlib.util.spec_from_file_location("architecture", REPO / "scripts" / "architecture.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


architecture = _load_architecture()

TOY_LAYERS = (
    ("low", ("toy.low",), "the bottom"),
    ("high", ("toy.high", "toy.entry"), "the top"),
)


def write_tree(root, files):
    for name, source in files.items():
        path = root / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(textwrap.dedent(source))
    return root


@pytest.fixture
def clean_toy(tmp_path):
    return write_tree(tmp_path, {
        "toy/__init__.py": '"""Toy."""\n',
        "toy/low/__init__.py": '"""Low."""\n',
        "toy/low/base.py": '"""Base."""\nimport numpy\n',
        "toy/high/__init__.py": '"""High."""\n',
        "toy/high/user.py": '"""User."""\nfrom toy.low import base\n',
        "toy/entry.py": '"""Entry."""\nimport importlib\nM = "toy.high.user"\n',
    })


def toy_problems(root):
    return architecture.problems(root, "toy", TOY_LAYERS + (("top", ("toy",), "the face"),))


@pytest.mark.slow
def test_the_t2mjax_tree_keeps_its_architecture():
    assert architecture.problems() == []


def test_every_module_is_in_a_layer_and_the_design_card_paths_stay():
    modules, _ = architecture.import_graph(REPO)
    assert architecture.unplaced(modules) == []
    top_level = sorted(m for m in modules if m.count(".") == 1 and modules[m].name != "__init__.py")
    assert top_level == ["t2mjax.__main__", "t2mjax.cli", "t2mjax.controller", "t2mjax.gpt", "t2mjax.vq",
                         "t2mjax.warp"]


def test_a_clean_toy_tree_passes(clean_toy):
    assert toy_problems(clean_toy) == []


def test_an_upward_import_inside_a_function_is_found(clean_toy):
    write_tree(clean_toy, {"toy/low/base.py": '"""Base."""\ndef f():\n    from toy.high import user\n'})
    found = toy_problems(clean_toy)
    assert any("toy.low.base:3 (low) imports toy.high.user (high)" in line for line in found), found


def test_an_importlib_name_counts_as_an_import(clean_toy):
    write_tree(clean_toy, {"toy/low/base.py": '"""Base."""\nimport importlib\nimportlib.import_module("toy.entry")\n'})
    assert any("imports toy.entry (high)" in line for line in toy_problems(clean_toy))


def test_a_cycle_inside_one_layer_is_found(clean_toy):
    write_tree(clean_toy, {"toy/low/other.py": '"""Other."""\nfrom toy.low.base import X\n',
                           "toy/low/base.py": '"""Base."""\ndef f():\n    import toy.low.other\n'})
    assert "import cycle: toy.low.base -> toy.low.other" in toy_problems(clean_toy)


def test_forbidden_packages_are_found_also_as_fstring_module_names(clean_toy):
    write_tree(clean_toy, {"toy/entry.py": '"""Entry."""\ndef f(name):\n    import torch\n'
                                           '    return f"train.{name}", "convert.build_bundle"\n'})
    found = toy_problems(clean_toy)
    assert {"toy.entry:3 imports torch", "toy.entry:4 imports train.*", "toy.entry:4 imports convert.build_bundle"} \
        <= set(found), found


def test_a_module_in_no_layer_is_found(clean_toy):
    write_tree(clean_toy, {"toy/stray.py": '"""Stray."""\n'})
    assert architecture.problems(clean_toy, "toy", TOY_LAYERS) [:2] == [
        "toy: in no layer (LAYERS in scripts/architecture.py)",
        "toy.stray: in no layer (LAYERS in scripts/architecture.py)"]


def test_architecture_md_is_regenerated_from_the_folders_and_names_every_module():
    text = architecture.DOC.read_text(encoding="utf-8")
    assert text == architecture.updated_doc(), "docs/ARCHITECTURE.md is stale: run scripts/architecture.py"
    modules = architecture.module_files(REPO, "t2mjax")
    for module, path in modules.items():
        shown = path.relative_to(REPO).as_posix().removesuffix("__init__.py")
        assert f"`{shown}`" in text, module


def test_train_and_convert_are_found_through_entry_points_not_imports():
    """The loop cli -> train/convert -> t2mjax is broken by registration: pyproject.toml declares the functions,
    and the installed metadata (what t2mjax.cli reads) holds the same table."""
    import tomllib
    from importlib.metadata import entry_points

    from t2mjax import cli

    declared = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["entry-points"][cli.COMMAND_ENTRY_POINTS]
    assert set(declared) == {"convert"} | {f"train-{component}" for component in cli.TRAINABLE}
    assert all(target.split(".")[0] in ("train", "convert") for target in declared.values())
    installed = {entry.name: entry.value for entry in entry_points(group=cli.COMMAND_ENTRY_POINTS)}
    assert installed == declared, "the installed metadata is stale: rerun scripts/setup.sh (pip install -e .)"


def test_a_command_without_its_entry_point_says_what_to_do():
    from t2mjax import cli

    with pytest.raises(cli.CommandUnavailable, match=r"t2mjax train: no 'train-dancer' entry point in group "
                                                     r"'t2mjax.commands'.*reinstall t2mjax"):
        cli._registered_function("train-dancer", "train")
