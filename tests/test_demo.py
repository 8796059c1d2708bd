"""The viser demo: presets and trajectory shapes (pure), then a live server on 127.0.0.1 driven through its GUI
handles (what a browser does) on the synthetic bundle, and its scene checked node by node.

The synthetic bundle is the session's tiny bundle (tests/conftest.py; the same assets and seed as
t2mjax.demo.synthetic builds), linked into a temporary cache, or the one in $T2MJAX_CACHE when set; its weights
are random, so the checks are about plumbing and geometry, not motion quality.
"""

import json
import math
import os
import urllib.request

import numpy as np
import pytest

from t2mjax.files import bvh
from t2mjax.geometry import skeleton
from t2mjax.demo import presets, scene, session, synthetic

# ---------------------------------------------------------------------- presets (no server)


def test_preset_modes_sample_the_shipped_clip_path():
    path = presets.preset_path()
    assert path.shape == (300, 2)
    # The asset is the 05_root_path clip's root2d targets: it starts near the origin and walks ~10 m along +Z.
    assert np.linalg.norm(path[0]) < 0.2 and 9.0 < path[-1, 1] < 11.0
    expected_counts = {"single": 2, "multi": 4, "small_traj": len(range(0, 200, 30)) + 1,
                       "big_traj": len(range(0, 200, 8)) + 1, "full_traj": 200}
    for mode in presets.PRESET_MODES:
        rows = presets.preset_waypoints(mode, 200)
        frames = rows[:, 0].astype(int)
        assert len(rows) == expected_counts[mode], mode
        assert frames[0] == 0 and frames[-1] == 199 and np.all(np.diff(frames) > 0), mode
        np.testing.assert_allclose(rows[:, 1:], path[frames], atol=1e-6, rtol=0)
    # Past the clip's 300 frames the clip's own timing is kept, not stretched.
    assert presets.preset_waypoints("single", 600)[-1, 0] == 299
    with pytest.raises(ValueError, match="mode: unknown preset"):
        presets.preset_waypoints("sparse", 200)


def _fine_arc_length(shape, length, amplitude, z):
    """Arc length from the start to forward position z, from an independent 200k-sample polyline."""
    u = np.linspace(0.0, 1.0, 200_001)
    lateral = {"straight": 0 * u, "curve_left": amplitude * u ** 2, "curve_right": -amplitude * u ** 2,
               "s_curve": amplitude * np.sin(2 * math.pi * u),
               "zigzag": amplitude * (2 / math.pi) * np.arcsin(np.sin(4 * math.pi * u))}[shape]
    forward = length * u
    cumulative = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(lateral), np.diff(forward)))])
    return np.interp(z, forward, cumulative)


@pytest.mark.parametrize("shape", ["straight", "curve_left", "curve_right", "zigzag", "s_curve"])
def test_trajectory_waypoints_equal_arc_length_and_even_frames(shape):
    rows = presets.trajectory_waypoints(shape, 7, 6.0, 1.5, 200)
    np.testing.assert_array_equal(rows[:, 0], np.round(np.linspace(0, 199, 7)))
    arc = _fine_arc_length(shape, 6.0, 1.5, rows[:, 2])
    np.testing.assert_allclose(np.diff(arc), np.full(6, arc[-1] / 6), atol=5e-3, rtol=0)
    np.testing.assert_allclose(rows[0, 1:], [0.0, 0.0], atol=1e-12)
    assert rows[-1, 2] == pytest.approx(6.0)
    assert rows[-1, 1] == pytest.approx({"curve_left": 1.5, "curve_right": -1.5}.get(shape, 0.0), abs=1e-6)


def test_arc90_is_a_left_quarter_circle_of_the_given_length():
    rows = presets.trajectory_waypoints("arc90", 5, math.pi, 0.0, 101)  # radius 2
    np.testing.assert_allclose(np.hypot(rows[:, 1] - 2.0, rows[:, 2]), 2.0, atol=1e-6, rtol=0)
    chords = np.linalg.norm(np.diff(rows[:, 1:], axis=0), axis=1)
    np.testing.assert_allclose(chords, chords[0], atol=1e-4, rtol=0)  # equal arcs have equal chords
    np.testing.assert_allclose(rows[-1, 1:], [2.0, 2.0], atol=1e-6, rtol=0)
    np.testing.assert_array_equal(rows[:, 0], [0, 25, 50, 75, 100])


