"""Screenshot of the viser demo after a generation, taken with headless Chromium (Debian's `chromium`).

    .venv/bin/python scripts/demo_screenshot.py [--bundle DIR] [--out docs/demo.png]

Starts the demo on 127.0.0.1 (a free port; without --bundle on the synthetic bundle), loads the "multi" preset
(red spheres), adds one manual waypoint (green), generates 200 frames and shows frame 100; then opens the page
in a headless Chromium with a fresh profile, loopback only, and saves what it renders through the DevTools
protocol (Page.captureScreenshot), once the page's websocket client has connected and the scene had time to
draw. Chromium is started and stopped by this script (by its own process handle); nothing else is touched.
"""

import argparse
import base64
import json
import os
import pathlib
import shutil
import subprocess
import sys
import tempfile
import time
import urllib.request

REPO = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

CHROMIUM_FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update", "--disable-sync",
                  "--enable-unsafe-swiftshader", "--use-angle=swiftshader", "--remote-debugging-address=127.0.0.1",
                  "--remote-debugging-port=0", "--remote-allow-origins=http://127.0.0.1")

DISMISS_SOFTWARE_GL_TOAST = """
for (const node of document.querySelectorAll('div')) {
  if (node.childElementCount === 0 && node.textContent.trim() === 'Software WebGL rendering detected') {
    const toast = node.closest('.mantine-Notification-root') || node.parentElement.parentElement;
    toast.style.display = 'none';
  }
}
"""


def prepare(app, frames=200, frame=100):
    """The scene the screenshot shows."""
    app.frames_slider.value = frames
    app.load_preset("multi")
    app.add_waypoint(150, -0.6, 6.0)
    app.generate()
    app.set_frame(frame)


def _devtools_port(profile, process, timeout_s):
    marker = pathlib.Path(profile) / "DevToolsActivePort"
    deadline = time.time() + timeout_s
    while time.time() < deadline:
        if process.poll() is not None:
            raise RuntimeError(f"chromium exited early with status {process.returncode}")
        if marker.is_file() and marker.read_text().strip():
            return int(marker.read_text().split()[0])
        time.sleep(0.1)
    raise TimeoutError(f"chromium did not open its DevTools port within {timeout_s} s")


def capture(url, out, app, chromium, width, height, settle_s, timeout_s):
    """Open `url` in headless Chromium and save a PNG of the page to `out`."""
    from websockets.sync.client import connect

    with tempfile.TemporaryDirectory(prefix="t2mjax-chromium-") as profile:
        command = [chromium, *CHROMIUM_FLAGS, f"--user-data-dir={profile}", f"--window-size={width},{height}",
                   "about:blank"]
        process = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            port = _devtools_port(profile, process, timeout_s)
            with urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list", timeout=10) as response:
                page = next(t for t in json.load(response) if t["type"] == "page")
            with connect(page["webSocketDebuggerUrl"], max_size=None, open_timeout=10) as devtools:
                ids = iter(range(1, 1 << 30))

                def call(method, **params):
                    request_id = next(ids)
                    devtools.send(json.dumps({"id": request_id, "method": method, "params": params}))
                    while True:
                        message = json.loads(devtools.recv(timeout=timeout_s))
                        if message.get("id") == request_id:
                            if "error" in message:
                                raise RuntimeError(f"{method}: {message['error']}")
                            return message.get("result", {})

                call("Emulation.setDeviceMetricsOverride", width=width, height=height, deviceScaleFactor=1,
                     mobile=False)
                call("Page.navigate", url=url)
                deadline = time.time() + timeout_s
                while not app.server.get_clients():
                    if time.time() > deadline:
                        raise TimeoutError(f"the page did not connect to the demo within {timeout_s} s")
                    time.sleep(0.2)
                time.sleep(settle_s)  # scene messages, WebGL (software) and fonts
                # Headless Chromium renders WebGL in software; the page's toast saying so would cover the scene.
                call("Runtime.evaluate", expression=DISMISS_SOFTWARE_GL_TOAST)
                time.sleep(0.5)
                shot = call("Page.captureScreenshot", format="png")
            out.parent.mkdir(parents=True, exist_ok=True)
            out.write_bytes(base64.b64decode(shot["data"]))
        finally:
            process.terminate()
            try:
                process.wait(timeout=10)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait(timeout=10)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--bundle", help="bundle directory (default: the synthetic bundle)")
    parser.add_argument("--out", default=str(REPO / "docs" / "demo.png"), help="PNG to write (default docs/demo.png)")
    parser.add_argument("--chromium", default=shutil.which("chromium") or "chromium", help="browser executable")
    parser.add_argument("--width", type=int, default=1400)
    parser.add_argument("--height", type=int, default=860)
    parser.add_argument("--settle", type=float, default=8.0, help="seconds to let the page draw (default 8)")
    parser.add_argument("--timeout", type=float, default=60.0)
    args = parser.parse_args(argv)
    if not os.path.exists(args.chromium) and shutil.which(args.chromium) is None:
        print(f"error: no chromium at {args.chromium!r} (apt-get install chromium)", file=sys.stderr)
        return 1

    from t2mjax.demo import server

    with tempfile.TemporaryDirectory(prefix="t2mjax-demo-exports-") as exports:
        app = server.start(args.bundle, host="127.0.0.1", port=0, export_dir=exports, verbose=False)
        try:
            prepare(app)
            url = f"http://127.0.0.1:{app.server.get_port()}/"
            out = pathlib.Path(args.out)
            capture(url, out, app, args.chromium, args.width, args.height, args.settle, args.timeout)
        finally:
            server.stop(app)
    print(f"{out}: {app.clip.num_frames} frames, frame {app.frame_slider.value} shown; {app.status.content!r}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
