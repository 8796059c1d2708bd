"""mp4 files through ffmpeg (the binary imageio-ffmpeg ships): a writer that fails loudly, and a frame count.

Our own pipe rather than imageio's writer, for two reasons: imageio starts ffmpeg with preexec_fn, which runs
Python's fork hooks (jax warns "os.fork() ... will likely lead to a deadlock" on each render), and it ignores
ffmpeg's exit status, so a disk that filled while the trailer was written gave a broken file and no error.
`start_new_session` keeps ffmpeg out of the terminal's process group (Ctrl-C does not cut it mid-file) without
a Python-level fork.
"""

import re
import subprocess

import numpy as np

_FRAME_COUNT = re.compile(rb"frame=\s*(\d+)")


def ffmpeg_exe():
    import imageio_ffmpeg

    return imageio_ffmpeg.get_ffmpeg_exe()


def _last_lines(stderr, count=2):
    lines = [line.strip() for line in stderr.decode("utf-8", "replace").splitlines() if line.strip()]
    return "; ".join(lines[-count:]) or "no message"


class Mp4Writer:
    """H.264 mp4 of RGB uint8 frames [H, W, 3] (H and W multiples of 16), written to `path` at `fps`."""

    def __init__(self, path, fps):
        self.path, self.fps, self.frames, self._process = str(path), float(fps), 0, None

    def _start(self, height, width):
        command = [ffmpeg_exe(), "-y", "-loglevel", "error", "-f", "rawvideo", "-pix_fmt", "rgb24",
                   "-s", f"{width}x{height}", "-r", f"{self.fps:g}", "-i", "-", "-an", "-c:v", "libx264",
                   "-pix_fmt", "yuv420p", "-movflags", "+faststart", self.path]
        self._process = subprocess.Popen(command, stdin=subprocess.PIPE, stdout=subprocess.DEVNULL,
                                         stderr=subprocess.PIPE, start_new_session=True)
        self._shape = (height, width, 3)

    def append_data(self, frame):
        frame = np.ascontiguousarray(frame, np.uint8)
        if self._process is None:
            self._start(*frame.shape[:2])
        if frame.shape != self._shape:
            raise ValueError(f"{self.path}: frame {self.frames} has shape {frame.shape}, the video {self._shape}")
        try:
            self._process.stdin.write(frame.tobytes())
        except BrokenPipeError:  # ffmpeg stopped: its exit status and message come from close()
            self.close()
            raise OSError(f"ffmpeg stopped reading frames for {self.path}") from None
        self.frames += 1

    def close(self):
        """Wait for ffmpeg; OSError with its last message when it failed (a full disk, a missing encoder)."""
        if self._process is None:
            return
        process, self._process = self._process, None
        try:
            process.stdin.close()
        except BrokenPipeError:
            pass
        stderr = process.stderr.read()
        process.stderr.close()
        if process.wait() != 0:
            raise OSError(f"ffmpeg exited with status {process.returncode} writing {self.path}: "
                          f"{_last_lines(stderr)}")


def count_frames(path):
    """The number of video frames ffmpeg decodes from `path`; OSError when it cannot read the file."""
    result = subprocess.run([ffmpeg_exe(), "-nostdin", "-i", str(path), "-map", "0:v:0", "-c", "copy", "-f", "null",
                             "-"], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True)
    counts = _FRAME_COUNT.findall(result.stderr)
    if result.returncode != 0 or not counts:
        raise OSError(f"ffmpeg cannot read {path}: {_last_lines(result.stderr)}")
    return int(counts[-1])
