"""The demo's GUI and state. Every control calls a plain method of DemoApp (add_waypoint, load_preset,
build_trajectory, generate, continue_from_current, set_frame, export, ...), so tests drive the app without a
browser, either through those methods or by assigning the GUI handles' values as a browser would.

Axis letters: T frames, K waypoints. Waypoint rows are (frame, x, z) in frames and metres.

Waypoints come from three places and are kept in one list: a preset (red) or the trajectory builder and
manual clicks (green). Loading a preset or building a trajectory replaces the list; "+ add waypoint" appends.
Errors (a frame outside [0, T-1], two targets for one frame, ...) are shown in the status line and raised
again to a caller that is not the GUI.
"""

import dataclasses
import pathlib
import threading
import time

import numpy as np

from t2mjax.demo import presets, scene, session
from t2mjax.geometry import constraints

FREE_TEXT = "(free text below)"
SOURCE_PRESET = "preset"
SOURCE_MANUAL = "manual"
SOURCE_COLOURS = {SOURCE_PRESET: scene.PRESET_RED, SOURCE_MANUAL: scene.MANUAL_GREEN}
MIN_FRAMES, MAX_FRAMES, DEFAULT_FRAMES = 20, 600, 200
NO_WAYPOINTS = "(no waypoints)"


@dataclasses.dataclass(frozen=True)
class Waypoint:
    """A root target (the library's record, so the demo checks it by the engine's rules) and where it came from
    (SOURCE_PRESET or SOURCE_MANUAL)."""

    target: constraints.Constraint
    source: str

    @classmethod
    def at(cls, frame, x, z, source):
        target = constraints.Constraint(int(frame), constraints.JOINT_ROOT_XZ, constraints.ROOT_XZ, (x, z))
        return cls(target, source)

    @property
    def frame(self):
        return self.target.frame

    @property
    def x(self):
        return self.target.value[0]

    @property
    def z(self):
        return self.target.value[1]

    def label(self, index):
        return f"{index}: frame {self.frame} at ({self.x:.2f}, {self.z:.2f}) [{self.source}]"


