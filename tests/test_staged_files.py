"""core/staged_files.remove_stale_staging: what a killed run left is removed, a live writer's files are not."""

import os
import subprocess
import sys

from t2mjax.core import staged_files


def _dead_pid():
    child = subprocess.Popen([sys.executable, "-c", "pass"])
    child.wait()
    return child.pid


def test_only_the_staging_of_gone_processes_is_removed(tmp_path):
    dead, alive = _dead_pid(), os.getpid()
    stale_file = tmp_path / f".clip003.partial-{dead}-0123abcd.npz"
    stale_video = tmp_path / f".clip003.partial-{dead}-89abcdef.mp4"
    stale_folder = tmp_path / f".bundle.partial-{dead}-00ff00ff"
    retired_folder = tmp_path / f".bundle.replaced-{dead}-11ee11ee"
    live = staged_files.staging_path(tmp_path / "clip004.npz")
    kept = [tmp_path / "clip003.npz", tmp_path / ".clip003.npz.lock", tmp_path / f".notes.partial-{dead}.npz", live]
    for path in (stale_file, stale_video, *kept):
        path.write_bytes(b"x")
    for folder in (stale_folder, retired_folder):
        folder.mkdir()
        (folder / "inside.json").write_text("{}")
    assert f"partial-{alive}-" in live.name
    removed = staged_files.remove_stale_staging(tmp_path)
    assert removed == sorted(p.name for p in (stale_file, stale_video, stale_folder, retired_folder))
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(p.name for p in kept)
    assert staged_files.remove_stale_staging(tmp_path) == []
    assert staged_files.remove_stale_staging(tmp_path / "absent") == []
