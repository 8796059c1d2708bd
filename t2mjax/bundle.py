"""Bundles: one directory holding a converted model set, loadable without torch.

Layout of a bundle directory:
    manifest.json          schema version, component configs, feature layout, sources, stats metadata
    clip/ vq/ gpt/ controller/   one orbax tree per component (t2mjax.checkpoint)
    Mean.npy Std.npy ActiveDims.npy ConstFill.npy

Component configs are stored as {"kind": class name, "config": dict}; this module never builds config
objects, so it depends on no model file: the caller turns the dicts back into configs (from_dict) and says
which parameter tree each implies. Tuples in a config come back as JSON lists.
"""

import dataclasses
import hashlib
import io
import json
import os
import re
import shutil
import tempfile

import jax
import numpy as np

from t2mjax import checkpoint

SCHEMA_VERSION = 1
MANIFEST = "manifest.json"
COMPONENTS = ("clip", "vq", "gpt", "controller")
STATS = ("Mean", "Std", "ActiveDims", "ConstFill")
NUM_FEATURES = 369
NUM_ACTIVE = 310
# Root dims 0:5 either as absolute values (Kimodo) or per-frame deltas (MOTION_FORMAT.md, normalisation).
ROOT_MODES = ("absolute", "delta")
FACE_SIGNS = (-1.0, 1.0)
LAYOUT_KEYS = ("root_mode", "face_sign", "fps")
_MD5 = re.compile(r"[0-9a-f]{32}")


@dataclasses.dataclass(frozen=True)
class Bundle:
    """A loaded bundle. params/configs/kinds are keyed by component name; configs are plain dicts."""

    path: str
    params: dict
    configs: dict
    kinds: dict
    stats: dict
    layout: dict
    sources: dict
    manifest: dict


def validate_stats(stats):
    """Check the four normalisation arrays against each other; returns them as numpy arrays."""
    missing = [name for name in STATS if name not in stats]
    unexpected = sorted(set(stats) - set(STATS))
    if missing or unexpected:
        raise ValueError(f"stats: expected exactly {list(STATS)}; missing {missing}, unexpected {unexpected}")
    stats = {name: np.asarray(stats[name]) for name in STATS}
    for name in ("Mean", "Std", "ConstFill"):
        if not np.issubdtype(stats[name].dtype, np.floating):
            raise ValueError(f"stats: {name} must be floating point, got dtype {stats[name].dtype}")
        if not np.isfinite(stats[name]).all():
            raise ValueError(f"stats: {name} has non-finite values")
    mean, std = stats["Mean"], stats["Std"]
    if mean.shape not in ((NUM_FEATURES,), (NUM_ACTIVE,)):
        raise ValueError(f"stats: Mean must have shape ({NUM_FEATURES},) or ({NUM_ACTIVE},), got {mean.shape}")
    if std.shape != mean.shape:
        raise ValueError(f"stats: Std shape {std.shape} must equal Mean shape {mean.shape}")
    if (std < 0).any():
        raise ValueError(f"stats: Std must be >= 0, found {float(std.min())} at index {int(std.argmin())}")
    active = stats["ActiveDims"]
    if not np.issubdtype(active.dtype, np.integer):
        raise ValueError(f"stats: ActiveDims must be integer indices, got dtype {active.dtype}")
    if active.shape != (NUM_ACTIVE,):
        raise ValueError(f"stats: ActiveDims must have shape ({NUM_ACTIVE},), got {active.shape}")
    if active.min() < 0 or active.max() >= NUM_FEATURES:
        raise ValueError(f"stats: ActiveDims must lie in [0, {NUM_FEATURES}), got range "
                         f"[{int(active.min())}, {int(active.max())}]")
    if len(np.unique(active)) != NUM_ACTIVE:
        raise ValueError(f"stats: ActiveDims must be {NUM_ACTIVE} unique indices, got {len(np.unique(active))} "
                         f"distinct")
    inactive = NUM_FEATURES - NUM_ACTIVE
    if stats["ConstFill"].shape != (inactive,):
        raise ValueError(f"stats: ConstFill must have shape ({inactive},) (one value per inactive dim), "
                         f"got {stats['ConstFill'].shape}")
    return stats


def validate_layout(layout):
    """Check the feature layout choices: root_mode, face_sign, fps."""
    if not isinstance(layout, dict):
        raise ValueError(f"layout: must be a dict with keys {list(LAYOUT_KEYS)}, got {type(layout).__name__}")
    missing = [key for key in LAYOUT_KEYS if key not in layout]
    unexpected = sorted(set(layout) - set(LAYOUT_KEYS))
    if missing or unexpected:
        raise ValueError(f"layout: expected keys {list(LAYOUT_KEYS)}; missing {missing}, unexpected {unexpected}")
    if layout["root_mode"] not in ROOT_MODES:
        raise ValueError(f"layout: root_mode must be one of {list(ROOT_MODES)}, got {layout['root_mode']!r}")
    if isinstance(layout["face_sign"], bool) or layout["face_sign"] not in FACE_SIGNS:
        raise ValueError(f"layout: face_sign must be -1.0 or 1.0, got {layout['face_sign']!r}")
    fps = layout["fps"]
    if isinstance(fps, bool) or not isinstance(fps, (int, float)) or not np.isfinite(fps) or fps <= 0:
        raise ValueError(f"layout: fps must be a finite number > 0, got {fps!r}")
    return {"root_mode": layout["root_mode"], "face_sign": float(layout["face_sign"]), "fps": fps}


