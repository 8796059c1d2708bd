import os
import subprocess
import sys

import imageio.v2 as imageio
import numpy as np
import pytest

from t2mjax.geometry import constraints
from t2mjax.files import render
from tests.conftest import EXAMPLES, REPO

CLIP = EXAMPLES / "06_root_waypoints"
# imageio-ffmpeg and the import check start child processes (fork + exec); JAX, loaded by other test
# modules, warns about any fork although nothing runs in the child before exec.
pytestmark = pytest.mark.filterwarnings(r"ignore:os\.fork\(\) was called:RuntimeWarning")


@pytest.mark.slow  # a subprocess
def test_rendering_stays_an_optional_extra():
    code = (
        "import sys, t2mjax, t2mjax.geometry.constraints, t2mjax.geometry.metrics, t2mjax.files.render; "
        "loaded = [m for m in ('matplotlib', 'imageio') if m in sys.modules]; "
        "assert not loaded, loaded"
    )
    env = dict(os.environ, PYTHONPATH=str(REPO))
    result = subprocess.run([sys.executable, "-c", code], cwd=REPO, env=env, capture_output=True, text=True)
    assert result.returncode == 0, result.stderr


@pytest.mark.slow  # ffmpeg
def test_mp4_and_gif_of_a_shared_clip(tmp_path):
    joints = np.load(CLIP / "motion.npz")["posed_joints"]
    T = len(joints)
    waypoints = constraints.load_kimodo_constraints(CLIP / "constraints.json", T=T).root2d
    controller = joints[:, 0, [0, 2]] + 0.05  # stands in for a controller rollout
    outs = render.render_clip(joints, waypoints=waypoints, controller_path=controller,
                              out=[tmp_path / "clip.mp4", tmp_path / "clip.gif"], size=256, title="06")
    assert [o.name for o in outs] == ["clip.mp4", "clip.gif"]
    for out in outs:
        assert out.stat().st_size > 1000
    with imageio.get_reader(outs[0]) as reader:
        assert reader.count_frames() == T
        assert reader.get_data(0).shape == (256, 256, 3)
    gif = np.asarray(imageio.mimread(outs[1], memtest=False))
    assert gif.shape[:3] == (T, 256, 256)
    assert np.abs(gif[0].astype(int) - gif[-1].astype(int)).max() > 0  # it animates


def test_side_view_from_padded_waypoint_arrays(tmp_path):
    joints = np.load(CLIP / "motion.npz")["posed_joints"][:20]
    padded = constraints.from_waypoints([(0, 0.0, 0.0), (19, 0.2, 0.3)]).to_arrays(20, max_waypoints=4)
    (out,) = render.render_clip(joints, waypoints=padded, out=tmp_path / "side.gif", view="side", size=128, fps=15)
    assert len(imageio.mimread(out)) == 20


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"view": "front"}, r"view: must be one of \('top', 'side'\)"),
        ({"out": "clip.avi"}, r"out: .*clip.avi must end in one of \('.mp4', '.gif'\)"),
        ({"size": 100}, r"size: must be an integer multiple of 16"),
        ({"fps": 0}, r"fps: must be a positive number"),
        ({"path": np.zeros((5, 2))}, r"path: expected shape \(20, 2\)"),
        ({"controller_path": np.zeros((5, 3))}, r"controller_path: expected shape \(N, 2\)"),
        ({"waypoints": np.zeros((2, 2))}, r"waypoints: expected shape \(K, 3\)"),
        ({"joints": np.zeros((20, 29, 3))}, r"joints: expected shape \(T, 30, 3\)"),
        ({"joints": np.full((20, 30, 3), np.nan)}, r"joints: values must be finite"),
    ],
)
def test_bad_input_writes_nothing(tmp_path, kwargs, message):
    arguments = {"joints": np.zeros((20, 30, 3)), "out": "clip.gif"} | kwargs
    arguments["out"] = tmp_path / arguments["out"]
    with pytest.raises(ValueError, match=message):
        render.render_clip(**arguments)
    assert list(tmp_path.iterdir()) == []


