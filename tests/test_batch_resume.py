"""`t2mjax batch` never loses work: 200 jobs, 10 of them bad, interrupted by SIGINT, rerun to completion. The 190
clips equal a clean run's, the 10 failures are named, and nothing finished is redone."""

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from tests.conftest import REPO

# Slow tier: batch subprocesses interrupted and resumed.
pytestmark = pytest.mark.slow

JOBS, BAD = 200, 10


def write_jobs(path):
    rng = np.random.default_rng(0)
    lines = []
    for index in range(JOBS - BAD):
        frames = int(rng.integers(40, 64))
        end = (int(frames - 1), float(rng.uniform(-2, 2)), float(rng.uniform(0, 3)))
        lines.append(json.dumps({"caption": f"a person walks, take {index % 7}", "frames": frames, "seed": index,
                                 "waypoints": [[0, 0.0, 0.0], list(end)], "name": f"clip{index:03d}"}))
    bad = [
        '{"caption": "walk", "name": "broken json"',
        json.dumps({"caption": "", "name": "empty"}),
        json.dumps({"caption": "walk", "frames": 0, "name": "zero"}),
        json.dumps({"caption": "walk", "frames": 700, "name": "too_long"}),  # passes parsing, beyond max_frames
        json.dumps({"caption": "walk", "frames": 50, "waypoints": "0,0,0;50,1,1", "name": "late_waypoint"}),
        json.dumps({"caption": "walk", "speed": 2, "name": "unknown_key"}),
        json.dumps({"caption": "walk", "waypoints": [[0.5, 0, 0]], "name": "float_frame"}),
        json.dumps({"caption": "walk", "name": "clip000"}),  # a duplicate name
        json.dumps({"caption": "walk", "seed": -3, "name": "negative_seed"}),
        json.dumps({"caption": "walk", "frames": 900, "waypoints": "0,0,0;800,1,1", "name": "far_too_long"}),
    ]
    for position, line in zip(range(5, JOBS, JOBS // BAD), bad):  # spread among the good ones
        lines.insert(position, line)
    path.write_text("\n".join(lines) + "\n")
    return path


# A child started from a shell's background job inherits SIGINT ignored, and Python then installs no
# KeyboardInterrupt handler: the child installs it itself, so the interrupt lands however pytest was started.
RUN_WITH_SIGINT = ("import runpy, signal, sys; signal.signal(signal.SIGINT, signal.default_int_handler); "
                   "sys.argv[0] = 't2mjax'; runpy.run_module('t2mjax', run_name='__main__')")


def batch(jobs, bundle, out, **kwargs):
    command = [sys.executable, "-c", RUN_WITH_SIGINT, "batch", str(jobs), "--bundle", bundle, "--out", str(out),
               "--batch-size", "8"]
    return subprocess.Popen(command, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=dict(os.environ, JAX_PLATFORMS="cpu"), **kwargs)


def finished(out):
    return sorted(p.name for p in out.glob("clip*.npz"))


def test_an_interrupted_batch_resumes_without_redoing_or_losing_work(tiny_bundle, tmp_path):
    jobs = write_jobs(tmp_path / "jobs.jsonl")
    out = tmp_path / "out"
    first = batch(jobs, tiny_bundle["bundle"], out)
    while len(finished(out)) < 40 and first.poll() is None:
        time.sleep(0.2)
    first.send_signal(signal.SIGINT)
    _, err = first.communicate(timeout=300)
    assert first.returncode == 130, err[-3000:]
    assert "interrupted: rerun to resume" in err
    done_before = {name: (out / name).stat().st_mtime_ns for name in finished(out)}
    assert 40 <= len(done_before) < JOBS - BAD
    assert not list(out.glob(".*partial*"))

    # A SIGKILLed run's half-written file (its pid is gone): the rerun removes it and says so.
    gone = subprocess.Popen([sys.executable, "-c", "pass"])
    gone.wait()
    stale = out / f".clip003.partial-{gone.pid}-0123abcd.npz"
    stale.write_bytes(b"half")
    second = batch(jobs, tiny_bundle["bundle"], out)
    _, err = second.communicate(timeout=600)
    assert not stale.exists() and f"removed 1 half-written file(s) that a killed run left in {out}" in err
    assert second.returncode == 1, err[-3000:]  # the bad jobs failed
    summary = err.strip().splitlines()[-1]
    assert summary == (f"t2mjax batch: {JOBS - BAD - len(done_before)} done, {len(done_before)} skipped (already "
                       f"complete), {BAD} failed"), summary
    failed = sorted(line.split(":", 1)[0].removeprefix("failed ") for line in err.splitlines()
                    if line.startswith("failed "))
    assert len(failed) == BAD and "too_long" in failed and "far_too_long" in failed and "clip000" in failed
    assert {name: (out / name).stat().st_mtime_ns for name in done_before} == done_before  # nothing redone
    assert len(finished(out)) == JOBS - BAD

    clean = tmp_path / "clean"
    third = batch(jobs, tiny_bundle["bundle"], clean)
    third.communicate(timeout=600)
    for name in finished(clean):
        with np.load(out / name) as resumed, np.load(clean / name) as reference:
            np.testing.assert_array_equal(resumed["tokens"], reference["tokens"])
            np.testing.assert_array_equal(resumed["features"], reference["features"])
