"""Path constraints: an immutable list of (frame, x, z) root targets, and its padded form for jit.

Axis letters: B batch, K waypoints (padded), T frames.

The API follows the published model card:

    cl = ConstraintList.empty()
    cl = cl.append(100, JOINT_ROOT_XZ, ROOT_XZ, np.array([1.5, 4.0], np.float32))

Targets are metres on the ground plane, +Z forward, at most MAX_TARGET_M from the origin on each axis; frames
are integer indices in [0, T-1]. T is not known while a list is built, so the upper bound is checked by
`validate(T)` / `to_arrays(T, ...)`; every other rule is checked when a Constraint or a ConstraintList is made,
however it is made (`append`, `from_dict`, or the constructors directly). Appending an exact duplicate (same
frame, same target) returns the list unchanged; the same frame with two targets is an error.

Kimodo's `constraints.json` files (list of entries with a "type") are read by `load_kimodo_constraints`:
`root2d` entries become a ConstraintList, every other entry (fullbody, end effectors, ...) is returned
unchanged in `KimodoConstraints.other`, so that a caller sees what this project does not follow.
"""

import dataclasses
import json
import math
import pathlib

import numpy as np

# Which joint a constraint acts on, and what it constrains (the card's names). Only the root's ground
# position is supported: the controller follows (x, z) targets and nothing else.
JOINT_ROOT_XZ = "root"
ROOT_XZ = "root_xz"
KNOWN_JOINTS = (JOINT_ROOT_XZ,)
KNOWN_KINDS = (ROOT_XZ,)

SCHEMA = "t2mjax.constraints/1"
# 100 km: float32 still places a target to the centimetre there, and the controller's squared distances stay
# far from overflow (a 1e30 m target came back as a NaN clip).
MAX_TARGET_M = 1e5


@dataclasses.dataclass(frozen=True)
class Constraint:
    """One target: `joint`'s `kind` at `frame` equals `value` ((x, z) metres for ROOT_XZ)."""

    frame: int
    joint: str
    kind: str
    value: tuple[float, float]

    def __post_init__(self):
        frame, value = _check_item(self.frame, self.joint, self.kind, self.value, "constraint")
        object.__setattr__(self, "frame", frame)
        object.__setattr__(self, "value", value)


def _check_frame(frame, field):
    # bool is an int subclass; a float frame would be truncated silently, so both are refused.
    if isinstance(frame, (bool, np.bool_)) or not isinstance(frame, (int, np.integer)):
        raise ValueError(f"{field}: frame must be an integer, got {frame!r}")
    if frame < 0:
        raise ValueError(f"{field}: frame {frame} is negative; frames are indices in [0, T-1]")
    return int(frame)


def _check_value(value, field):
    try:
        array = np.asarray(value, np.float64)
    except (TypeError, ValueError) as error:
        raise ValueError(f"{field}: target must be numeric (x, z), got {value!r}") from error
    if array.shape != (2,):
        raise ValueError(f"{field}: target must have shape (2,) = (x, z), got shape {array.shape}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{field}: target must be finite, got {array.tolist()}")
    if np.any(np.abs(array) > MAX_TARGET_M):
        raise ValueError(f"{field}: target {array.tolist()} is more than MAX_TARGET_M = {MAX_TARGET_M:g} m from the "
                         f"origin on an axis")
    return (float(array[0]), float(array[1]))


def _check_item(frame, joint, kind, value, field):
    """Every rule of one constraint: (frame, (x, z)) as checked values."""
    if joint not in KNOWN_JOINTS:
        raise ValueError(f"{field}: unknown joint {joint!r}; known joints: {KNOWN_JOINTS}")
    if kind not in KNOWN_KINDS:
        raise ValueError(f"{field}: unknown kind {kind!r}; known kinds: {KNOWN_KINDS}")
    return _check_frame(frame, field), _check_value(value, field)


def _same_frame_error(field, item, index, existing):
    return ValueError(f"{field}: frame {item.frame} already has target {list(existing.value)} (constraints[{index}]);"
                      f" the same frame cannot have two different targets, got {list(item.value)}")


