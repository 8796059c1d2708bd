"""Files that are whole or absent, under a full disk and a second process (issue 32, items 1, 2, 7, 8, 15, 18).

A full disk is a file-size limit (RLIMIT_FSIZE, with SIGXFSZ ignored so writes fail with EFBIG) set by the child
process itself, which ffmpeg inherits: it works in CI without root or a tmpfs. A second process is a real one.
"""

import json
import os
import subprocess
import sys
import time

import numpy as np
import pytest

from t2mjax import cli
from t2mjax.runtime import outputs
from t2mjax.files import render, video
from t2mjax.core import staged_files
from tests.cli_helpers import run_main as run
from tests.conftest import REPO

# Slow tier: subprocesses under file-size limits, ffmpeg.
pytestmark = pytest.mark.slow

# The child limits its own file sizes, then runs `t2mjax ARGS`; every file it writes may hold at most LIMIT bytes.
LIMITED = ("import resource, runpy, signal, sys; limit = int(sys.argv.pop(1)); "
           "signal.signal(signal.SIGXFSZ, signal.SIG_IGN); resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit)); "
           "sys.argv[0] = 't2mjax'; runpy.run_module('t2mjax', run_name='__main__')")


def t2mjax(*args, limit=None, wait=True):
    command = [sys.executable, "-c", LIMITED, str(limit or 2 ** 40), *map(str, args)]
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    if limit is not None:  # reads the tests' compilation cache but writes no entry that the limit would truncate
        env["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] = "1e9"
    process = subprocess.Popen(command, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    if not wait:
        return process
    out, err = process.communicate(timeout=600)
    return process.returncode, out, err


def generate_args(bundle, out, seed=0, *extra):
    return ["generate", "--bundle", bundle, "--caption", "a person walks", "--frames", "64", "--waypoints",
            "0,0,0;63,1,1", "--seed", seed, "--out", out, *extra]


def leftovers(folder):
    return sorted(p.name for p in folder.iterdir() if ".partial" in p.name or p.name.endswith(".lock"))


def walking_joints(frames=48):
    from t2mjax.geometry import skeleton

    joints = np.tile(np.asarray(skeleton.rest_joints(), np.float32)[None], (frames, 1, 1))
    joints[:, :, 2] += np.linspace(0, 2, frames, dtype=np.float32)[:, None]
    return joints


# ---------------------------------------------------------------- a full disk


def test_a_full_disk_during_the_npz_is_one_error_naming_the_file(tiny_bundle, tmp_path):
    out = tmp_path / "clip.npz"
    code, _, err = t2mjax(*generate_args(tiny_bundle["bundle"], out), limit=40_000)
    assert code == 1, err[-2000:]
    assert "Traceback" not in err and f"{out}: could not write the clip (File too large)" in err, err[-2000:]
    assert not out.exists() and leftovers(tmp_path) == []


def test_a_full_disk_during_the_mp4_leaves_no_mp4(tiny_bundle, tmp_path):
    clip = tmp_path / "clip.npz"
    assert t2mjax(*generate_args(tiny_bundle["bundle"], clip))[0] == 0
    mp4 = tmp_path / "clip.mp4"
    code, _, err = t2mjax("render", clip, "--mp4", mp4, limit=20_000)
    assert code == 1 and "Traceback" not in err, err[-2000:]
    assert f"render: could not write {mp4}" in err and "ffmpeg exited with status" in err, err
    assert not mp4.exists() and leftovers(tmp_path) == []
    code, _, err = t2mjax("render", clip, "--mp4", mp4)  # with room, the same command makes a whole file
    assert code == 0, err[-2000:]
    assert video.count_frames(mp4) == 64


def test_an_mp4_short_of_frames_is_refused(tmp_path, monkeypatch):
    joints = walking_joints()
    whole = render.render_clip(joints, out=tmp_path / "whole.mp4")[0]
    assert video.count_frames(whole) == len(joints)
    with pytest.raises(OSError, match=rf"whole.mp4 holds {len(joints)} of its {len(joints) + 1} frames"):
        render.check_written(whole, len(joints) + 1)

    class DroppingWriter(video.Mp4Writer):  # an encoder that loses frames and still exits 0
        def append_data(self, frame):
            if self.frames % 2 == 0:
                super().append_data(frame)
            else:
                self.frames += 1

    monkeypatch.setattr(video, "Mp4Writer", DroppingWriter)
    with pytest.raises(ValueError, match=rf"render: could not write .*short.mp4 .*holds {len(joints) // 2} of its"):
        render.render_clip(joints, out=tmp_path / "short.mp4")
    assert not (tmp_path / "short.mp4").exists() and leftovers(tmp_path) == []


def test_rendering_after_jax_started_prints_no_fork_warning(tmp_path):
    script = ("import jax.numpy as jnp, numpy as np, sys; jnp.zeros(3).block_until_ready(); "
              "from tests.test_output_faults import walking_joints; from t2mjax.files import render; "
              f"render.render_clip(walking_joints(), out={str(tmp_path / 'a.mp4')!r})")
    result = subprocess.run([sys.executable, "-W", "default", "-c", script], cwd=REPO, capture_output=True, text=True,
                            env=dict(os.environ, JAX_PLATFORMS="cpu"), timeout=300)
    assert result.returncode == 0, result.stderr[-2000:]
    assert "fork" not in result.stderr, result.stderr
    assert video.count_frames(tmp_path / "a.mp4") == 48


# ---------------------------------------------------------------- two processes on one file


def test_a_second_process_on_the_same_out_is_refused_while_the_first_writes(tiny_bundle, tmp_path):
    out, mp4 = tmp_path / "clip.npz", tmp_path / "clip.mp4"
    first = t2mjax(*generate_args(tiny_bundle["bundle"], out, 1, "--mp4", mp4), wait=False)
    deadline = time.monotonic() + 120
    while not staged_files.lock_path(out).exists() and first.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    assert first.poll() is None, first.communicate()[1][-2000:]
    code, _, err = t2mjax(*generate_args(tiny_bundle["bundle"], out, 2, "--mp4", mp4))
    _, first_err = first.communicate(timeout=600)
    assert first.returncode == 0, first_err[-2000:]
    assert code == 1 and "Traceback" not in err, err[-2000:]
    assert f"--out {out}: another process is writing it now" in err, err
    with np.load(out) as clip:
        assert int(clip["seed"]) == 1  # the first one's clip, not replaced
    assert video.count_frames(mp4) == 64 and leftovers(tmp_path) == []
    code, _, err = t2mjax(*generate_args(tiny_bundle["bundle"], out, 2))  # after it: the "exists" rule
    assert code == 1 and "already exists (pass --force to overwrite)" in err


def test_a_second_batch_on_the_same_folder_is_refused(tiny_bundle, tmp_path):
    jobs = tmp_path / "jobs.jsonl"
    jobs.write_text("\n".join(json.dumps({"caption": "walk", "frames": 40, "seed": index, "name": f"j{index}"})
                              for index in range(4)) + "\n")
    out = tmp_path / "out"
    first = t2mjax("batch", jobs, "--bundle", tiny_bundle["bundle"], "--out", out, wait=False)
    lock = staged_files.lock_path(out / outputs.BATCH_LOCK_NAME)
    deadline = time.monotonic() + 120
    while not lock.exists() and first.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    assert first.poll() is None, first.communicate()[1][-2000:]
    code, _, err = t2mjax("batch", jobs, "--bundle", tiny_bundle["bundle"], "--out", out)
    _, first_err = first.communicate(timeout=600)
    assert first.returncode == 0, first_err[-2000:]
    assert code == 1 and "another process is writing it now" in err and "Traceback" not in err, err[-2000:]
    assert sorted(p.name for p in out.iterdir()) == [f"j{index}.npz" for index in range(4)]


def test_a_file_that_appears_meanwhile_is_kept(tmp_path):
    final = tmp_path / "clip.npz"
    staging = staged_files.staging_path(final)
    assert staging != staged_files.staging_path(final) and f"partial-{os.getpid()}-" in staging.name
    staging.write_bytes(b"mine")
    final.write_bytes(b"theirs")
    with pytest.raises(FileExistsError, match=r"clip.npz: appeared while this run was writing it"):
        staged_files.commit(staging, final)
    assert final.read_bytes() == b"theirs" and not staging.exists()
    staging.write_bytes(b"mine")
    staged_files.commit(staging, final, replace=True)
    assert final.read_bytes() == b"mine" and not staging.exists()


def test_a_staged_file_is_whole_or_absent(tmp_path):
    final = tmp_path / "index.json"
    with pytest.raises(RuntimeError, match="disk full"):
        with staged_files.staged_file(final) as staging:
            staging.write_text("half")
            raise RuntimeError("disk full")
    assert list(tmp_path.iterdir()) == []
    final.write_text("old")
    with staged_files.staged_file(final) as staging:
        staging.write_text("new")
        assert final.read_text() == "old"  # the old file stays until the new one is whole
    assert final.read_text() == "new" and [p.name for p in tmp_path.iterdir()] == ["index.json"]
    with pytest.raises(FileExistsError, match="appeared while this run was writing it"):
        with staged_files.staged_file(final, replace=False) as staging:
            staging.write_text("newer")
    assert final.read_text() == "new" and [p.name for p in tmp_path.iterdir()] == ["index.json"]


def test_a_held_lock_is_refused_and_released_with_its_holder(tmp_path):
    target = tmp_path / "clip.npz"
    holder = subprocess.Popen([sys.executable, "-c", "import sys, time; from t2mjax.core import staged_files\n"
                               "with staged_files.output_locks({'--out': sys.argv[1]}):\n"
                               "    print('held', flush=True); time.sleep(60)", str(target)],
                              cwd=REPO, stdout=subprocess.PIPE, text=True)
    assert holder.stdout.readline().strip() == "held"
    with pytest.raises(FileExistsError, match=r"--out .*clip.npz: another process is writing it now"):
        with staged_files.output_locks({"--out": target}):
            pass
    holder.kill()  # killed, not finished: the kernel drops its lock
    holder.wait()
    with staged_files.output_locks({"--out": target}):
        assert staged_files.lock_path(target).exists()
    assert not staged_files.lock_path(target).exists()


# ---------------------------------------------------------------- names and untrusted files


def test_a_job_name_over_the_limit_fails_alone(tiny_bundle, tmp_path, capsys):
    long_name = "x" * 300
    jobs = tmp_path / "jobs.jsonl"
    jobs.write_text(json.dumps({"caption": "walk", "frames": 40, "name": long_name}) + "\n" +
                    json.dumps({"caption": "walk", "frames": 40, "name": "short"}) + "\n")
    code, _, err = run(["batch", str(jobs), "--bundle", tiny_bundle["bundle"], "--out", str(tmp_path / "out")], capsys)
    assert code == 1 and "Traceback" not in err
    assert f"failed {long_name}: {jobs}:1: name: 300 bytes in UTF-8, more than the " \
           f"{staged_files.MAX_STEM_BYTES} a name may have" in err, err
    assert "1 done, 0 skipped (already complete), 1 failed" in err
    assert (tmp_path / "out" / "short.npz").exists()
    with pytest.raises(ValueError, match="name: 226 bytes"):  # multi-byte characters count as bytes
        cli.parse_job({"caption": "walk", "name": "é" * 113}, 0)
    assert cli.parse_job({"caption": "walk", "name": "é" * 112}, 0)["name"] == "é" * 112


def test_an_out_name_over_the_limit_is_refused_before_loading(tiny_bundle, tmp_path, capsys):
    out = tmp_path / ("y" * 240 + ".npz")
    code, _, err = run(generate_args(tiny_bundle["bundle"], str(out)), capsys)
    assert code == 1 and "the file name: 240 bytes in UTF-8" in err, err


def test_random_bytes_to_render_get_no_unsafe_advice(tmp_path, capsys):
    bad = tmp_path / "noise.npz"
    bad.write_bytes(np.random.default_rng(0).bytes(4096))
    code, _, err = run(["render", str(bad)], capsys)
    assert code == 1 and f"clip: {bad} is not a readable .npz" in err, err
    assert "allow_pickle" not in err and not (tmp_path / "noise.mp4").exists()


def test_a_rerun_of_batch_replaces_a_broken_mp4_it_finds(tiny_bundle, tmp_path, capsys):
    jobs = tmp_path / "jobs.jsonl"
    jobs.write_text(json.dumps({"caption": "walk", "frames": 40, "name": "one"}) + "\n")
    argv = ["batch", str(jobs), "--bundle", tiny_bundle["bundle"], "--out", str(tmp_path / "out"), "--mp4"]
    assert run(argv, capsys)[0] == 0
    mp4 = tmp_path / "out" / "one.mp4"
    assert video.count_frames(mp4) == 40
    mp4.write_bytes(mp4.read_bytes()[: mp4.stat().st_size // 3])  # what a full disk left before this round
    code, _, err = run(argv, capsys)
    assert code == 0 and "1 done, 0 skipped" in err, err
    assert video.count_frames(mp4) == 40
    code, _, err = run(argv, capsys)
    assert code == 0 and "0 done, 1 skipped" in err, err
