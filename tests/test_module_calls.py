"""The fast tier's coverage check (tests/module_calls.py): which modules it requires, and what counts as a call."""

import importlib.util
import sys

from tests.module_calls import LIBRARY, CalledModules, library_modules_with_functions


def test_every_module_that_defines_a_function_is_required_and_only_those():
    modules = library_modules_with_functions()
    names = set(modules.values())
    assert {"t2mjax.runtime.engine", "t2mjax.runtime.pipeline", "t2mjax.demo.app", "t2mjax.data.cli"} <= names
    # The package's entry point and the constant-only modules have nothing to call.
    assert "t2mjax.__main__" not in names and "t2mjax.runtime.results" not in names
    for path, name in modules.items():
        assert path.startswith(str(LIBRARY)) and path.endswith(".py"), path
        assert importlib.util.find_spec(name).origin == path, name


def _run_as_library_file(source, hook):
    """Run source as if it were t2mjax/geometry/angles.py's code (its file name), under the hook."""
    code = compile(source, str(LIBRARY / "angles.py"), "exec")
    previous = sys.getprofile()
    sys.setprofile(hook)
    try:
        exec(code, {})
    finally:
        sys.setprofile(previous)


def test_a_call_counts_and_a_module_body_does_not():
    body_only, with_call = CalledModules(), CalledModules()
    _run_as_library_file("x = 1\ndef f():\n    return x\n", body_only)  # what importing a module runs
    _run_as_library_file("def f():\n    return 1\nf()\n", with_call)
    assert body_only.called == set()
    assert with_call.called == {str(LIBRARY / "angles.py")}