def test_render_clip_file_reads_features_and_overlays(tmp_path):
    import jax.numpy as jnp

    from t2mjax.geometry import motion

    joints = np.load(CLIP / "motion.npz")["posed_joints"][:12]
    ground = joints[:, 0] * [1.0, 0.0, 1.0]
    features = np.zeros((12, motion.NUM_FEATURES), np.float32)
    features[:, motion.ROOT] = joints[:, 0]
    features[:, motion.LOCAL_POSITIONS] = (joints - ground[:, None]).reshape(12, -1)
    np.testing.assert_allclose(motion.features_to_joints(jnp.asarray(features)), joints, atol=1e-6, rtol=0)
    waypoints, mask = constraints.from_waypoints([(3, 0.0, 0.1)]).to_arrays(12, max_waypoints=2)
    clip = tmp_path / "clip.npz"
    np.savez(clip, features=features, waypoints=waypoints, waypoint_mask=mask, controller_path=ground[:, [0, 2]])
    (out,) = render.render_clip_file(clip, size=128)
    assert out == tmp_path / "clip.mp4"
    with imageio.get_reader(out) as reader:
        assert reader.count_frames() == 12
    np.savez(tmp_path / "empty.npz", other=np.zeros(3))
    with pytest.raises(ValueError, match=r"clip: .*empty.npz holds none of \('joints', 'posed_joints', 'features'\)"):
        render.render_clip_file(tmp_path / "empty.npz", gif=tmp_path / "x.gif")


def bone_pixels(frame, colour, legend_corner=0.7):
    """Boolean mask of the pixels drawn in a bone colour, outside the legend's top-right corner."""
    rgb = np.array(matplotlib_colour(colour)) * 255
    near = np.abs(frame.astype(float) - rgb).max(-1) < 40
    size = frame.shape[0]
    near[: int(0.35 * size), int(legend_corner * size):] = False
    return near


def matplotlib_colour(name):
    from matplotlib.colors import to_rgb

    return to_rgb(name)


@pytest.mark.slow
def test_the_side_view_shows_the_body_large_centred_and_both_legs(tmp_path):
    joints = np.load(CLIP / "motion.npz")["posed_joints"]
    size = 256
    frames = list(render.iter_frames(joints, size=size))
    assert len(frames) == len(joints)
    for t in (0, len(joints) // 2, len(joints) - 1):
        left, right = (bone_pixels(frames[t], render.BONE_COLOURS[side]) for side in ("Left", "Right"))
        assert left.sum() > 50 and right.sum() > 50, t  # both sides drawn, so the legs can be told apart
        rows, columns = np.nonzero(left | right)
        assert rows.max() - rows.min() > 0.4 * size, (t, rows.min(), rows.max())
        assert abs((columns.min() + columns.max()) / 2 - size / 2) < 0.15 * size, (t, columns.min(), columns.max())


@pytest.mark.slow
def test_the_top_view_is_still_one_option_away(tmp_path):
    from t2mjax import cli
    from t2mjax.files import video

    joints = np.load(CLIP / "motion.npz")["posed_joints"][:30]
    clip = tmp_path / "clip.npz"
    np.savez(clip, joints=joints, fps=np.float32(30))
    assert cli.main(["render", str(clip), "--view", "top", "--mp4", str(tmp_path / "top.mp4")]) == 0
    assert cli.main(["render", str(clip), "--mp4", str(tmp_path / "side.mp4")]) == 0
    assert video.count_frames(tmp_path / "top.mp4") == video.count_frames(tmp_path / "side.mp4") == 30
    top = next(render.iter_frames(joints, view="top", title=clip.stem)).astype(float)
    side = next(render.iter_frames(joints, view="side", title=clip.stem)).astype(float)
    for name, drawn, other in (("top", top, side), ("side", side, top)):
        with imageio.get_reader(tmp_path / f"{name}.mp4") as reader:
            decoded = reader.get_data(0).astype(float)
        # H.264 is lossy: each file is close to its own view's frame and far from the other view's.
        assert np.abs(decoded - drawn).mean() < 3.0 < np.abs(decoded - other).mean(), name


def test_a_png_is_a_frame_of_the_same_renderer(tmp_path):
    from PIL import Image

    joints = np.load(CLIP / "motion.npz")["posed_joints"][:10]
    clip = tmp_path / "clip.npz"
    np.savez(clip, joints=joints, caption=np.str_("a person walks"))
    (png,) = render.render_clip_file(clip, png=tmp_path / "frame.png", frame=4, size=128)
    assert png == tmp_path / "frame.png" and sorted(p.name for p in tmp_path.iterdir()) == ["clip.npz", "frame.png"]
    drawn = list(render.iter_frames(joints, size=128, title="a person walks"))[4]
    np.testing.assert_array_equal(np.asarray(Image.open(png).convert("RGB")), drawn)  # png is lossless
    for frame, message in ((10, r"frame: must be an integer in \[0, 9\]"), (-1, r"frame: must be an integer")):
        with pytest.raises(ValueError, match=message):
            render.render_clip_file(clip, png=tmp_path / "bad.png", frame=frame, size=128)
    assert not (tmp_path / "bad.png").exists()
