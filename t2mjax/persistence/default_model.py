"""Which bundle a command runs on: --bundle, else --model NAME (a packaged model), else $T2MJAX_BUNDLE, else the
packaged default model.

Packaged models ship inside the package (t2mjax/weights/NAME/, package data), so an installed t2mjax generates
real motion with no argument. PACKAGED lists them, each with the licence of its weights; DEFAULT names the one
commands use. Shipping another model is its entry in PACKAGED (and its folder); making it the default is DEFAULT.
Each card (CARD.md beside the manifest) opens with a one-line summary in a "> " quote, which the demo shows as
its banner.
"""

import dataclasses
import json
import os
import pathlib

BUNDLE_ENV = "T2MJAX_BUNDLE"
MODELS_DIR = pathlib.Path(__file__).resolve().parents[1] / "weights"


@dataclasses.dataclass(frozen=True)
class PackagedModel:
    """A bundle under MODELS_DIR/name and the terms of its weights (the data they were trained on decides)."""

    name: str
    licence: str  # SPDX identifier
    attribution: str


PACKAGED = {model.name: model for model in (
    # Trained on captured motion (CC BY-NC 4.0 data: the weights carry its non-commercial terms); the default.
    PackagedModel("t2mjax-captured", "CC-BY-NC-4.0", "Bandai Namco Research Inc., Bandai-Namco-Research-Motiondataset "
                                                     "(Kobayashi et al. 2023, arXiv 2306.08861)"),
    # Trained on the Apache-2.0 Kimodo example clips: for uses the non-commercial clause rules out.
    PackagedModel("t2mjax-small", "Apache-2.0", "NVIDIA (the Kimodo example clips); t2mjax contributors"),
)}
DEFAULT = "t2mjax-captured"
NAME = DEFAULT
DEFAULT_DIR = MODELS_DIR / NAME
CARD = "CARD.md"
MANIFEST = "manifest.json"  # t2mjax.persistence.bundle.MANIFEST, named here so that resolving imports no numpy


def default_dir():
    return DEFAULT_DIR


def names():
    """The packaged models' names, for --model's choices."""
    return tuple(PACKAGED)


def model_dir(name):
    """The folder of the packaged model `name`; ValueError naming the known ones, FileNotFoundError when it is
    listed but its folder holds no manifest."""
    if name not in PACKAGED:
        raise ValueError(f"--model: {name!r} is not a packaged model; the packaged ones are {list(PACKAGED)}")
    directory = DEFAULT_DIR if name == DEFAULT else MODELS_DIR / name
    if not (directory / MANIFEST).is_file():
        raise FileNotFoundError(f"--model {name}: the packaged model is not installed (no {MANIFEST} in {directory}); "
                                f"reinstall t2mjax or pass --bundle DIR")
    return directory


def resolve(bundle=None, environ=None, model=None):
    """The bundle directory to use: `bundle` when given, else the packaged model named `model`, else
    $T2MJAX_BUNDLE when set and non-empty, else the packaged default model; FileNotFoundError (saying what to
    do) when the default model is not installed."""
    if bundle and model:
        raise ValueError(f"--model {model} and --bundle {bundle}: give one of them (--model names a packaged model, "
                         f"--bundle a folder)")
    if bundle:
        return str(bundle)
    if model:
        return str(model_dir(model))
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