@dataclasses.dataclass(frozen=True)
class ConstraintList:
    """Immutable, insertion-ordered constraints; `append` returns a new list."""

    items: tuple[Constraint, ...] = ()

    def __post_init__(self):
        # Built directly, a list gets the same rules as one built by append (a NaN target, a negative frame or
        # two entries on one frame must not reach the jitted passes).
        if not isinstance(self.items, tuple):
            raise ValueError(f"constraints: items must be a tuple of Constraint, got {type(self.items).__name__}")
        seen = {}
        for index, item in enumerate(self.items):
            field = f"constraints[{index}]"
            if not isinstance(item, Constraint):  # a Constraint checked its own rules when it was made
                raise ValueError(f"{field}: expected a Constraint, got {type(item).__name__}")
            slot = (item.frame, item.joint, item.kind)
            if slot in seen:
                if self.items[seen[slot]].value != item.value:
                    raise _same_frame_error(field, item, seen[slot], self.items[seen[slot]])
                raise ValueError(f"{field}: repeats constraints[{seen[slot]}] (frame {item.frame}); each frame once")
            seen[slot] = index

    @classmethod
    def empty(cls):
        return cls(())

    def append(self, frame, joint, kind, value):
        field = f"constraints[{len(self.items)}]"
        frame, value = _check_item(frame, joint, kind, value, field)
        item = Constraint(frame, joint, kind, value)
        for index, existing in enumerate(self.items):
            if (existing.frame, existing.joint, existing.kind) != (item.frame, item.joint, item.kind):
                continue
            if existing.value == item.value:
                return self
            raise _same_frame_error(field, item, index, existing)
        return ConstraintList(self.items + (item,))

    def __len__(self):
        return len(self.items)

    def __iter__(self):
        return iter(self.items)

    @property
    def frames(self):
        return tuple(item.frame for item in self.items)

    def validate(self, T):
        """Check every frame against the clip length T (frames must lie in [0, T-1])."""
        if isinstance(T, bool) or not isinstance(T, (int, np.integer)) or T < 1:
            raise ValueError(f"T: clip length must be an integer >= 1, got {T!r}")
        for index, item in enumerate(self.items):
            if item.frame >= T:
                raise ValueError(
                    f"constraints[{index}]: frame {item.frame} is outside [0, T-1] = [0, {T - 1}]"
                )

    def to_arrays(self, T, max_waypoints):
        """Padded arrays for jit: waypoints [K, 3] float32 rows (frame, x, z) sorted by frame, mask [K] bool.

        K = max_waypoints; padded rows are zero with mask False.
        """
        self.validate(T)
        if isinstance(max_waypoints, bool) or not isinstance(max_waypoints, (int, np.integer)) or max_waypoints < 1:
            raise ValueError(f"max_waypoints: must be an integer >= 1, got {max_waypoints!r}")
        if len(self.items) > max_waypoints:
            raise ValueError(
                f"constraints: {len(self.items)} waypoints is more than max_waypoints = {max_waypoints}"
            )
        waypoints = np.zeros((max_waypoints, 3), np.float32)
        mask = np.zeros((max_waypoints,), bool)
        for row, item in enumerate(sorted(self.items, key=lambda c: c.frame)):
            waypoints[row] = (item.frame, item.value[0], item.value[1])
            mask[row] = True
        return waypoints, mask

    def to_dict(self):
        return {
            "schema": SCHEMA,
            "constraints": [
                {"frame": c.frame, "joint": c.joint, "kind": c.kind, "value": list(c.value)} for c in self.items
            ],
        }

    @classmethod
    def from_dict(cls, data):
        if not isinstance(data, dict):
            raise ValueError(f"constraints json: expected an object, got {type(data).__name__}")
        if data.get("schema") != SCHEMA:
            raise ValueError(f"constraints json: schema must be {SCHEMA!r}, got {data.get('schema')!r}")
        entries = data.get("constraints")
        if not isinstance(entries, list):
            raise ValueError(f"constraints json: 'constraints' must be a list, got {type(entries).__name__}")
        result = cls.empty()
        expected = {"frame", "joint", "kind", "value"}
        for index, entry in enumerate(entries):
            if not isinstance(entry, dict) or set(entry) != expected:
                keys = sorted(entry) if isinstance(entry, dict) else type(entry).__name__
                raise ValueError(f"constraints[{index}]: expected keys {sorted(expected)}, got {keys}")
            result = result.append(entry["frame"], entry["joint"], entry["kind"], entry["value"])
        return result

    def to_json(self):
        return json.dumps(self.to_dict(), indent=2)

    @classmethod
    def from_json(cls, text):
        try:
            data = json.loads(text)
        except json.JSONDecodeError as error:
            raise ValueError(f"constraints json: not valid JSON ({error})") from error
        return cls.from_dict(data)


def from_waypoints(waypoints):
    """A ConstraintList of root (x, z) targets from (frame, x, z) triples."""
    result = ConstraintList.empty()
    for frame, x, z in waypoints:
        result = result.append(frame, JOINT_ROOT_XZ, ROOT_XZ, (x, z))
    return result


