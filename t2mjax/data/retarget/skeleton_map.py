"""Skeleton maps: the declarative file that says how a foreign BVH rig drives SOMA-30 (docs/RETARGET.md).

A map is JSON: format "t2mjax-skeleton-map", version 1, `rig` (a name), `units` of the file's lengths, `axes`
(which signed world axes of the file are the character's left, up and forward), `ground` (how the output is
put on the floor) and `joints`: one entry for each of the 30 SOMA joints, exactly one of
- {"source": NAME, "axes": {"+Y": "+Z", ...}}: driven by the source joint NAME; each `axes` item says which
  SOMA direction (left +X, up +Y, forward +Z) one local axis of NAME points along in SOMA's rest pose;
- {"between": [ANCESTOR, DESCENDANT], "weight": w}: its rotation is w of the way from ANCESTOR's to DESCENDANT's;
- {"rigid": true}: held rigid to its SOMA parent.
Maps ship in t2mjax/assets/ (*.skeleton-map.json); a user's map sits beside the BVH files, in their folder or
any folder above it, under the same suffix.
"""

import dataclasses
import functools
import json
import pathlib

import numpy as np

from t2mjax.geometry import skeleton
from t2mjax.data import records

FORMAT, VERSION = "t2mjax-skeleton-map", 1
SUFFIX = ".skeleton-map.json"
SHIPPED_DIR = skeleton.REST_JOINTS_FILE.parent
UNITS_PER_METRE = {"m": 1.0, "cm": 100.0, "mm": 1000.0, "in": 1.0 / 0.0254}
GROUND_PLANTED_TOES, GROUND_AS_RECORDED = "planted-toes", "as-recorded"
GROUNDS = (GROUND_PLANTED_TOES, GROUND_AS_RECORDED)
SIGNED_AXES = {f"{sign}{name}": np.eye(3)[index] * (1.0 if sign == "+" else -1.0)
               for index, name in enumerate("XYZ") for sign in "+-"}
SOMA_AXES = {"left": SIGNED_AXES["+X"], "up": SIGNED_AXES["+Y"], "forward": SIGNED_AXES["+Z"]}
# A map matches a file that has all its source joints; one with at least this share of them is the file's map,
# but names joints the file lacks.
PARTIAL_MATCH = 0.5


@dataclasses.dataclass(frozen=True)
class SkeletonMap:
    """A validated map. `to_soma` [3, 3] turns the file's world axes into SOMA's (a proper rotation);
    `sources` maps each driven SOMA joint to its source joint, `axes` each driven joint to (local, soma)
    direction pairs, `between` each interpolated joint to (ancestor, descendant, weight), `rigid` the rest."""

    path: str
    rig: str
    units_per_metre: float
    to_soma: np.ndarray
    ground: str
    sources: dict
    axes: dict
    between: dict
    rigid: frozenset

    def source_joints(self):
        return list(self.sources.values())


def _fail(path, field, rule):
    raise ValueError(f"{path}: {field}: {rule} (docs/RETARGET.md)")


def _signed_axis(value, path, field):
    if value not in SIGNED_AXES:
        _fail(path, field, f"must be one of {sorted(SIGNED_AXES)}, got {value!r}")
    return SIGNED_AXES[value]


def _world_axes(spec, path):
    if not isinstance(spec, dict) or set(spec) != set(SOMA_AXES):
        _fail(path, "axes", f"must give exactly {sorted(SOMA_AXES)}, got {spec!r}")
    source = np.stack([_signed_axis(spec[name], path, f"axes.{name}") for name in SOMA_AXES], axis=1)
    if abs(np.linalg.det(source) - 1.0) > 1e-6:
        _fail(path, "axes", "left, up, forward must be three different axes forming a right-handed frame "
                            "(left x up = forward)")
    return np.stack(list(SOMA_AXES.values()), axis=1) @ source.T


def _is_ancestor(ancestor, joint):
    while joint >= 0:
        joint = skeleton.PARENTS[joint]
        if joint == ancestor:
            return True
    return False


