"""Retarget fidelity and plausibility: foreign BVH clips (Bandai-Namco by default) -> SOMA-30, against the source
and against the shared Kimodo clips' own levels.

Fidelity (per mapped bone): angle between the retarget's and the source's bone direction, mean and max over all
frames; the 369 heading (from the hip joints) of retarget vs source; which hand moves in one-hand gestures.
Plausibility, per content: bone lengths vs SOMA-30's, pelvis height, planted-toe height (toe speed below the
contact rule's 0.15 m/s), foot skate from height (mean toe speed while the toe is below 5 cm, as Kimodo's
FootSkateFromHeight; t2mjax.geometry.metrics.foot_skate_from_height), travel speed (pelvis ground path sampled every
0.5 s, over the duration), turn (heading change, first to last frame; positive = to the left).

    .venv/bin/python -m bench.retarget_fidelity [--source DIR] [--out bench/results/retarget_fidelity]

The whole corpus: unpack ../shared/data/bandai-namco-2/Bandai-Namco-Research-Motiondataset-2.tar.xz under /tmp
(never into the repository), then --source /tmp/.../Bandai-Namco-Research-Motiondataset-2/data
--out bench/results/retarget_corpus (about 9 minutes on 2 shared cores).
"""

import argparse
import collections
import json
import pathlib
import re
import time

import numpy as np
from scipy.spatial.transform import Rotation

from t2mjax.geometry import angles, metrics, motion, skeleton
from t2mjax.files import bvh
from t2mjax.data.retarget import fidelity, skeleton_map, transfer

REPO = pathlib.Path(__file__).resolve().parents[1]
SAMPLE = REPO.parent / "shared" / "data" / "bandai-namco-2" / "sample" / "data"
KIMODO = REPO.parent / "shared" / "data" / "kimodo-soma30-examples"
NAME = re.compile(r"dataset-2_(?P<content>[a-z-]+)_(?P<style>[a-z]+)_(?P<take>\d+)\.bvh$")
PATH_STEP = 15  # frames between the samples of the pelvis path (0.5 s): ignores the sway of each step
REST_LENGTHS = skeleton.bone_lengths(skeleton.rest_joints().astype(np.float64))
BUCKET = 256  # jnp metrics get clips padded to a multiple of this, so they compile once per bucket, not per length


def _padded(joints):
    """joints [T, ...] padded with the last frame to a multiple of BUCKET frames."""
    extra = -len(joints) % BUCKET
    return np.concatenate([joints, np.repeat(joints[-1:], extra, axis=0)]) if extra else joints


def plausibility(joints):
    heading = np.unwrap(np.asarray(motion.heading_from_joints(_padded(joints)))[:len(joints)])
    path = joints[::PATH_STEP, 0, [0, 2]]
    duration = (len(joints) - 1) / transfer.TARGET_FPS
    planted = transfer.planted_toe_heights(joints)
    return {
        "frames": len(joints),
        "bone_error_m": float(np.abs(skeleton.bone_lengths(joints) - REST_LENGTHS).max()),
        "pelvis_median_m": float(np.median(joints[:, 0, 1])),
        "pelvis_min_m": float(joints[:, 0, 1].min()),
        "pelvis_max_m": float(joints[:, 0, 1].max()),
        "planted_toe_m": float(np.median(planted)) if planted.size else float("nan"),
        "skate_cm_s": 100 * float(metrics.foot_skate_from_height(_padded(joints).astype(np.float32),
                                                                 valid_len=len(joints))),
        "speed_m_s": float(np.linalg.norm(np.diff(path, axis=0), axis=-1).sum() / duration),
        "turn_deg": float(np.degrees(heading[-1] - heading[0])),
    }


def local_rotation_vectors(global_rot_mats):
    """[T, 30, 3] rotation vectors (degrees) of the parent-relative rotations: the axis a joint turns about."""
    parents = np.array(skeleton.PARENTS)
    local = np.concatenate([global_rot_mats[:, :1], np.swapaxes(global_rot_mats[:, parents[1:]], -1, -2)
                            @ global_rot_mats[:, 1:]], axis=1)
    return np.degrees(Rotation.from_matrix(local.reshape(-1, 3, 3)).as_rotvec()).reshape(len(local), -1, 3)