def validate_sources(sources):
    """sources: {label: {"file": relative name, "md5": 32 lowercase hex digits}}, e.g. the .pth files."""
    if not isinstance(sources, dict):
        raise ValueError(f"sources: must be a dict of {{label: {{'file', 'md5'}}}}, got {type(sources).__name__}")
    for label, entry in sources.items():
        if not isinstance(entry, dict) or set(entry) != {"file", "md5"}:
            raise ValueError(f"sources.{label}: must be a dict with exactly the keys 'file' and 'md5', got {entry!r}")
        if not isinstance(entry["file"], str) or not entry["file"]:
            raise ValueError(f"sources.{label}.file: must be a non-empty string, got {entry['file']!r}")
        if not isinstance(entry["md5"], str) or not _MD5.fullmatch(entry["md5"]):
            raise ValueError(f"sources.{label}.md5: must be 32 lowercase hex digits, got {entry['md5']!r}")
    return {label: dict(entry) for label, entry in sources.items()}


def _config_entry(name, config):
    """{"kind", "config"} from a config object with to_dict() or from a plain dict (kind "dict")."""
    if hasattr(config, "to_dict"):
        kind, config_dict = type(config).__name__, config.to_dict()
    elif isinstance(config, dict):
        kind, config_dict = "dict", config
    else:
        raise ValueError(f"components.{name}: config must have to_dict() or be a dict, got {type(config).__name__}")
    try:
        json.dumps(config_dict, allow_nan=False)
    except (TypeError, ValueError) as error:
        raise ValueError(f"components.{name}.config: not JSON-serialisable ({error})") from None
    return {"kind": kind, "config": config_dict}


def _npy_bytes(array):
    buffer = io.BytesIO()
    np.save(buffer, array, allow_pickle=False)
    return buffer.getvalue()


def save_bundle(directory, components, stats, layout, sources, force=False):
    """Write a bundle to `directory` and check it by loading it back; returns the loaded Bundle.

    components: {name: (params pytree, config)} with names from COMPONENTS; config has to_dict() or is a
    dict. stats: {"Mean", "Std", "ActiveDims", "ConstFill": arrays}. layout: {"root_mode", "face_sign",
    "fps"}. sources: {label: {"file", "md5"}}. Everything is written into a temporary directory beside the
    target and renamed at the end; an existing directory is replaced only with force=True.
    """
    directory = os.path.abspath(directory)
    if os.path.exists(directory) and not force:
        raise FileExistsError(f"{directory}: already exists (pass force=True / --force to overwrite)")
    if not components:
        raise ValueError("components: at least one component is needed")
    unknown = sorted(set(components) - set(COMPONENTS))
    if unknown:
        raise ValueError(f"components: unknown names {unknown}; expected some of {list(COMPONENTS)}")
    entries = {name: _config_entry(name, config) for name, (_, config) in components.items()}
    stats = validate_stats(stats)
    layout = validate_layout(layout)
    sources = validate_sources(sources)

    parent = os.path.dirname(directory)
    os.makedirs(parent, exist_ok=True)
    staging = tempfile.mkdtemp(prefix=".bundle-staging-", dir=parent)
    try:
        for name, (params, _) in components.items():
            checkpoint.save_tree(os.path.join(staging, name), params)
            entries[name]["tree"] = name
        stats_entries = {}
        for name, array in stats.items():
            payload = _npy_bytes(array)
            with open(os.path.join(staging, f"{name}.npy"), "wb") as stream:
                stream.write(payload)
            stats_entries[name] = {"file": f"{name}.npy", "shape": list(array.shape), "dtype": str(array.dtype),
                                   "md5": hashlib.md5(payload).hexdigest()}
        manifest = {"schema_version": SCHEMA_VERSION, "components": entries, "stats": stats_entries,
                    "layout": layout, "sources": sources}
        with open(os.path.join(staging, MANIFEST), "w") as stream:
            json.dump(manifest, stream, indent=2, allow_nan=False)
        expected = {name: params for name, (params, _) in components.items()}
        loaded = load_bundle(staging, expected)
        _check_round_trip(loaded, expected)
        if os.path.exists(directory):
            shutil.rmtree(directory)
        os.replace(staging, directory)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return dataclasses.replace(loaded, path=directory)


