"""The model components (clip, text or minilm, vq, gpt, controller) behind one protocol and one on-disk format.

Protocol: each model module has a frozen config class, `init(key, cfg) -> variables` (a flax variables dict,
{'params': ...} plus any non-gradient collection) and `abstract(cfg)` (its ShapeDtypeStructs).

On disk a component is a directory (docs/ARCHITECTURE.md):
    component.json   {"format", "version", "kind", "config", "meta", "files": {path under params/: sha256}}
    params/          the orbax tree of the variables
Converters, trainers and bundles all write this one format; `load` checks the description, every file's
checksum (unless verify=False) and the tree against the config's shapes.
"""

import dataclasses
import json
import os

from t2mjax.persistence import checkpoint
from t2mjax.text import clip, minilm, text_table
from t2mjax import controller, gpt, vq
from t2mjax.nn import motion_evaluator

FORMAT = "t2mjax.component"
VERSION = 1
DESCRIPTION = "component.json"
TREE = "params"


@dataclasses.dataclass(frozen=True)
class Kind:
    config_class: type
    init: object  # (key, cfg) -> variables
    abstract: object  # cfg -> ShapeDtypeStruct variables


KINDS = {
    "clip": Kind(clip.CLIPTextConfig, clip.init, clip.abstract),
    "vq": Kind(vq.VQConfig, vq.init, vq.abstract),
    "gpt": Kind(gpt.GPTConfig, gpt.init, gpt.abstract),
    "controller": Kind(controller.ControllerConfig, controller.init, controller.abstract),
    "text": Kind(text_table.TextTableConfig, text_table.init, text_table.abstract),
    "minilm": Kind(minilm.MiniLMConfig, minilm.init, minilm.abstract),
    "motion_evaluator": Kind(motion_evaluator.EvaluatorConfig, motion_evaluator.init, motion_evaluator.abstract),
}


@dataclasses.dataclass(frozen=True)
class Component:
    kind: str
    config: object
    variables: dict
    meta: dict
    path: str = ""


def kind_of(kind):
    if kind not in KINDS:
        raise ValueError(f"kind: {kind!r} is not a component kind; expected one of {list(KINDS)}")
    return KINDS[kind]


def write(directory, kind, variables, cfg, meta=None):
    """Write a component into the existing empty `directory` (no staging, no reload); returns its description."""
    spec = kind_of(kind)
    if not isinstance(cfg, spec.config_class):
        raise ValueError(f"{kind}: config must be a {spec.config_class.__name__}, got {type(cfg).__name__}")
    checkpoint.check_tree_matches(variables, spec.abstract(cfg), f"{kind} component")
    meta = dict(meta or {})
    json.dumps(meta, allow_nan=False)  # fails here, not after the tree is written
    checkpoint.save_tree(os.path.join(directory, TREE), variables)
    description = {"format": FORMAT, "version": VERSION, "kind": kind, "config": cfg.to_dict(), "meta": meta,
                   "files": checkpoint.file_digests(os.path.join(directory, TREE))}
    with open(os.path.join(directory, DESCRIPTION), "w") as handle:
        json.dump(description, handle, indent=2, allow_nan=False)
    return description


def save(directory, kind, variables, cfg, meta=None, force=False):
    """Write a component at `directory` (staged, never overwriting without force) and check it by loading it."""
    with checkpoint.staged_directory(directory, force) as staging:
        write(staging, kind, variables, cfg, meta)
        loaded = load(staging, kind)
        checkpoint.check_trees_equal(variables, loaded.variables, f"{kind} component")
    return dataclasses.replace(loaded, path=os.path.abspath(directory))


def read_description(directory, kind=None):
    """component.json of `directory`, with its fields checked; `kind` (optional) is the kind expected there."""
    path = os.path.join(directory, DESCRIPTION)
    description = checkpoint.read_json(path, path, missing=f"{directory}: no {DESCRIPTION} (not a t2mjax component "
                                                            f"directory)")
    if not isinstance(description, dict) or description.get("format") != FORMAT:
        raise ValueError(f"{path}: not a t2mjax component description (format must be {FORMAT!r})")
    if description.get("version") != VERSION:
        raise ValueError(f"{path}: version {description.get('version')!r}; this t2mjax reads version {VERSION}")
    for field, kind_type in (("kind", str), ("config", dict), ("meta", dict), ("files", dict)):
        if not isinstance(description.get(field), kind_type):
            raise ValueError(f"{path}: field {field!r} must be a {kind_type.__name__}")
    kind_of(description["kind"])
    if kind is not None and description["kind"] != kind:
        raise ValueError(f"{path}: holds a {description['kind']!r} component, expected {kind!r}")
    return description


def verify_files(directory, description):
    """Raise naming every file under params/ that is missing, extra or changed since the component was written."""
    tree_dir = os.path.join(directory, TREE)
    if not os.path.isdir(tree_dir):
        raise FileNotFoundError(f"{directory}: no {TREE}/ tree")
    found = checkpoint.file_digests(tree_dir)
    recorded = description["files"]
    missing = sorted(set(recorded) - set(found))
    extra = sorted(set(found) - set(recorded))
    changed = sorted(name for name in set(found) & set(recorded) if found[name] != recorded[name])
    if missing or extra or changed:
        problems = [f"{label} {names}" for label, names in (("missing", missing), ("unexpected", extra),
                                                           ("changed", changed)) if names]
        raise ValueError(f"{directory}: the component's files differ from the checksums in {DESCRIPTION} "
                         f"({'; '.join(problems)}): the files were damaged or edited after writing")


def load(directory, kind=None, verify=True):
    """A Component from `directory`: description checked, checksums verified (unless verify=False), tree restored
    against its config's shapes."""
    directory = os.path.abspath(directory)
    description = read_description(directory, kind)
    spec = kind_of(description["kind"])
    try:
        cfg = spec.config_class.from_dict(description["config"])
    except (TypeError, ValueError) as error:
        raise ValueError(f"{os.path.join(directory, DESCRIPTION)}: config: {error}") from None
    if verify:
        verify_files(directory, description)
    variables = checkpoint.restore_tree(os.path.join(directory, TREE), spec.abstract(cfg),
                                        what=f"{description['kind']} component ({directory})")
    return Component(description["kind"], cfg, variables, description["meta"], directory)