def kimodo_levels():
    rows = []
    for folder in sorted(KIMODO.iterdir()):
        if (folder / "motion.npz").is_file():
            with np.load(folder / "motion.npz") as data:
                rows.append(plausibility(data["posed_joints"].astype(np.float64)))
                rows[-1]["rotvec_sum"] = local_rotation_vectors(data["global_rot_mats"].astype(np.float64)).sum(0)
    return rows


def hand_activity(joints):
    """Height range (m) of LeftHand and RightHand."""
    return (float(np.ptp(joints[:, skeleton.JOINT_INDEX["LeftHand"], 1])),
            float(np.ptp(joints[:, skeleton.JOINT_INDEX["RightHand"], 1])))


def measure(path, rig_map):
    start = time.perf_counter()
    parsed = bvh.parse_bvh(path)
    joints, rotations = transfer.retarget(parsed, rig_map)
    read_seconds = time.perf_counter() - start
    source, _ = transfer.source_motion(parsed, rig_map)
    placed = fidelity.source_on_soma(source, list(parsed.names), rig_map)
    row = plausibility(joints)
    row["angles"] = fidelity.direction_angles(joints, placed, fidelity.mapped_bones(rig_map))
    frames = len(joints)
    heading_error = fidelity.heading_difference(_padded(joints), _padded(placed))[:frames]
    row["heading_error_deg"] = float(np.abs(heading_error).max())
    source_heading = np.unwrap(np.asarray(motion.heading_from_joints(_padded(placed)))[:frames])
    row["source_turn_deg"] = float(np.degrees(source_heading[-1] - source_heading[0]))
    row["left_hand_range_m"], row["right_hand_range_m"] = hand_activity(joints)
    row["rotvec_sum"] = local_rotation_vectors(rotations).sum(0)
    row["read_s"] = read_seconds
    return row


def _mean(rows, key):
    values = np.array([row[key] for row in rows], np.float64)
    return float(np.nanmean(values))


def _vector(values):
    return "(" + ", ".join(f"{v:+.0f}" for v in values + 0.0) + ")"