def test_trajectory_builder_rejects_bad_input():
    with pytest.raises(ValueError, match=r"num_waypoints: must be an integer in \[2, T\] = \[2, 20\]"):
        presets.trajectory_waypoints("straight", 21, 5.0, 0.0, 20)
    with pytest.raises(ValueError, match="shape: unknown trajectory shape"):
        presets.trajectory_waypoints("circle", 4, 5.0, 0.0, 20)
    with pytest.raises(ValueError, match="length: must be > 0"):
        presets.trajectory_waypoints("straight", 4, 0.0, 0.0, 20)


def test_ground_hit():
    assert scene.ground_hit((1.0, 2.0, 3.0), (0.0, -1.0, 1.0)) == pytest.approx((1.0, 5.0))
    assert scene.ground_hit((0.0, 2.0, 0.0), (0.0, 1.0, 0.0)) is None  # pointing at the sky
    assert scene.ground_hit((0.0, 2.0, 0.0), (1.0, 0.0, 0.0)) is None  # parallel to the ground


def test_cli_demo_needs_no_bundle_and_defaults_to_port_8081(monkeypatch):
    from t2mjax import cli

    monkeypatch.delenv(cli.BUNDLE_ENV, raising=False)
    args = cli.parse_args(["demo"])
    assert (args.bundle, args.host, args.port) == (None, "127.0.0.1", 8081)
    assert args.run is cli.run_demo


# ---------------------------------------------------------------------- the live server


@pytest.fixture(scope="module")
def app(tmp_path_factory, tiny_bundle):
    from t2mjax.demo import server

    cache = os.environ.get(synthetic.CACHE_ENV)
    if not cache:  # no bundle given: the demo finds its synthetic bundle in the cache, already built
        cache = tmp_path_factory.mktemp("t2mjax-cache")
        os.symlink(tiny_bundle["bundle"], cache / synthetic.BUNDLE_NAME)
    demo = server.start(None, host="127.0.0.1", port=0, export_dir=tmp_path_factory.mktemp("exports"),
                        verbose=False, cache=cache)
    try:
        yield demo
    finally:
        server.stop(demo)


def _nodes(app, prefix):
    return sorted(name for name in app.server.scene._handle_from_node_name if name.startswith(prefix))


def _spheres(app):
    return [(tuple(s.position), tuple(s.color)) for s in app.view.waypoint_spheres]


@pytest.mark.slow
def test_page_is_served_on_loopback_and_says_synthetic(app):
    port = app.server.get_port()
    with urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=10) as response:
        assert response.status == 200 and b"<html" in response.read().lower()
    assert app.engine.synthetic
    assert synthetic.NOTICE in app.banner.content


