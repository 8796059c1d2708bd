"""The public face (`import t2mjax`): a curated table of names, each imported on first use, so that importing the
package loads neither numpy nor jax; the README's Python API uses only those names."""

import importlib
import pathlib
import re
import subprocess
import sys

import pytest

import t2mjax

README = pathlib.Path(__file__).resolve().parents[1] / "README.md"


@pytest.mark.slow
def test_import_t2mjax_loads_neither_numpy_nor_jax():
    code = "import sys, t2mjax; print(sorted(m for m in ('numpy', 'jax', 'flax') if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


def test_every_public_name_is_the_object_of_its_module():
    for name, (module, attribute) in t2mjax._PUBLIC.items():
        assert getattr(t2mjax, name) is getattr(importlib.import_module(module), attribute), name
    assert set(t2mjax.__all__) == {"__version__", *t2mjax._PUBLIC}
    assert set(t2mjax.__all__) <= set(dir(t2mjax))


def test_an_unknown_name_is_an_attribute_error_naming_it():
    with pytest.raises(AttributeError, match="module 't2mjax' has no attribute 'engine_v2'"):
        t2mjax.engine_v2


def test_the_readme_python_api_uses_the_public_face():
    block = README.read_text().split("## Python API", 1)[1].split("```python", 1)[1].split("```", 1)[0]
    assert not re.findall(r"^\s*from t2mjax", block, re.M), "the README's example imports deep modules"
    used = set(re.findall(r"\bt2mjax\.(\w+)", block))
    assert used and used <= set(t2mjax.__all__), used - set(t2mjax.__all__)
