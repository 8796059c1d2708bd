"""End to end on the tiny synthetic bundle: `t2mjax convert` (in the fixture), `t2mjax generate`, `t2mjax batch`.

The weights are random, so nothing here judges motion quality; what is checked is the plumbing: shapes, the
root on the controller's path (against a direct controller.rollout), the mp4, and the BVH.
"""

import json
import os

import imageio.v2 as imageio
import jax.numpy as jnp
import numpy as np
import pytest

from t2mjax.files import bvh
from t2mjax import cli, controller
from t2mjax.text import clip, tokenizer
from t2mjax.geometry import constraints, kinematics, motion, skeleton
from t2mjax.runtime.engine import Engine

# Slow tier: convert, generate and batch end to end.
pytestmark = pytest.mark.slow

CAPTION = "a neutral paced forward walk from start to finish"
WAYPOINTS = "0,0,0;100,1.5,4;199,0,8"
FRAMES = 200
BVH_MATCH_M = 1e-3  # the 1 mm


def test_convert_logged_root_mode_and_wrote_a_bundle(tiny_bundle):
    assert "root mode: absolute" in tiny_bundle["convert_output"]
    assert "NOT verified" in tiny_bundle["convert_output"]
    with open(os.path.join(tiny_bundle["bundle"], "manifest.json")) as stream:
        manifest = json.load(stream)
    assert manifest["layout"] == {"root_mode": "absolute", "face_sign": -1.0, "fps": 30.0}
    assert set(manifest["components"]) == {"clip", "vq", "gpt", "controller"}
    assert manifest["sources"]["vq"]["file"] == "vqvae.pth"


def test_convert_refuses_unpublished_md5_without_the_flag(tiny_bundle, tmp_path, capsys):
    code = cli.main(["convert", "--assets", tiny_bundle["assets"], "--clip", tiny_bundle["clip"],
                     "--out", str(tmp_path / "b")])
    assert code == 1
    assert "md5 is" in capsys.readouterr().err
    assert not (tmp_path / "b").exists()


def test_generate_cli_npz_mp4_bvh(tiny_bundle, tmp_path):
    out, mp4, bvh_path = tmp_path / "clip.npz", tmp_path / "clip.mp4", tmp_path / "clip.bvh"
    code = cli.main(["generate", "--bundle", tiny_bundle["bundle"], "--caption", CAPTION, "--waypoints", WAYPOINTS,
                     "--frames", str(FRAMES), "--seed", "0", "--out", str(out), "--mp4", str(mp4), "--bvh", str(bvh_path)])
    assert code == 0
    data = np.load(out)
    features, joints, valid = data["features"], data["joints"], int(data["valid_len"])
    assert features.shape == (FRAMES, motion.NUM_FEATURES) and features.dtype == np.float32
    assert joints.shape == (FRAMES, 30, 3)
    assert 1 <= valid <= FRAMES
    assert str(data["caption"]) == CAPTION
    np.testing.assert_array_equal(data["waypoints"], [[0, 0, 0], [100, 1.5, 4], [199, 0, 8]])

    # The controller alone, called directly: the clip's root must sit on its path.
    engine = Engine.load(tiny_bundle["bundle"])
    cfg = engine.configs["controller"]
    feature = clip.encode_text(engine.bundle.variables("clip"), engine.configs["clip"], tokenizer.tokenize([CAPTION]))
    rows, mask = constraints.parse_waypoints(WAYPOINTS).to_arrays(FRAMES, 3)
    P = controller.rollout(engine.bundle.variables("controller"), cfg, feature, rows[None], mask[None], FRAMES).P[:, :FRAMES]
    np.testing.assert_allclose(data["controller_path"], P[0], atol=1e-5, rtol=0)
    np.testing.assert_allclose(features[:valid, [0, 2]], P[0, :valid], atol=1e-5, rtol=0)
    np.testing.assert_allclose(joints, np.asarray(motion.features_to_joints(jnp.asarray(features))), atol=1e-5, rtol=0)

    reader = imageio.get_reader(mp4)
    assert sum(1 for _ in reader) == FRAMES
    reader.close()

    # Generated positions and rot6d disagree (random weights predict them separately), so the BVH holds the
    # pose its rotations define on the rest skeleton, rooted at the generated pelvis: compare against that.
    read_joints, _, names, _, fps = bvh.read_bvh(bvh_path)
    rotations = np.asarray(motion.global_rotations(jnp.asarray(features)), np.float64)
    expected = np.asarray(kinematics.joints_from_rotations(rotations, joints[:, 0].astype(np.float64),
                                                           skeleton.rest_joints()))
    assert read_joints.shape == (FRAMES, 30, 3) and fps == 30.0
    assert np.abs(read_joints - expected).max() < BVH_MATCH_M
    np.testing.assert_allclose(read_joints[:, 0], joints[:, 0], atol=1e-5, rtol=0)


def test_batch_cli_writes_one_clip_per_job(tiny_bundle, tmp_path):
    jobs = tmp_path / "jobs.jsonl"
    lines = [{"caption": "a person walks", "waypoints": "0,0,0;149,1,3", "frames": 150, "name": "walk"},
             {"caption": "a person jogs", "waypoints": [[0, 0, 0], [60, 2, 0], [199, 2, 5]], "frames": 200},
             {"caption": "a person turns", "frames": 180, "name": "turn"},
             {"caption": "a person walks", "waypoints": "10,0.5,0.5", "frames": 256, "name": "long"}]
    jobs.write_text("\n".join(json.dumps(line) for line in lines) + "\n")
    code = cli.main(["batch", str(jobs), "--bundle", tiny_bundle["bundle"], "--out", str(tmp_path / "out")])
    assert code == 0
    for name, frames in (("walk", 150), ("job00001", 200), ("turn", 180), ("long", 256)):
        data = np.load(tmp_path / "out" / f"{name}.npz")
        assert data["features"].shape == (frames, motion.NUM_FEATURES)
        valid = int(data["valid_len"])
        np.testing.assert_allclose(data["features"][:valid, [0, 2]], data["controller_path"][:valid], atol=1e-5, rtol=0)
    # a rerun finds every job complete and redoes nothing
    stamps = {path.name: path.stat().st_mtime_ns for path in (tmp_path / "out").iterdir()}
    assert cli.main(["batch", str(jobs), "--bundle", tiny_bundle["bundle"], "--out", str(tmp_path / "out")]) == 0
    assert {path.name: path.stat().st_mtime_ns for path in (tmp_path / "out").iterdir()} == stamps