@pytest.mark.slow
def test_waypoints_through_the_gui(app):
    app.frames_slider.value = 40
    app.preset_mode.value = "small_traj"
    app.load_preset_button.value = True  # what a click does
    preset = presets.preset_waypoints("small_traj", 40)
    np.testing.assert_allclose(app.waypoint_rows(), preset, atol=1e-6, rtol=0)
    assert _nodes(app, "/waypoints/") == [f"/waypoints/{i}" for i in range(len(preset))]
    for (position, colour), row in zip(_spheres(app), preset):
        assert colour == scene.PRESET_RED
        np.testing.assert_allclose([position[0], position[2]], row[1:], atol=1e-6, rtol=0)

    assert app.ground_click((0.5, 4.0, 0.0), (0.0, -2.0, 1.0)) == pytest.approx((0.5, 2.0))
    assert (app.x_input.value, app.z_input.value) == (0.5, 2.0)
    app.frame_input.value = 20
    app.add_button.value = True
    assert len(app.waypoints) == len(preset) + 1
    added = [s for s in _spheres(app) if s[1] == scene.MANUAL_GREEN]
    assert len(added) == 1 and added[0][0][0] == pytest.approx(0.5) and added[0][0][2] == pytest.approx(2.0)

    app.frame_input.value = 20  # the same frame again: refused, shown, nothing changes
    app.add_button.value = True
    assert "error" in app.status.content and "frame 20" in app.status.content
    assert len(app.waypoints) == len(preset) + 1
    with pytest.raises(ValueError, match=r"frame: 45 is outside \[0, T-1\] = \[0, 39\]"):
        app.add_waypoint(45, 0.0, 0.0)

    app.waypoint_list.value = next(o for o in app.waypoint_list.options if "[manual]" in o)
    app.remove_button.value = True
    np.testing.assert_allclose(app.waypoint_rows(), preset, atol=1e-6, rtol=0)
    assert all(colour == scene.PRESET_RED for _, colour in _spheres(app))

    app.shape_choice.value = "curve_left"
    app.count_input.value = 5
    app.length_input.value = 2.0
    app.amplitude_input.value = 0.5
    app.build_button.value = True
    built = presets.trajectory_waypoints("curve_left", 5, 2.0, 0.5, 40)
    np.testing.assert_allclose(app.waypoint_rows(), built, atol=1e-9, rtol=0)
    assert [colour for _, colour in _spheres(app)] == [scene.MANUAL_GREEN] * 5
    assert len(_nodes(app, "/waypoints/")) == 5


def _check_skeleton(app, frame):
    joints = app.clip.joints[frame]
    assert _nodes(app, "/skeleton/") == ["/skeleton/bones", "/skeleton/joints"]
    bones = app.view.bones.points
    assert bones.shape == (len(skeleton.PARENTS) - 1, 2, 3) and app.view.joints.points.shape == (30, 3)
    children = [j for j, parent in enumerate(skeleton.PARENTS) if parent >= 0]
    np.testing.assert_allclose(bones[:, 0], joints[children], atol=1e-6, rtol=0)
    np.testing.assert_allclose(bones[:, 1], joints[[skeleton.PARENTS[j] for j in children]], atol=1e-6, rtol=0)
    np.testing.assert_allclose(app.view.joints.points, joints, atol=1e-6, rtol=0)


def _forty_frame_curve(app):
    """Each generating test sets the GUI state it needs itself (40 frames, a 5-waypoint curve, constraints on), so
    that it passes alone and in any order, not only after test_waypoints_through_the_gui."""
    app.no_constraints.value = False
    app.frames_slider.value = 40
    app.build_trajectory("curve_left", 5, 2.0, 0.5)


def _generated_clip(app):
    _forty_frame_curve(app)
    app.seed_input.value = 3
    return app.generate()