def parse_waypoints(text):
    """Parse the CLI's --waypoints, "frame,x,z;frame,x,z;...", e.g. "0,0,0;100,1.5,4;199,0,8"."""
    if not isinstance(text, str) or not text.strip():
        raise ValueError(f"waypoints: expected 'frame,x,z;frame,x,z;...', got {text!r}")
    triples = []
    for index, entry in enumerate(text.split(";")):
        parts = [part.strip() for part in entry.split(",")]
        if len(parts) != 3:
            raise ValueError(f"waypoints[{index}]: expected 'frame,x,z', got {entry!r}")
        try:
            frame = int(parts[0])
        except ValueError as error:
            raise ValueError(f"waypoints[{index}]: frame must be an integer, got {parts[0]!r}") from error
        try:
            x, z = float(parts[1]), float(parts[2])
        except ValueError as error:
            raise ValueError(f"waypoints[{index}]: x and z must be numbers, got {entry!r}") from error
        if not (math.isfinite(x) and math.isfinite(z)):
            raise ValueError(f"waypoints[{index}]: x and z must be finite, got {entry!r}")
        triples.append((frame, x, z))
    try:
        return from_waypoints(triples)
    except ValueError as error:
        raise ValueError(f"waypoints: {error}") from error


def stack_arrays(constraint_lists, T, max_waypoints):
    """Batch of padded arrays: waypoints [B, K, 3] float32, mask [B, K] bool.

    T is one clip length for all, or one per list.
    """
    constraint_lists = list(constraint_lists)
    if not constraint_lists:
        raise ValueError("constraint_lists: need at least one ConstraintList to stack")
    lengths = list(T) if isinstance(T, (list, tuple, np.ndarray)) else [T] * len(constraint_lists)
    if len(lengths) != len(constraint_lists):
        raise ValueError(f"T: got {len(lengths)} clip lengths for {len(constraint_lists)} constraint lists")
    arrays = []
    for index, (constraints, length) in enumerate(zip(constraint_lists, lengths)):
        try:
            arrays.append(constraints.to_arrays(length, max_waypoints))
        except ValueError as error:
            raise ValueError(f"constraint_lists[{index}]: {error}") from error
    return np.stack([a[0] for a in arrays]), np.stack([a[1] for a in arrays])


@dataclasses.dataclass(frozen=True)
class KimodoConstraints:
    """A Kimodo constraints.json split into what t2mjax follows and what it does not."""

    root2d: ConstraintList
    other: tuple[dict, ...]  # non-root2d entries, unchanged (type "fullbody", "left-foot", ...)

    @property
    def other_types(self):
        return tuple(entry["type"] for entry in self.other)


def _root2d_entry(entry, field, result):
    frames, targets = entry.get("frame_indices"), entry.get("smooth_root_2d")
    if not isinstance(frames, list) or not isinstance(targets, list):
        raise ValueError(f"{field}: root2d needs lists 'frame_indices' and 'smooth_root_2d'")
    if len(frames) != len(targets):
        raise ValueError(
            f"{field}: 'frame_indices' has {len(frames)} entries but 'smooth_root_2d' has {len(targets)};"
            " they must pair up"
        )
    for index, (frame, target) in enumerate(zip(frames, targets)):
        try:
            result = result.append(frame, JOINT_ROOT_XZ, ROOT_XZ, target)
        except ValueError as error:
            raise ValueError(f"{field}.frame_indices[{index}]: {error}") from error
    return result


def parse_kimodo_constraints(entries, T=None):
    """Split Kimodo constraint entries (the parsed JSON list) into root2d targets and the rest.

    All root2d entries merge into one list (the same frame with two targets is an error). With T given,
    frames are checked against [0, T-1].
    """
    if not isinstance(entries, list):
        raise ValueError(f"constraints.json: expected a list of entries, got {type(entries).__name__}")
    root2d, other = ConstraintList.empty(), []
    for index, entry in enumerate(entries):
        field = f"constraints.json[{index}]"
        if not isinstance(entry, dict) or not isinstance(entry.get("type"), str):
            raise ValueError(f"{field}: every entry needs a string 'type'")
        if entry["type"] == "root2d":
            root2d = _root2d_entry(entry, field, root2d)
        else:
            other.append(entry)
    if T is not None:
        root2d.validate(T)
    return KimodoConstraints(root2d, tuple(other))


def load_kimodo_constraints(path, T=None):
    """Read a Kimodo constraints.json file; see `parse_kimodo_constraints`."""
    path = pathlib.Path(path)
    try:
        entries = json.loads(path.read_text())
    except json.JSONDecodeError as error:
        raise ValueError(f"constraints.json: {path} is not valid JSON ({error})") from error
    return parse_kimodo_constraints(entries, T)
