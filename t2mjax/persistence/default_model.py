"""Which bundle a command runs on: --bundle, else $T2MJAX_BUNDLE, else the packaged default model t2mjax-small.

The default model ships inside the package (t2mjax/weights/t2mjax-small/, package data), so an installed t2mjax
generates real motion with no argument. Its card (CARD.md beside the manifest) opens with a one-line summary in
a "> " quote, which the demo shows as its banner.
"""

import json
import os
import pathlib

BUNDLE_ENV = "T2MJAX_BUNDLE"
NAME = "t2mjax-small"
DEFAULT_DIR = pathlib.Path(__file__).resolve().parents[1] / "weights" / NAME
CARD = "CARD.md"
MANIFEST = "manifest.json"  # t2mjax.persistence.bundle.MANIFEST, named here so that resolving imports no numpy


def default_dir():
    return DEFAULT_DIR


def resolve(bundle=None, environ=None):
    """The bundle directory to use: `bundle` when given, else $T2MJAX_BUNDLE when set and non-empty, else the
    packaged default model; FileNotFoundError (saying what to do) when the default model is not installed."""
    if bundle:
        return str(bundle)
    environ = os.environ if environ is None else environ
    if environ.get(BUNDLE_ENV):
        return environ[BUNDLE_ENV]
    if not (DEFAULT_DIR / MANIFEST).is_file():
        raise FileNotFoundError(
            f"bundle: no --bundle and no ${BUNDLE_ENV}, and the default model {NAME} is not installed (no "
            f"{MANIFEST} in {DEFAULT_DIR}); pass --bundle DIR, set ${BUNDLE_ENV}, or rebuild it with "
            f"scripts/train_default_model.sh")
    return str(DEFAULT_DIR)


def is_default(bundle_dir):
    """True when `bundle_dir` is the packaged default model's directory."""
    try:
        return DEFAULT_DIR.is_dir() and os.path.samefile(bundle_dir, DEFAULT_DIR)
    except OSError:
        return False


def summary(bundle_dir):
    """The one-line summary of a bundle's card (its first line starting with "> "), or None without one."""
    card = pathlib.Path(bundle_dir) / CARD
    if not card.is_file():
        return None
    for line in card.read_text(encoding="utf-8").splitlines():
        if line.startswith("> "):
            return line[2:].strip()
    return None


def limits(bundle_dir):
    """(max_frames, max_waypoints) of a bundle's controller, read from its component.json (JSON only, no numpy);
    ValueError naming the file when the bundle does not say."""
    manifest = pathlib.Path(bundle_dir) / MANIFEST
    try:
        entry = json.loads(manifest.read_text(encoding="utf-8"))["components"]["controller"]
        component = pathlib.Path(bundle_dir) / entry["dir"] / "component.json"
        config = json.loads(component.read_text(encoding="utf-8"))["config"]
        return int(config["max_frames"]), int(config["max_waypoints"])
    except (OSError, ValueError, KeyError, TypeError) as error:
        raise ValueError(f"bundle {bundle_dir}: its controller's limits cannot be read ({type(error).__name__}: "
                         f"{error})") from None
