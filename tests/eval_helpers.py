"""Shared set-ups of the evaluation tests: a small dataset of shared clips, a tiny controller, a tiny bundle."""

import jax
import numpy as np

from t2mjax.persistence import bundle, components
from t2mjax.text import caption_features
from t2mjax import controller as ctrl
from t2mjax.geometry.angles import FACE_SIGN
from t2mjax.data import build, store
from t2mjax.testing import synthetic
from t2mjax.testing.configs import tiny_controller


def clip_dataset(examples_dir, names, out):
    """A dataset built from the named shared clips (clip ids: the names)."""
    build.build_dataset([examples_dir / name for name in names], out, progress=False)
    return store.MotionDataset(out)


def tiny_controller_dir(out, max_frames=300, caption_dim=caption_features.CLASS_DIM, meta=None, seed=0):
    """A random tiny controller component (its pursuit prior alone steers it) at `out`; returns the path."""
    cfg = tiny_controller(caption_dim=caption_dim, max_frames=max_frames, max_waypoints=max_frames)
    variables = jax.jit(ctrl.init, static_argnums=1)(jax.random.key(seed), cfg)  # jitted: eager init is slow
    components.save(out, "controller", jax.tree_util.tree_map(np.asarray, variables), cfg,
                    meta or {"source": "tests"}, force=True)
    return out


def tiny_bundle_dir(out, stats, seed=0):
    """t2mjax.testing.synthetic's tiny bundle with the given bones_stats; returns the path."""
    layout = {"root_mode": "absolute", "face_sign": FACE_SIGN, "fps": 30.0}
    bundle.save_bundle(out, synthetic.synthetic_parts("tiny", seed), stats, layout, {})
    return out