def summarise(by_content, kimodo, bones, seconds, source):
    command = "`.venv/bin/python -m bench.retarget_fidelity" + ("" if source == "sample" else f" --source {source}") + "`"
    unpack = "" if source == "sample" else ("(the archive unpacked first: `tar -xJf ../shared/data/bandai-namco-2/"
                                            "Bandai-Namco-Research-Motiondataset-2.tar.xz -C /tmp/retarget_bandai`) ")
    clips = sum(len(rows) for rows in by_content.values())
    read = sum(row["read_s"] for rows in by_content.values() for row in rows)
    lines = [f"# Retarget fidelity and plausibility ({source})", "", command,
             f"{unpack}(bench/retarget_fidelity.py; docs/RETARGET.md). {clips} clips: parsed and retargeted in "
             f"{read:.0f} s, {seconds:.0f} s with the measurements (2 shared CPU cores).", ""]
    lines += ["## Plausibility per content (means over clips) against the 8 shared Kimodo clips", "",
              "| content | clips | frames | bone err (m, max) | pelvis median (m) | pelvis min-max (m) | planted toe (m) "
              "| skate from height (cm/s) | speed (m/s) | turn (deg) | source turn (deg) |", "|---|" + "---|" * 10]
    for content, rows in sorted(by_content.items()):
        lines.append(f"| {content} | {len(rows)} | {sum(r['frames'] for r in rows)} | "
                     f"{max(r['bone_error_m'] for r in rows):.1e} | {_mean(rows, 'pelvis_median_m'):.3f} | "
                     f"{min(r['pelvis_min_m'] for r in rows):.2f}-{max(r['pelvis_max_m'] for r in rows):.2f} | "
                     f"{_mean(rows, 'planted_toe_m'):.4f} | {_mean(rows, 'skate_cm_s'):.1f} | "
                     f"{_mean(rows, 'speed_m_s'):.2f} | {_mean(rows, 'turn_deg'):+.0f} | "
                     f"{_mean(rows, 'source_turn_deg'):+.0f} |")
    lines.append(f"| **Kimodo clips** | {len(kimodo)} | {sum(r['frames'] for r in kimodo)} | "
                 f"{max(r['bone_error_m'] for r in kimodo):.1e} | {_mean(kimodo, 'pelvis_median_m'):.3f} | "
                 f"{min(r['pelvis_min_m'] for r in kimodo):.2f}-{max(r['pelvis_max_m'] for r in kimodo):.2f} | "
                 f"{_mean(kimodo, 'planted_toe_m'):.4f} | {_mean(kimodo, 'skate_cm_s'):.1f} | "
                 f"{_mean(kimodo, 'speed_m_s'):.2f} | {_mean(kimodo, 'turn_deg'):+.0f} | - |")
    all_rows = [row for rows in by_content.values() for row in rows]
    stacked = np.concatenate([row["angles"] for row in all_rows])
    lines += ["", "## Fidelity: angle between retarget and source bone directions (degrees, all frames of all clips)",
              "",
              "A bone whose max equals its mean is off by a constant: the two rigs' rest shapes differ there (where "
              "the pelvis and the chest fit several bones at once, by least squares); limbs follow exactly.", "",
              "| bone | mean | max |", "|---|---|---|"]
    for column, (start, end) in enumerate(bones):
        lines.append(f"| {skeleton.JOINT_NAMES[start]} -> {skeleton.JOINT_NAMES[end]} | "
                     f"{np.nanmean(stacked[:, column]):.2f} | {np.nanmax(stacked[:, column]):.2f} |")
    heading = max(row["heading_error_deg"] for row in all_rows)
    lines += ["", f"Heading (369 convention, from the hip joints) vs the source's: max |difference| over all frames "
                  f"{heading:.3f} deg (must be < 2).", ""]
    kimodo_rotvec = sum(row["rotvec_sum"] for row in kimodo) / sum(row["frames"] for row in kimodo)
    retarget_rotvec = sum(row["rotvec_sum"] for row in all_rows) / sum(row["frames"] for row in all_rows)
    lines += ["## Joint axes: mean local rotation vector (degrees; x left, y up, z forward in the parent's rest frame)",
              "", "A declared axis a quarter or half turn off would show here as a hinge turning about the wrong axis "
              "(the knee must bend about x, the elbow about y). Retarget: every clip above; Kimodo: the 8 clips.", "",
              "| joint | Kimodo | retarget |", "|---|---|---|"]
    for joint in range(1, skeleton.NUM_JOINTS):
        lines.append(f"| {skeleton.JOINT_NAMES[joint]} | {_vector(kimodo_rotvec[joint])} | "
                     f"{_vector(retarget_rotvec[joint])} |")
    lines.append("")
    lines += ["## Left stays left: height range of each hand (m), one-hand gestures", "",
              "| content | clips | LeftHand | RightHand |", "|---|---|---|---|"]
    for content, rows in sorted(by_content.items()):
        if "left-hand" in content or "right-hand" in content:
            lines.append(f"| {content} | {len(rows)} | {_mean(rows, 'left_hand_range_m'):.3f} | "
                         f"{_mean(rows, 'right_hand_range_m'):.3f} |")
    return lines


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--source", default=str(SAMPLE), help="folder of Bandai-Namco BVH files")
    parser.add_argument("--out", default=str(REPO / "bench" / "results" / "retarget_fidelity"),
                        help="output path without suffix (.md and .json are written)")
    args = parser.parse_args(argv)
    rig_map = skeleton_map.load_map(skeleton_map.SHIPPED_DIR / "bandai-namco-2.skeleton-map.json")
    files = sorted(pathlib.Path(args.source).glob("*.bvh"))
    by_content = collections.defaultdict(list)
    start = time.perf_counter()
    for number, path in enumerate(files):
        match = NAME.search(path.name)
        content = match["content"] if match else "other"
        by_content[content].append(measure(path, rig_map))
        if number % 200 == 199:
            print(f"{number + 1}/{len(files)} clips, {time.perf_counter() - start:.0f} s", flush=True)
    seconds = time.perf_counter() - start
    kimodo = kimodo_levels()
    source = "sample" if pathlib.Path(args.source).resolve() == SAMPLE.resolve() else args.source
    lines = summarise(by_content, kimodo, fidelity.mapped_bones(rig_map), seconds, source)
    out = pathlib.Path(args.out)
    out.with_suffix(".md").write_text("\n".join(lines) + "\n")
    arrays = ("angles", "rotvec_sum")
    summary = {content: {key: _mean(rows, key) for key in rows[0] if key not in arrays} | {"clips": len(rows)}
               for content, rows in by_content.items()}
    summary["kimodo"] = {key: _mean(kimodo, key) for key in kimodo[0] if key not in arrays} | {"clips": len(kimodo)}
    out.with_suffix(".json").write_text(json.dumps(summary, indent=1) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
