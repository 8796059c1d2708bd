"""Starting and stopping the demo: `start` (returns a running DemoApp, for tests and scripts) and `serve`
(what `t2mjax demo` calls: start, then wait for Ctrl-C).

Without a bundle the demo runs on the synthetic bundle (t2mjax.demo.synthetic) and says so on screen; a bundle
with a card (t2mjax.persistence.default_model.summary) shows the card's summary instead.
"""

import signal
import threading

from t2mjax.persistence import default_model
from t2mjax.demo import synthetic

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8081  # the published demo's port


def load_engine(bundle_dir=None, log=print, cache=None):
    """(DemoEngine, label shown on screen); bundle_dir None -> the synthetic bundle (built under `cache`)."""
    from t2mjax.demo import session
    from t2mjax.runtime.engine import Engine

    is_synthetic = bundle_dir is None
    path = synthetic.synthetic_bundle(cache, log=log) if is_synthetic else bundle_dir
    engine = Engine.load(str(path))
    summary = None if is_synthetic else default_model.summary(path)
    return session.DemoEngine(engine, synthetic=is_synthetic, summary=summary), str(path)


def start(bundle_dir=None, host=DEFAULT_HOST, port=DEFAULT_PORT, export_dir="t2mjax-demo-exports", engine=None,
          label=None, verbose=True, cache=None, stream=False):
    """A running DemoApp on a new viser server (port 0: any free port; app.server.get_port() tells which).

    `engine` (a DemoEngine) and `label` skip loading a bundle, e.g. to share one engine between servers;
    `cache` is where the synthetic bundle lives (default: synthetic.cache_dir()); stream=True starts with the
    "stream" box ticked (generate plays Engine.stream's chunks as they arrive).
    Stop it with stop(app).
    """
    import viser

    from t2mjax.demo.app import DemoApp

    if engine is None:
        engine, label = load_engine(bundle_dir, log=print if verbose else (lambda message: None), cache=cache)
    server = viser.ViserServer(host=host, port=port, label="t2mjax demo", verbose=verbose)
    try:
        return DemoApp(server, engine, label or "(engine given)", export_dir=export_dir, stream=stream)
    except BaseException:
        server.stop()
        raise


def stop(app):
    app.close()
    app.server.stop()


def serve(bundle_dir=None, host=DEFAULT_HOST, port=DEFAULT_PORT, stream=False):
    """Serve the demo until Ctrl-C or SIGTERM (a background job ignores SIGINT), then stop the server."""
    app = start(bundle_dir, host, port, stream=stream)
    if app.server.get_port() != port:  # viser moves to the next free port when the asked one is busy
        print(f"t2mjax demo: port {port} is busy; serving on port {app.server.get_port()} instead")
    print(f"t2mjax demo: http://{host}:{app.server.get_port()}  ({app.engine.segment_frames} frames per engine "
          f"call; exports go to {app.export_dir.resolve()}; Ctrl-C stops)"
          + ("  [" + synthetic.NOTICE + "]" if app.engine.synthetic else ""))
    finished = threading.Event()
    previous = signal.signal(signal.SIGTERM, lambda signum, frame: finished.set())
    try:
        while not finished.wait(0.5):
            pass
    except KeyboardInterrupt:
        pass
    finally:
        signal.signal(signal.SIGTERM, previous)
        stop(app)
        print("t2mjax demo: stopped")
