"""docs/retarget.png: one Bandai-Namco clip of each content, the source skeleton beside its SOMA-30 retarget.

Side view (the character faces right), left limbs blue, right limbs red, one frame per clip: the highest hand
for gestures, the widest stride for locomotion. Reads the archive in ../shared/data/bandai-namco-2/ (or any
folder of its BVH files) and takes the normal style's first take of each content.

    .venv/bin/python scripts/retarget_picture.py [--source ARCHIVE_OR_FOLDER] [--out docs/retarget.png]
"""

import argparse
import pathlib
import tarfile
import tempfile

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from t2mjax.files import bvh  # noqa: E402
from t2mjax.geometry import motion, skeleton
from t2mjax.data.retarget import skeleton_map, transfer  # noqa: E402

REPO = pathlib.Path(__file__).resolve().parents[1]
ARCHIVE = REPO.parent / "shared" / "data" / "bandai-namco-2" / "Bandai-Namco-Research-Motiondataset-2.tar.xz"
CONTENTS = ("walk", "walk-turn-left", "walk-turn-right", "run", "wave-both-hands", "wave-left-hand",
            "wave-right-hand", "raise-up-both-hands", "raise-up-left-hand", "raise-up-right-hand")
FILE = "dataset-2_{content}_normal_001.bvh"
GAP = 0.55  # m between the source and the retarget in the picture
COLOURS = {"left": "tab:blue", "right": "tab:red", "centre": "0.25"}


def _clip_files(source, folder):
    """{content: path} of the chosen take per content, extracted into `folder` when source is the archive."""
    source = pathlib.Path(source)
    wanted = {FILE.format(content=c): c for c in CONTENTS}
    if source.is_dir():
        return {content: source / name for name, content in wanted.items()}
    found = {}
    with tarfile.open(source) as archive:
        for member in archive:
            name = pathlib.PurePosixPath(member.name).name
            if name in wanted:
                (folder / name).write_bytes(archive.extractfile(member).read())
                found[wanted[name]] = folder / name
                if len(found) == len(wanted):
                    break
    return found


def _side(name):
    if name.startswith("Left") or name.endswith("_L"):
        return "left"
    if name.startswith("Right") or name.endswith("_R"):
        return "right"
    return "centre"


def _key_frame(content, joints):
    if "hand" in content:
        hands = joints[:, [skeleton.JOINT_INDEX["LeftHand"], skeleton.JOINT_INDEX["RightHand"]], 1]
        return int(hands.max(axis=1).argmax())
    feet = joints[:, skeleton.JOINT_INDEX["LeftFoot"]] - joints[:, skeleton.JOINT_INDEX["RightFoot"]]
    return int(np.linalg.norm(feet[:, [0, 2]], axis=-1).argmax())


def _draw(axis, joints, parents, names, facing, shift, skip_root):
    pelvis = joints[0] if not skip_root else joints[1]
    across = (joints - pelvis) @ np.array([facing[0], 0.0, facing[1]])
    for joint, parent in enumerate(parents):
        if parent < 0 or (skip_root and parents[parent] < 0):
            continue
        side = _side(names[joint])
        axis.plot([across[parent] + shift, across[joint] + shift], [joints[parent, 1], joints[joint, 1]],
                  color=COLOURS[side], lw=2.2 if side != "centre" else 2.6, solid_capstyle="round")
    axis.scatter(across + shift, joints[:, 1], s=6, color="k", zorder=3)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--source", default=str(ARCHIVE), help="the dataset's .tar.xz, or a folder of its BVH files")
    parser.add_argument("--out", default=str(REPO / "docs" / "retarget.png"))
    args = parser.parse_args(argv)
    rig_map = skeleton_map.load_map(skeleton_map.SHIPPED_DIR / "bandai-namco-2.skeleton-map.json")
    figure, axes = plt.subplots(2, 5, figsize=(17, 8.2), sharey=True)
    with tempfile.TemporaryDirectory() as folder:
        files = _clip_files(args.source, pathlib.Path(folder))
        for axis, content in zip(axes.ravel(), CONTENTS):
            parsed = bvh.parse_bvh(files[content])
            joints, _ = transfer.retarget(parsed, rig_map)
            source, _ = transfer.source_motion(parsed, rig_map)
            frame = _key_frame(content, joints)
            theta = float(np.asarray(motion.heading_from_joints(joints[frame:frame + 1]))[0])
            facing = np.array([np.sin(theta), np.cos(theta)])
            _draw(axis, source[frame], parsed.parents, parsed.names, facing, -GAP, skip_root=True)
            _draw(axis, joints[frame], skeleton.PARENTS, skeleton.JOINT_NAMES, facing, GAP, skip_root=False)
            axis.axhline(0.0, color="0.6", lw=0.8)
            axis.set_title(f"{content}\n{files[content].name[10:-4]}, frame {frame}", fontsize=10)
            axis.set_xlim(-1.4, 1.4)
            axis.set_ylim(-0.05, 2.25)
            axis.set_aspect("equal")
            axis.set_xticks([-GAP, GAP], ["source", "SOMA-30"])
    figure.suptitle("Bandai-Namco-Research-Motiondataset-2 retargeted onto SOMA-30: side view, facing right; "
                    "left limbs blue, right red (metres; source in its own size)", fontsize=12)
    figure.tight_layout()
    figure.savefig(args.out, dpi=80)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
