"""Side-view animations of a few benchmark cases: ground truth beside each system, same caption and path.

Axis letters: T frames, J joints.

One gif per case: a row of panels (render.iter_frames, the side view's chase camera, the case's waypoints drawn), the first panel
the ground truth, then one per system variant; the first GIF_SECONDS of the case at every other frame, so a
gif stays small. Needs the render extra (matplotlib, imageio), like `t2mjax render`.
"""

import pathlib

import numpy as np

from t2mjax.geometry import motion
from t2mjax.files import render

GIF_SECONDS = 4.0
FRAME_STEP = 2  # every other frame: 15 fps
PANEL = 192  # pixels, a multiple of 16


def pick_cases(cases, case_labels, count):
    """Ids of `count` cases of different content labels (the first case of each, in case order)."""
    chosen, seen = [], set()
    for case in cases:
        content = case_labels[case.clip][0]
        if content not in seen and len(chosen) < count:
            chosen.append(case.id)
            seen.add(content)
    return chosen


def write_grid(out_dir, case, clips_by_variant, fps=30.0):
    """OUT_DIR/<case id>.gif from {variant: features [T, 369]} (ground truth first); returns its path."""
    import imageio.v2 as imageio

    frames = int(min(GIF_SECONDS * fps, case.frames))
    panels = []
    for variant, features in clips_by_variant.items():
        features = np.asarray(features)[:frames]
        joints = np.asarray(motion.features_to_joints(features))
        waypoints = np.array([(c.frame, *c.value) for c in case.constraints if c.frame < frames], np.float32)
        panels.append(list(render.iter_frames(joints, waypoints=waypoints.reshape(-1, 3), view="side", size=PANEL,
                                              title=variant, fps=fps))[::FRAME_STEP])
    length = min(len(panel) for panel in panels)
    out = pathlib.Path(out_dir) / f"{case.id}.gif"
    out.parent.mkdir(parents=True, exist_ok=True)
    imageio.mimsave(out, [np.concatenate([panel[t] for panel in panels], axis=1) for t in range(length)],
                    duration=1000.0 * FRAME_STEP / fps, loop=0)
    return out