@pytest.mark.slow
def test_generate_scrub_continue_export(app):
    _forty_frame_curve(app)
    assert len(app.waypoints) == 5
    app.seed_input.value = 3
    app.generate_button.value = True
    assert "generated 40 frames" in app.status.content, app.status.content
    clip = app.clip
    assert clip.features.shape == (40, 369) and clip.joints.shape == (40, 30, 3)
    assert clip.path_kind == session.PATH_CONTROLLER
    # The controller starts on the frame-0 waypoint.
    np.testing.assert_allclose(clip.path[0], app.waypoint_rows()[0, 1:], atol=1e-5, rtol=0)

    path = app.view.path
    assert _nodes(app, "/path") == ["/path"] and tuple(path.colors) == scene.PATH_COLOURS["controller"]
    assert path.points.shape == (39, 2, 3)
    drawn_length = np.linalg.norm(path.points[:, 1] - path.points[:, 0], axis=1).sum()
    assert drawn_length == pytest.approx(np.linalg.norm(np.diff(clip.path, axis=0), axis=1).sum(), rel=1e-5)
    np.testing.assert_allclose(path.points[:, 0, [0, 2]], clip.path[:-1], atol=1e-6, rtol=0)

    _check_skeleton(app, 0)
    app.frame_slider.value = 17  # scrubbing
    _check_skeleton(app, 17)
    assert app.set_frame(500) == 39
    _check_skeleton(app, 39)

    # Continue from frame 25 with a new caption (free text) and a new path.
    app.frame_slider.value = 25
    app.caption_choice.value = "(free text below)"
    app.free_text.value = "A person jogs forward at a steady pace."
    app.build_trajectory("straight", 4, 3.0, 0.0)
    app.continue_button.value = True
    assert "continued from frame 25" in app.status.content, app.status.content
    joined = app.clip
    assert joined.num_frames == 40 and [s.start for s in joined.segments] == [0, 25]
    assert joined.segments[1].caption == "A person jogs forward at a steady pace."
    np.testing.assert_array_equal(joined.features[:25], clip.features[:25])
    np.testing.assert_allclose(joined.path[25], clip.features[25, [0, 2]], atol=1e-5, rtol=0)  # starts where it stood
    # Engine.continue_clip: the body goes on from the body frame it was showing, the tokens it had consumed kept
    continued, before = joined.engine_clip, clip.engine_clip
    assert joined.engine_start == 0 and continued.tau[25] == pytest.approx(float(before.tau[25]), abs=1e-3)
    consumed = int(math.ceil(float(before.tau[25]) / 4))
    np.testing.assert_array_equal(continued.tokens[:consumed], before.tokens[:consumed])
    assert continued.head[25] == pytest.approx(float(before.head[25]), abs=1e-6)
    assert any("do not steer" in note for note in joined.notes)  # waypoints up to frame 25 are reported
    assert app.frame_slider.value == 25
    _check_skeleton(app, 25)

    npz = app.export("npz")
    with np.load(npz) as data:
        np.testing.assert_array_equal(data["joints"], joined.joints)
        assert [s["start"] for s in json.loads(str(data["segments"]))] == [0, 25]
    joints, _, names, parents, fps = bvh.read_bvh(app.export("bvh"))
    assert joints.shape == (40, 30, 3) and tuple(parents) == skeleton.PARENTS and fps == pytest.approx(30.0)
    import imageio.v2 as imageio

    with imageio.get_reader(app.export("mp4")) as reader:
        assert sum(1 for _ in reader) == 40


@pytest.mark.slow
def test_no_constraints_uses_the_model_path(app):
    _forty_frame_curve(app)
    app.no_constraints.value = True
    try:
        clip = app.generate()
        assert clip.path_kind == session.PATH_MODEL and 2 <= clip.num_frames <= 40  # its own END, capped at 40
        frame = clip.num_frames // 2
        app.set_frame(frame)
        app.seed_input.value = 4
        joined = app.continue_from_current()  # free continuation: turned and shifted onto frame `frame`
    finally:
        app.no_constraints.value = False
    assert [(s.start, s.free) for s in joined.segments] == [(0, True), (frame, True)]
    np.testing.assert_array_equal(joined.features[:frame], clip.features[:frame])
    np.testing.assert_allclose(joined.features[frame, [0, 2]], clip.features[frame, [0, 2]], atol=1e-5, rtol=0)
    assert joined.path_kind == session.PATH_MODEL
    np.testing.assert_allclose(joined.path, joined.features[:, [0, 2]], atol=0, rtol=0)
    assert tuple(app.view.path.colors) == scene.PATH_COLOURS["model"]
    assert app.view.path.points.shape == (joined.num_frames - 1, 2, 3)
    _check_skeleton(app, frame)
    assert _nodes(app, "/waypoints/") == [f"/waypoints/{i}" for i in range(len(app.waypoints))]  # still shown

    # With a path again from a free frame (no engine clip to continue): a fresh engine clip starts where it stands.
    rows = np.array([[frame + 10, 0.5, 1.0], [39, 0.0, 2.0]])
    steered = app.engine.continue_from(joined, frame, "A person walks.", rows, 40, seed=5)
    assert steered.path_kind == session.PATH_MIXED and steered.engine_start == frame
    np.testing.assert_array_equal(steered.features[:frame], clip.features[:frame])
    np.testing.assert_allclose(steered.path[frame], clip.features[frame, [0, 2]], atol=1e-5, rtol=0)
    np.testing.assert_allclose(steered.waypoints, rows, atol=0, rtol=0)


