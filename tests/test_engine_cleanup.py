"""The engine's cleanup (on by default): the stance feet pinned after the recompose, the path untouched, the report
noted; cleanup=False and --no-cleanup leave the recompose as it is."""

import jax
import numpy as np
import pytest

from t2mjax.geometry import constraints, motion
from t2mjax.runtime.engine import Engine
from tests.cli_helpers import run_main


@pytest.mark.slow
def test_cleanup_keeps_the_path_and_reports(tiny_bundle):
    engine = Engine.load(tiny_bundle["bundle"])
    lists = [constraints.parse_waypoints("0,0,0;63,1,1"), constraints.parse_waypoints("0,0,0;40,2,0")]
    plain = engine.generate(["a person walks", "a person jogs"], lists, [64, 50], jax.random.key(0), cleanup=False)
    cleaned = engine.generate(["a person walks", "a person jogs"], lists, [64, 50], jax.random.key(0))
    for before, after in zip(plain, cleaned):
        np.testing.assert_array_equal(after.tokens, before.tokens)
        np.testing.assert_allclose(after.features[:, [0, 2]], before.features[:, [0, 2]], atol=1e-6)
        np.testing.assert_allclose(after.joints, np.asarray(motion.features_to_joints(after.features)), atol=1e-5)
        assert np.isfinite(after.features).all()
        assert any(note.startswith("foot cleanup: ") for note in after.notes)
        assert not any(note.startswith("foot cleanup: ") for note in before.notes)


@pytest.mark.slow
def test_the_command_line_default_and_flag(tiny_bundle, tmp_path, capsys):
    base = ["generate", "--bundle", tiny_bundle["bundle"], "--caption", "walk", "--frames", "64"]
    code, out, _ = run_main(base + ["--out", str(tmp_path / "c.npz")], capsys)
    assert code == 0 and "foot cleanup: " in out
    assert any(str(note).startswith("foot cleanup: ") for note in np.load(tmp_path / "c.npz")["notes"])
    code, out, _ = run_main(base + ["--out", str(tmp_path / "raw.npz"), "--no-cleanup"], capsys)
    assert code == 0 and "foot cleanup: " not in out
    raw, cleaned = np.load(tmp_path / "raw.npz"), np.load(tmp_path / "c.npz")
    assert not any(str(note).startswith("foot cleanup: ") for note in raw["notes"])
    np.testing.assert_allclose(raw["features"][:, [0, 2]], cleaned["features"][:, [0, 2]], atol=1e-6)