def _parse(data, path):
    if not isinstance(data, dict) or data.get("format") != FORMAT or data.get("version") != VERSION:
        _fail(path, "format/version", f"must be {FORMAT!r} version {VERSION}")
    rig = data.get("rig")
    if not isinstance(rig, str) or not rig.strip():
        _fail(path, "rig", "must be a non-empty name")
    if data.get("units") not in UNITS_PER_METRE:
        _fail(path, "units", f"must be one of {sorted(UNITS_PER_METRE)}, got {data.get('units')!r}")
    if data.get("ground") not in GROUNDS:
        _fail(path, "ground", f"must be one of {list(GROUNDS)}, got {data.get('ground')!r}")
    joints = data.get("joints")
    if not isinstance(joints, dict) or set(joints) != set(skeleton.JOINT_NAMES):
        given = set(joints) if isinstance(joints, dict) else set()
        missing = [n for n in skeleton.JOINT_NAMES if n not in given]
        _fail(path, "joints", f"must have one entry per SOMA-30 joint; missing {missing}, unknown "
                              f"{sorted(given - set(skeleton.JOINT_NAMES))}")
    sources, axes, between, rigid = {}, {}, {}, set()
    for name in skeleton.JOINT_NAMES:
        entry, field = joints[name], f"joints.{name}"
        kinds = [key for key in ("source", "between", "rigid") if isinstance(entry, dict) and key in entry]
        if len(kinds) != 1:
            _fail(path, field, "must be an object with exactly one of 'source', 'between', 'rigid'")
        if kinds == ["source"]:
            if not isinstance(entry["source"], str) or not entry["source"]:
                _fail(path, f"{field}.source", "must be a joint name of the file")
            pairs = entry.get("axes", {})
            if not isinstance(pairs, dict):
                _fail(path, f"{field}.axes", "must map local axes to SOMA directions, e.g. {\"+Y\": \"+Z\"}")
            sources[name] = entry["source"]
            axes[name] = tuple((_signed_axis(local, path, f"{field}.axes"),
                                _signed_axis(soma, path, f"{field}.axes.{local}")) for local, soma in pairs.items())
        elif kinds == ["between"]:
            ends, weight = entry["between"], entry.get("weight")
            if (not isinstance(ends, list) or len(ends) != 2 or not all(e in skeleton.JOINT_INDEX for e in ends)
                    or not _is_ancestor(skeleton.JOINT_INDEX[ends[0]], skeleton.JOINT_INDEX[name])
                    or not _is_ancestor(skeleton.JOINT_INDEX[name], skeleton.JOINT_INDEX[ends[1]])):
                _fail(path, f"{field}.between", f"must be [a SOMA ancestor, a SOMA descendant] of {name}, got {ends!r}")
            if not isinstance(weight, (int, float)) or isinstance(weight, bool) or not 0 < weight < 1:
                _fail(path, f"{field}.weight", f"must be a number in (0, 1), got {weight!r}")
            between[name] = (ends[0], ends[1], float(weight))
        elif entry["rigid"] is not True:
            _fail(path, f"{field}.rigid", "must be true")
        else:
            rigid.add(name)
    if skeleton.JOINT_NAMES[skeleton.PELVIS] not in sources:
        _fail(path, "joints.Hips", "the pelvis must be driven by a source joint")
    for name, (start, end, _) in between.items():
        if start not in sources or end not in sources:
            _fail(path, f"joints.{name}.between", "both ends must be joints with a 'source'")
    for leg in ("LeftLeg", "LeftShin", "LeftFoot", "RightLeg", "RightShin", "RightFoot"):
        if leg not in sources:
            _fail(path, f"joints.{leg}", "the legs (hip, shin, foot) must be driven: their length scales the root")
    used = list(sources.values())
    repeated = sorted({n for n in used if used.count(n) > 1})
    if repeated:
        _fail(path, "joints", f"a source joint drives one SOMA joint; {repeated} drive several")
    return SkeletonMap(str(path), rig.strip(), UNITS_PER_METRE[data["units"]], _world_axes(data.get("axes"), path),
                       data["ground"], sources, axes, between, frozenset(rigid))


@functools.lru_cache(maxsize=64)
def _load_cached(path, modified_ns, size):
    try:
        data = json.loads(pathlib.Path(path).read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
        raise ValueError(f"{path}: not a readable skeleton map ({error})") from None
    return _parse(data, path)


def load_map(path):
    """The SkeletonMap of a file (ValueError naming the file, the field and the rule)."""
    path = pathlib.Path(path).resolve()
    stat = path.stat()
    return _load_cached(str(path), stat.st_mtime_ns, stat.st_size)


@functools.lru_cache(maxsize=256)
def _maps_in(directory, modified_ns):
    # Cached per folder state: a corpus folder holds thousands of BVH files, each asking for the same maps.
    return tuple(sorted(pathlib.Path(directory).glob(f"*{SUFFIX}")))


def _maps_in_folder(directory):
    try:
        return _maps_in(str(directory), directory.stat().st_mtime_ns)
    except OSError:  # an unreadable folder above the data holds no map we could use
        return ()


def candidate_files(bvh_path):
    """Map files a BVH may use: those beside it or in a folder above it (nearest first), then the shipped ones."""
    folder = pathlib.Path(bvh_path).resolve().parent
    local = [file for directory in (folder, *folder.parents) for file in _maps_in_folder(directory)]
    return local + list(_maps_in_folder(SHIPPED_DIR))


def find_map(names, bvh_path):
    """The first candidate map whose source joints the file all has. A map with at least PARTIAL_MATCH of
    them that names others is MAP_MISMATCH; no such map is UNMAPPED_RIG."""
    listed, names = list(names), set(names)
    files = candidate_files(bvh_path)
    best = None
    for file in files:
        skeleton_map = load_map(file)
        wanted = skeleton_map.source_joints()
        missing = [n for n in wanted if n not in names]
        if not missing:
            return skeleton_map
        share = 1 - len(missing) / len(wanted)
        if share >= PARTIAL_MATCH and (best is None or share > best[0]):
            best = (share, skeleton_map, missing)
    where = pathlib.Path(bvh_path).name
    if best is not None:
        _, skeleton_map, missing = best
        raise records.ClipSkipped(records.MAP_MISMATCH, f"{where}: skeleton map {pathlib.Path(skeleton_map.path).name} "
                                                        f"(rig {skeleton_map.rig}) names joints the file lacks: "
                                                        f"{missing[:8]}")
    raise records.ClipSkipped(records.UNMAPPED_RIG, f"{where}: no skeleton map matches its joints "
                                                    f"{listed[:8]}{'...' if len(listed) > 8 else ''}; tried "
                                                    f"{[f.name for f in files]}; add a NAME{SUFFIX} beside the "
                                                    f"files (docs/RETARGET.md)")