def _check_round_trip(loaded, expected):
    for name, tree in expected.items():
        paths_and_leaves = jax.tree_util.tree_flatten_with_path(tree)[0]
        for (path, want), got in zip(paths_and_leaves, jax.tree_util.tree_leaves(loaded.params[name])):
            if not np.array_equal(np.asarray(want), np.asarray(got)):
                raise RuntimeError(f"components.{name}: leaf {jax.tree_util.keystr(path)} changed between "
                                   f"save and load")


def _read_manifest(directory):
    path = os.path.join(directory, MANIFEST)
    if not os.path.isfile(path):
        raise FileNotFoundError(f"{MANIFEST}: missing in {directory} (not a t2mjax bundle?)")
    try:
        with open(path) as stream:
            manifest = json.load(stream)
    except json.JSONDecodeError as error:
        raise ValueError(f"{MANIFEST}: not valid JSON ({error})") from None
    if not isinstance(manifest, dict):
        raise ValueError(f"{MANIFEST}: must hold a JSON object")
    version = manifest.get("schema_version")
    if version != SCHEMA_VERSION:
        raise ValueError(f"{MANIFEST}: schema_version is {version!r}, this t2mjax reads version {SCHEMA_VERSION}")
    for key in ("components", "stats", "layout", "sources"):
        if key not in manifest:
            raise ValueError(f"{MANIFEST}: missing field {key!r}")
    components = manifest["components"]
    if not isinstance(components, dict) or not components:
        raise ValueError(f"{MANIFEST}: components must be a non-empty object")
    for name, entry in components.items():
        if name not in COMPONENTS:
            raise ValueError(f"{MANIFEST}: components.{name}: unknown component; expected some of {list(COMPONENTS)}")
        if not isinstance(entry, dict) or not {"kind", "config", "tree"} <= set(entry):
            raise ValueError(f"{MANIFEST}: components.{name} must have 'kind', 'config' and 'tree'")
        if not isinstance(entry["config"], dict):
            raise ValueError(f"{MANIFEST}: components.{name}.config must be an object")
        if entry["tree"] != name:  # trees live in the bundle, under their component's name
            raise ValueError(f"{MANIFEST}: components.{name}.tree must be {name!r}, got {entry['tree']!r}")
    return manifest


def _read_stats(directory, manifest):
    entries = manifest["stats"]
    stats = {}
    for name in STATS:
        file_name = f"{name}.npy"
        path = os.path.join(directory, file_name)
        if not os.path.isfile(path):
            raise FileNotFoundError(f"stats: {file_name} missing in {directory}")
        with open(path, "rb") as stream:
            payload = stream.read()
        recorded = entries.get(name, {}).get("md5") if isinstance(entries, dict) else None
        if recorded is not None and hashlib.md5(payload).hexdigest() != recorded:
            raise ValueError(f"stats: {file_name} md5 {hashlib.md5(payload).hexdigest()} differs from the "
                             f"manifest's {recorded} (file changed after saving)")
        try:
            stats[name] = np.load(io.BytesIO(payload), allow_pickle=False)
        except ValueError as error:
            raise ValueError(f"stats: {file_name} is not a plain .npy array ({error})") from None
    return validate_stats(stats)


def load_bundle(directory, expected_trees):
    """Load and validate a bundle; returns a Bundle with restored parameter trees (numpy/jax arrays).

    expected_trees is either {name: pytree of arrays or ShapeDtypeStructs} (typically jax.eval_shape of each
    component's init for its config), whose names must be exactly the bundle's components, or a callable
    (name, kind, config_dict) -> such a pytree, called for every component in the manifest.
    Raises FileNotFoundError for a missing directory, manifest, stats file or tree, ValueError (naming the
    field) for everything else.
    """
    directory = os.path.abspath(directory)
    if not os.path.isdir(directory):
        raise FileNotFoundError(f"bundle: no directory at {directory}")
    manifest = _read_manifest(directory)
    entries = manifest["components"]
    layout = validate_layout(manifest["layout"])
    sources = validate_sources(manifest["sources"])
    stats = _read_stats(directory, manifest)
    if callable(expected_trees):
        expected = {name: expected_trees(name, entry["kind"], entry["config"]) for name, entry in entries.items()}
    else:
        missing = sorted(set(expected_trees) - set(entries))
        unexpected = sorted(set(entries) - set(expected_trees))
        if missing or unexpected:
            raise ValueError(f"components: bundle has {sorted(entries)}; expected {sorted(expected_trees)} "
                             f"(missing {missing}, not expected {unexpected})")
        expected = expected_trees
    params = {}
    for name, entry in entries.items():
        tree_dir = os.path.join(directory, entry["tree"])
        params[name] = checkpoint.restore_tree(tree_dir, expected[name], what=f"components.{name} ({tree_dir})")
    return Bundle(path=directory, params=params, configs={n: e["config"] for n, e in entries.items()},
                  kinds={n: e["kind"] for n, e in entries.items()}, stats=stats, layout=layout,
                  sources=sources, manifest=manifest)
