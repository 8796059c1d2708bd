"""The interactive 3D demo (viser): `t2mjax demo [--bundle DIR] [--port 8081]`.

Importing this package loads neither viser nor jax; `serve` imports them when called.
"""


def serve(bundle_dir=None, host="127.0.0.1", port=8081, stream=False):
    """Serve the demo until interrupted (Ctrl-C); see t2mjax.demo.server.serve."""
    from t2mjax.demo import server

    return server.serve(bundle_dir=bundle_dir, host=host, port=port, stream=stream)
