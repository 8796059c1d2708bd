"""`pytest --every-module-called`: fail the run when a library module of t2mjax/ had none of its functions called.

The check behind the fast tier's promise (`pytest -m "not slow" --every-module-called`): each module's unit tests
are in it. Importing a module does not count, a call of one of its functions (or methods) does. Modules that
define no function (constants only) have nothing to call and are not required. Off by default: the profile hook
slows the tracing in jax.
"""

import ast
import pathlib
import sys
import threading

import pytest

LIBRARY = pathlib.Path(__file__).resolve().parents[1] / "t2mjax"


def library_modules_with_functions():
    """{path: dotted name} of every t2mjax/ module that defines at least one function."""
    modules = {}
    for path in sorted(LIBRARY.rglob("*.py")):
        tree = ast.parse(path.read_text(), filename=str(path))
        if any(isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)) for node in ast.walk(tree)):
            parts = path.relative_to(LIBRARY.parent).with_suffix("").parts
            modules[str(path)] = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
    return modules


class CalledModules:
    """A profile hook that records the files of t2mjax/ whose functions were called (not their module bodies)."""

    def __init__(self):
        self.prefix = str(LIBRARY) + "/"
        self.called = set()

    def __call__(self, frame, event, arg):
        if event == "call":
            code = frame.f_code
            if code.co_filename.startswith(self.prefix) and code.co_name != "<module>":
                self.called.add(code.co_filename)


_HOOK = pytest.StashKey[CalledModules]()


def pytest_addoption(parser):
    parser.addoption("--every-module-called", action="store_true",
                     help="fail unless a function of every t2mjax/ module was called during the run")


def pytest_configure(config):
    if config.getoption("--every-module-called"):
        if config.getoption("numprocesses", None):
            raise pytest.UsageError("--every-module-called: run it without -n (each pytest-xdist worker sees only "
                                    "its share of the tests, so no one process could tell)")
        hook = CalledModules()
        config.stash[_HOOK] = hook
        sys.setprofile(hook)
        threading.setprofile(hook)


def pytest_sessionfinish(session, exitstatus):
    hook = session.config.stash.get(_HOOK, None)
    if hook is None:
        return
    sys.setprofile(None)
    threading.setprofile(None)
    never = sorted(name for path, name in library_modules_with_functions().items() if path not in hook.called)
    reporter = session.config.pluginmanager.get_plugin("terminalreporter")
    reporter.ensure_newline()
    if never:
        reporter.write_line(f"--every-module-called: no function of these {len(never)} modules ran: "
                            + ", ".join(never), red=True)
        session.exitstatus = pytest.ExitCode.TESTS_FAILED
    else:
        reporter.write_line(f"--every-module-called: a function of each of the "
                            f"{len(library_modules_with_functions())} library modules ran", green=True)
