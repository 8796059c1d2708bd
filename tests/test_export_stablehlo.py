"""`t2mjax export --format stablehlo`: the first pass and follow-up round per bucket, reloaded in a fresh process
that cannot import t2mjax (nor flax), give the engine's clip within 1e-6. Tiny synthetic bundle."""

import json
import pathlib

import jax
import numpy as np
import pytest

from t2mjax import cli
from t2mjax.export import request as request_lib
from t2mjax.export import stablehlo
from tests.export_helpers import CAPTION, path, run_blocked, slowed_engine

# Slow tier: exports.
pytestmark = pytest.mark.slow

REPO = pathlib.Path(__file__).resolve().parents[1]
SCRIPT = REPO / "examples" / "stablehlo_generate.py"
T, FRAMES, K = 60, 64, 16  # the ONNX test's bucket: in one pytest process the engine's passes compile once
# The slowed body reaches a short path in the first pass and needs the follow-up rounds for a long one.
PATHS = {"first pass only": "0,0,0;59,0,0.2", "follow-up rounds": "0,0,0;30,0.5,1.5;59,0,3"}


@pytest.fixture(scope="module")
def exported(tmp_path_factory, tiny_bundle):
    root = tmp_path_factory.mktemp("stablehlo")
    engine = slowed_engine(tiny_bundle["bundle"], 0.1)
    # The slowed engine lives in this process only, so the export goes through the library; the CLI is checked
    # on the plain bundle below.
    stablehlo.export_stablehlo(engine, root / "out", frames=[FRAMES], waypoints=[K], log=lambda message: None)
    return engine, root


def test_the_exported_pass_gives_the_engines_clip_in_a_fresh_process(exported):
    engine, root = exported
    key = jax.random.PRNGKey(5)
    files = []
    for case, text in PATHS.items():
        arrays, frames = request_lib.request_arrays(engine, CAPTION, path(text), T, key)
        assert (frames, arrays["waypoints"].shape[1]) == (FRAMES, K)
        request_lib.save_request(root / f"{case}.npz", arrays, frames)
        files += [root / f"{case}.npz", root / f"{case}-out.npz"]
    run_blocked(SCRIPT, [root / "out"] + files, ("t2mjax", "flax"), REPO)  # one process: one compilation
    for case, text in PATHS.items():
        clip = engine.generate([CAPTION], [path(text)], T, key, cleanup=False)[0]  # the passes end at the recompose
        assert clip.follow_up_rounds == (2 if case == "follow-up rounds" else 0), case
        with np.load(root / f"{case}-out.npz") as out:
            assert int(out["follow_up_rounds"][0]) == clip.follow_up_rounds
            assert int(out["valid_len"][0]) == clip.valid_len
            np.testing.assert_array_equal(out["ids"][0, :out["lengths"][0]], clip.tokens)
            np.testing.assert_allclose(out["features"][0, :T], clip.features, atol=1e-6, rtol=0)
            np.testing.assert_allclose(out["joints"][0, :T], clip.joints, atol=1e-6, rtol=0)
            np.testing.assert_allclose(out["P"][0, :T], clip.path, atol=1e-6, rtol=0)


def test_the_cli_writes_the_manifest_files_and_a_request(tiny_bundle, tmp_path):
    out = tmp_path / "export"
    code = cli.main([str(p) for p in ("export", tiny_bundle["bundle"], "--format", "stablehlo", "--out", out,
                                      "--frame-buckets", 64, "--waypoint-buckets", 16, "--caption", CAPTION,
                                      "--path", "0,0,0;59,0,2", "--T", 60)])
    assert code == 0
    manifest = json.loads((out / "manifest.json").read_text())
    assert [(e["frames"], e["waypoints"]) for e in manifest["buckets"]] == [(64, 16)]
    for name in ("first_pass", "extend"):
        assert (out / manifest["buckets"][0][name]).stat().st_size > 0
    with np.load(out / "weights.npz") as weights:
        assert sorted(weights.files) == [name for name, _, _ in manifest["weights"]]
    with np.load(out / "request.npz") as request:
        assert int(request["frames"]) == 64 and request["waypoints"].shape == (1, 16, 3)
        assert int(request["T"][0]) == 60 and int(request["mask"].sum()) == 2


def test_unknown_buckets_are_named(exported):
    engine, root = exported
    with pytest.raises(ValueError, match=r"frames: \[100\] are not buckets of this bundle"):
        stablehlo.export_stablehlo(engine, root / "bad", frames=[100])
    with pytest.raises(ValueError, match=r"waypoints: \[5\] are not buckets of this bundle"):
        stablehlo.export_stablehlo(engine, root / "bad", frames=[64], waypoints=[5])