@pytest.mark.slow
def test_align_to_puts_frame_zero_at_the_given_root_and_heading(app):
    from t2mjax.geometry import motion

    features = _generated_clip(app).features
    aligned = session.align_to(features, (2.0, -3.0), 1.0)
    np.testing.assert_allclose(aligned[0, [0, 2]], [2.0, -3.0], atol=1e-5, rtol=0)
    heading = np.asarray(motion.heading_angle(aligned))
    assert math.remainder(float(heading[0]) - 1.0, 2 * math.pi) == pytest.approx(0.0, abs=1e-5)
    # A rigid turn and shift: heights, the distance walked and the turns between frames are kept.
    np.testing.assert_allclose(aligned[:, 1], features[:, 1], atol=1e-5, rtol=0)
    steps = lambda f: np.linalg.norm(np.diff(f[:, [0, 2]], axis=0), axis=1)  # noqa: E731
    np.testing.assert_allclose(steps(aligned), steps(features), atol=1e-5, rtol=0)
    turns = lambda f: np.diff(np.asarray(motion.heading_angle(f)))  # noqa: E731
    np.testing.assert_allclose(np.remainder(turns(aligned) - turns(features) + np.pi, 2 * np.pi) - np.pi, 0.0,
                               atol=1e-5, rtol=0)


@pytest.mark.slow
def test_autoplay_advances_the_frame(app):
    import time

    assert _generated_clip(app).num_frames >= 2
    app.set_frame(0)
    app.autoplay.value = True
    try:
        deadline = time.time() + 5.0
        while app.frame_slider.value == 0 and time.time() < deadline:
            time.sleep(0.05)
    finally:
        app.autoplay.value = False
    # The player thread may be inside one advance (slider set, skeleton not yet redrawn): let it finish.
    time.sleep(3.0 / app.engine.fps)
    assert app.frame_slider.value != 0
    _check_skeleton(app, int(app.frame_slider.value))


@pytest.mark.slow
def test_a_second_server_stops_within_bounded_time(app):
    import socket
    import time

    from t2mjax.demo import server

    other = server.start(engine=app.engine, label="shared engine", host="127.0.0.1", port=0, verbose=False)
    port = other.server.get_port()
    assert port != app.server.get_port()
    with socket.create_connection(("127.0.0.1", port), timeout=5):
        pass
    started = time.time()
    server.stop(other)
    assert time.time() - started < 10.0 and not other._player.is_alive()
    with pytest.raises(OSError):
        socket.create_connection(("127.0.0.1", port), timeout=2).close()


class _ShortHorizon(session.DemoEngine):
    """The same engine with a 24-frame horizon per call, so that a 40-frame clip takes two segments."""

    segment_frames = 24


@pytest.mark.slow
def test_clips_longer_than_the_engine_horizon_are_chained(app):
    short = _ShortHorizon(app.engine.engine, synthetic=True)
    rows = presets.trajectory_waypoints("straight", 5, 2.0, 0.0, 40)  # frames 0, 10, 20, 29, 39
    clip = short.generate("A person is walking forward at a steady pace.", rows, 40, seed=1)
    assert clip.num_frames == 40 and [s.start for s in clip.segments] == [0, 23]
    # The second segment starts where the first stands at frame 23 and is steered by the waypoints after it.
    first = app.engine.generate("A person is walking forward at a steady pace.", rows[rows[:, 0] < 24], 24, seed=1)
    np.testing.assert_array_equal(clip.features[:23], first.features[:23])
    np.testing.assert_allclose(clip.path[23], first.features[23, [0, 2]], atol=1e-5, rtol=0)
    np.testing.assert_allclose(clip.waypoints, rows, atol=1e-9, rtol=0)
    with pytest.raises(ValueError, match=r"waypoints: frame 45 is outside \[0, T-1\] = \[0, 39\] \(max frames 40\)"):
        short.generate("A person is walking forward.", [[45, 0.0, 1.0]], 40, seed=1)
    with pytest.raises(ValueError, match=r"waypoints: frame 45 is outside"):
        short.continue_from(clip, 10, "A person is walking forward.", [[45, 0.0, 1.0]], 40, seed=1)
    with pytest.raises(ValueError, match=r"frame: must be an integer in \[0, 39\]"):
        short.continue_from(clip, 40, "A person is walking forward.", rows, 40, seed=1)