class DemoApp:
    """The GUI of one viser server bound to a session.DemoEngine."""

    def __init__(self, server, demo_engine, bundle_label, export_dir="t2mjax-demo-exports", stream=False):
        self.server = server
        self._stream_initial = bool(stream)
        self.streamed = 0  # while a stream runs: frames received so far (autoplay plays up to them); else 0
        self.engine = demo_engine
        self.export_dir = pathlib.Path(export_dir)
        self.waypoints = []
        self.clip = None
        self.last_export = None
        self._lock = threading.RLock()
        self._stop = threading.Event()
        self.view = scene.SceneView(server.scene)
        self._build_gui(bundle_label)
        self.engine.cleanup = bool(self.cleanup_toggle.value)  # the engine follows the box from the start
        server.scene.on_click()(self._on_scene_click)
        self._player = threading.Thread(target=self._play_loop, name="t2mjax-demo-autoplay", daemon=True)
        self._player.start()

    # ------------------------------------------------------------------ GUI layout

    def _build_gui(self, bundle_label):
        gui = self.server.gui
        banner = f"**t2mjax demo** - bundle: `{bundle_label}`"
        if self.engine.synthetic:
            banner += "\n\n<span style='color:#c62828'>**" + session_notice() + "**</span>"
        elif getattr(self.engine, "summary", None):
            banner += "\n\n" + self.engine.summary
        self.banner = gui.add_markdown(banner)
        self.status = gui.add_markdown("Pick a preset or add waypoints, then **generate**.")

        with gui.add_folder("Caption"):
            self.caption_choice = gui.add_dropdown("caption", presets.VALIDATED_CAPTIONS + (FREE_TEXT,),
                                                   initial_value=presets.VALIDATED_CAPTIONS[0])
            self.free_text = gui.add_text("free text", initial_value="")
        with gui.add_folder("Constraints"):
            self.no_constraints = gui.add_checkbox("no constraints (model path)", initial_value=False)
            self.preset_mode = gui.add_dropdown("preset", presets.PRESET_MODES, initial_value="multi")
            self.load_preset_button = gui.add_button("load preset")
        with gui.add_folder("Manual waypoints"):
            gui.add_markdown("Click the ground to fill x, z.")
            self.x_input = gui.add_number("x (m)", initial_value=0.0, step=0.01)
            self.z_input = gui.add_number("z (m)", initial_value=0.0, step=0.01)
            self.frame_input = gui.add_number("frame", initial_value=0, min=0, max=MAX_FRAMES - 1, step=1)
            self.add_button = gui.add_button("+ add waypoint")
            self.waypoint_list = gui.add_dropdown("waypoints", (NO_WAYPOINTS,))
            self.remove_button = gui.add_button("remove selected")
            self.clear_button = gui.add_button("clear all")
        with gui.add_folder("Trajectory builder"):
            self.shape_choice = gui.add_dropdown("shape", presets.TRAJECTORY_SHAPES, initial_value="s_curve")
            self.count_input = gui.add_number("# waypoints", initial_value=6, min=2, max=64, step=1)
            self.length_input = gui.add_number("forward length (m)", initial_value=6.0, min=0.1, max=30.0, step=0.1)
            self.amplitude_input = gui.add_number("lateral amplitude (m)", initial_value=1.0, min=0.0, max=10.0,
                                                  step=0.1)
            self.build_button = gui.add_button("build trajectory")
        with gui.add_folder("Generate"):
            self.frames_slider = gui.add_slider("max frames", min=MIN_FRAMES, max=MAX_FRAMES, step=1,
                                                initial_value=DEFAULT_FRAMES)
            self.seed_input = gui.add_number("seed", initial_value=0, min=0, max=2 ** 31 - 1, step=1)
            self.stream_toggle = gui.add_checkbox("stream (play chunks as they arrive)",
                                                  initial_value=self._stream_initial)
            # A stream cannot wait for the cleanup (docs/STREAMING.md): --stream starts with the box unticked.
            self.cleanup_toggle = gui.add_checkbox("foot cleanup (pin stance feet)",
                                                   initial_value=not self._stream_initial)
            self.generate_button = gui.add_button("generate")
            self.continue_button = gui.add_button("continue from current frame")
            self.refine_button = gui.add_button("refine (path, timing, facing)")
        with gui.add_folder("Playback"):
            self.autoplay = gui.add_checkbox("autoplay", initial_value=False)
            self.frame_slider = gui.add_slider("frame", min=0, max=1, step=1, initial_value=0, disabled=True)
        with gui.add_folder("Export"):
            gui.add_markdown(f"Written to `{self.export_dir.resolve()}` and offered as a download.")
            self.export_buttons = {kind: gui.add_button(f"export {kind}") for kind in session.EXPORT_KINDS}

        self.load_preset_button.on_click(self._guarded(lambda event: self.load_preset()))
        self.add_button.on_click(self._guarded(lambda event: self.add_waypoint()))
        self.remove_button.on_click(self._guarded(lambda event: self.remove_waypoint()))
        self.clear_button.on_click(self._guarded(lambda event: self.clear_waypoints()))
        self.build_button.on_click(self._guarded(lambda event: self.build_trajectory()))
        self.generate_button.on_click(self._guarded(lambda event: self.generate()))
        self.continue_button.on_click(self._guarded(lambda event: self.continue_from_current()))
        self.refine_button.on_click(self._guarded(lambda event: self.refine_current()))
        self.frame_slider.on_update(lambda event: self.view.show_frame(self.frame_slider.value))
        for kind, button in self.export_buttons.items():
            button.on_click(self._guarded(lambda event, kind=kind: self.export(kind, client=event.client)))

    def _guarded(self, action):
        """A GUI callback: errors go to the status line instead of the server log."""
        def callback(event):
            try:
                action(event)
            except (ValueError, FileExistsError, RuntimeError) as error:
                self.say(f"**error:** {error}")
        return callback

    def say(self, text):
        self.status.content = text

    # ------------------------------------------------------------------ caption and limits

    def caption(self):
        if self.caption_choice.value == FREE_TEXT:
            text = self.free_text.value.strip()
            if not text:
                raise ValueError("caption: the free-text caption is empty (type one, or pick a validated caption)")
            return text
        return self.caption_choice.value

    def frames(self):
        return int(self.frames_slider.value)

    # ------------------------------------------------------------------ waypoints

    def waypoint_rows(self):
        """[K, 3] (frame, x, z) sorted by frame."""
        rows = np.array([(w.frame, w.x, w.z) for w in self.waypoints], np.float64).reshape(-1, 3)
        return rows[np.argsort(rows[:, 0], kind="stable")]

    def _set_waypoints(self, waypoints):
        self.waypoints = sorted(waypoints, key=lambda w: w.frame)
        labels = tuple(w.label(i) for i, w in enumerate(self.waypoints)) or (NO_WAYPOINTS,)
        self.waypoint_list.options = labels
        self.waypoint_list.value = labels[-1]
        self.view.show_waypoints([(w.frame, w.x, w.z) for w in self.waypoints],
                                 [SOURCE_COLOURS[w.source] for w in self.waypoints])

    def ground_click(self, ray_origin, ray_direction):
        """Fill x, z from where a click ray meets the ground; returns (x, z), or None off the ground."""
        hit = scene.ground_hit(ray_origin, ray_direction)
        if hit is not None:
            self.x_input.value, self.z_input.value = round(hit[0], 3), round(hit[1], 3)
            self.say(f"ground ({hit[0]:.2f}, {hit[1]:.2f}): set the frame, then **+ add waypoint**")
        return hit

    def _on_scene_click(self, event):
        self.ground_click(event.ray_origin, event.ray_direction)

    def add_waypoint(self, frame=None, x=None, z=None):
        """Append a manual waypoint (default: the GUI's frame, x, z)."""
        frame = int(self.frame_input.value) if frame is None else frame
        x = float(self.x_input.value) if x is None else x
        z = float(self.z_input.value) if z is None else z
        if isinstance(frame, bool) or not isinstance(frame, (int, np.integer)) or not 0 <= frame <= self.frames() - 1:
            raise ValueError(f"frame: {frame!r} is outside [0, T-1] = [0, {self.frames() - 1}] (max frames "
                             f"{self.frames()})")
        if not (np.isfinite(x) and np.isfinite(z)):
            raise ValueError(f"x, z: must be finite, got ({x}, {z})")
        for existing in self.waypoints:
            if existing.frame == frame:
                raise ValueError(f"frame {frame}: already has a waypoint at ({existing.x:.2f}, {existing.z:.2f}); "
                                 f"remove it first (one target per frame)")
        self._set_waypoints(self.waypoints + [Waypoint.at(frame, x, z, SOURCE_MANUAL)])
        self.say(f"added waypoint at frame {frame} ({x:.2f}, {z:.2f}); {len(self.waypoints)} in all")

    def remove_waypoint(self, index=None):
        """Remove waypoint `index` (default: the one selected in the list)."""
        if index is None:
            if self.waypoint_list.value == NO_WAYPOINTS:
                raise ValueError("waypoints: the list is empty, nothing to remove")
            index = int(self.waypoint_list.value.split(":", 1)[0])
        if not 0 <= index < len(self.waypoints):
            raise ValueError(f"index: {index} is outside [0, {len(self.waypoints) - 1}]")
        removed = self.waypoints[index]
        self._set_waypoints(self.waypoints[:index] + self.waypoints[index + 1:])
        self.say(f"removed the waypoint at frame {removed.frame}; {len(self.waypoints)} left")

    def clear_waypoints(self):
        self._set_waypoints([])
        self.say("cleared all waypoints")

    def load_preset(self, mode=None):
        """Replace the waypoints by a preset mode (default: the GUI's) for the current max frames."""
        mode = self.preset_mode.value if mode is None else mode
        rows = presets.preset_waypoints(mode, self.frames())
        if len(rows) > self.engine.max_waypoints:
            raise ValueError(f"preset {mode}: {len(rows)} waypoints is more than the controller's max_waypoints "
                             f"= {self.engine.max_waypoints}")
        self._set_waypoints([Waypoint.at(f, x, z, SOURCE_PRESET) for f, x, z in rows])
        self.say(f"preset **{mode}**: {len(rows)} waypoints over frames 0-{int(rows[-1, 0])}")

    def build_trajectory(self, shape=None, count=None, length=None, amplitude=None):
        """Replace the waypoints by a trajectory-builder shape (defaults: the GUI's values)."""
        shape = self.shape_choice.value if shape is None else shape
        count = int(self.count_input.value) if count is None else count
        length = float(self.length_input.value) if length is None else length
        amplitude = float(self.amplitude_input.value) if amplitude is None else amplitude
        rows = presets.trajectory_waypoints(shape, count, length, amplitude, self.frames())
        self._set_waypoints([Waypoint.at(f, x, z, SOURCE_MANUAL) for f, x, z in rows])
        self.say(f"trajectory **{shape}**: {count} waypoints, {length:g} m, amplitude {amplitude:g} m")

    # ------------------------------------------------------------------ generation and playback

    def _show_clip(self, clip, verb, started):
        self.clip = clip
        last = clip.num_frames - 1
        self.frame_slider.max = max(last, 1)
        self.frame_slider.disabled = last < 1
        self.view.show_clip(clip.joints, clip.path, clip.path_kind)
        self.frame_slider.value = 0
        self.view.show_frame(0)
        self._aim_cameras()
        captions = " -> ".join(f"{s.start}: {s.caption}{' (free)' if s.free else ''}" for s in clip.segments)
        notes = "".join(f"\n\n{note}" for note in clip.notes)
        self.say(f"{verb} {clip.num_frames} frames (valid {clip.valid_len}) in {time.time() - started:.1f} s; "
                 f"{captions}{notes}")
        return clip

    def _aim_cameras(self):
        position, look_at = scene.camera_pose(self.clip.path, self.clip.joints[0])
        self.server.initial_camera.position = tuple(position)
        self.server.initial_camera.look_at = tuple(look_at)
        for client in self.server.get_clients().values():
            client.camera.position = tuple(position)
            client.camera.look_at = tuple(look_at)

    def generate(self):
        """Generate a new clip from the caption, the waypoints (unless "no constraints"), max frames, seed."""
        with self._lock:
            started = time.time()
            free = bool(self.no_constraints.value)
            self.engine.cleanup = bool(self.cleanup_toggle.value)
            # Engine.stream has no cleanup: with the cleanup ticked the clip is generated whole, then shown.
            if self.stream_toggle.value and not free and not self.engine.cleanup:
                return self._generate_streaming(started)
            self.say("generating ...")
            clip = self.engine.generate(self.caption(), self.waypoint_rows(), self.frames(),
                                        int(self.seed_input.value), free=free)
            return self._show_clip(clip, "generated", started)

    def _generate_streaming(self, started):
        """generate through Engine.stream: the path at once, then each chunk's frames, played as they come."""
        self.say("streaming ...")
        path, first_chunk_ms = None, None
        try:
            for kind, value in self.engine.stream(self.caption(), self.waypoint_rows(), self.frames(),
                                                  int(self.seed_input.value)):
                if kind == "path":
                    path = value
                elif kind == "joints":
                    if first_chunk_ms is None:
                        first_chunk_ms = (time.time() - started) * 1e3
                        self.view.show_clip(value, path, session.PATH_CONTROLLER)
                        self.frame_slider.value = 0
                    self.view.clip_joints = np.asarray(value, np.float32)
                    self.frame_slider.max = max(len(value) - 1, 1)
                    self.frame_slider.disabled = len(value) < 2
                    self.streamed = len(value)
                else:
                    frame = int(self.frame_slider.value)
                    clip = self._show_clip(value, f"streamed (first chunk after {first_chunk_ms:.0f} ms)", started)
                    self.frame_slider.value = min(frame, clip.num_frames - 1)  # playback goes on where it was
                    return clip
        finally:
            self.streamed = 0

    def continue_from_current(self):
        """Keep the clip up to the slider's frame and generate the rest with the current caption and path."""
        with self._lock:
            if self.clip is None:
                raise ValueError("continue: generate a clip first")
            started = time.time()
            frame = int(self.frame_slider.value)
            self.engine.cleanup = bool(self.cleanup_toggle.value)
            self.say(f"continuing from frame {frame} ...")
            clip = self.engine.continue_from(self.clip, frame, self.caption(), self.waypoint_rows(), self.frames(),
                                             int(self.seed_input.value), free=bool(self.no_constraints.value))
            self._show_clip(clip, f"continued from frame {frame}:", started)
            self.frame_slider.value = min(frame, clip.num_frames - 1)
            return clip

    def refine_current(self):
        """Refine the clip's last engine segment through the recompose (docs/REFINE.md); its report is shown."""
        with self._lock:
            if self.clip is None:
                raise ValueError("refine: generate a clip first")
            started = time.time()
            self.engine.cleanup = bool(self.cleanup_toggle.value)
            self.say("refining ...")
            frame = int(self.frame_slider.value)
            clip = self._show_clip(self.engine.refine(self.clip), "refined", started)
            self.frame_slider.value = min(frame, clip.num_frames - 1)
            return clip

    def set_frame(self, frame):
        """Scrub: what moving the frame slider does."""
        if self.clip is None:
            raise ValueError("frame: no clip yet")
        self.frame_slider.value = int(np.clip(frame, 0, self.clip.num_frames - 1))
        return int(self.frame_slider.value)

    def _play_loop(self):
        while not self._stop.wait(1.0 / self.engine.fps):
            streamed = self.streamed
            if streamed:  # a stream is arriving: play its frames as they come, then wait for the next chunk
                if int(self.frame_slider.value) + 1 < streamed:
                    self.frame_slider.value = int(self.frame_slider.value) + 1
                continue
            clip = self.clip
            if clip is None or not self.autoplay.value or clip.num_frames < 2:
                continue
            self.frame_slider.value = (int(self.frame_slider.value) + 1) % clip.num_frames

    def close(self):
        """Stop the autoplay thread (the caller stops the server)."""
        self._stop.set()
        self._player.join(timeout=2.0)

    # ------------------------------------------------------------------ export

    def export(self, kind, client=None):
        """Write the clip as npz / bvh / mp4 under export_dir; send it to `client`'s browser when given."""
        if self.clip is None:
            raise ValueError("export: generate a clip first")
        stamp = time.strftime("%Y%m%d-%H%M%S")
        target = self.export_dir / f"clip-{stamp}.{kind}"
        copy = 1
        while target.exists():  # never overwrite an earlier export
            copy += 1
            target = self.export_dir / f"clip-{stamp}-{copy}.{kind}"
        path, message = session.export_clip(self.clip, kind, target)
        if client is not None:
            client.send_file_download(path.name, path.read_bytes())
        self.last_export = path
        self.say(f"exported {message} ({path})")
        return path


def session_notice():
    from t2mjax.demo import synthetic

    return synthetic.NOTICE
