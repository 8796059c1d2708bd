"""Issue 32, data-layer items: symlink loops in a SRC folder (6) and an --out that cannot be written (9) get
named errors instead of raw tracebacks."""

import errno
import os

import numpy as np

from t2mjax import cli
from t2mjax.data import build, records


def _one_clip(folder, examples_dir):
    folder.mkdir(parents=True)
    data = np.load(examples_dir / "05_root_path" / "motion.npz")
    np.savez(folder / "clip.npz", posed_joints=data["posed_joints"][:30], global_rot_mats=data["global_rot_mats"][:30])
    (folder / "clip.txt").write_text("a person walks\n")


def test_symlink_loops_are_named_and_not_followed(examples_dir, tmp_path):
    source = tmp_path / "src"
    _one_clip(source / "real", examples_dir)
    (source / "self").symlink_to("self")  # a link to itself
    (source / "real" / "up").symlink_to("..", target_is_directory=True)  # a folder cycle
    (source / "a").symlink_to("b")
    (source / "b").symlink_to("a")  # two links pointing at each other
    report = build.build_dataset([source], tmp_path / "ds", batch_size=2)
    loops = sorted((entry["source"], entry["reason"]) for entry in report.skipped)
    assert loops == [(str(source / name), records.SYMLINK_LOOP) for name in ("a", "b", "real/up", "self")]
    assert report.clips == 1 and report.encoded == ["src/real/clip"]
    detail = next(e["detail"] for e in report.skipped if e["source"].endswith("real/up"))
    assert "links back to" in detail and str(source) in detail


def test_an_out_that_cannot_be_written_fails_before_reading(examples_dir, tmp_path, monkeypatch, capsys):
    source = tmp_path / "src"
    _one_clip(source, examples_dir)

    def read_only(*args, **kwargs):
        raise OSError(errno.EROFS, os.strerror(errno.EROFS))

    monkeypatch.setattr(build.tempfile, "TemporaryFile", read_only)
    monkeypatch.setattr(build.discover, "find_sources", lambda *a, **k: (_ for _ in ()).throw(AssertionError))
    status = cli.main(["data", "build", str(source), "--out", str(tmp_path / "ds"), "--quiet"])
    error = capsys.readouterr().err
    assert status == 1
    assert error.strip() == (f"t2mjax data: error: out: cannot write the dataset to {tmp_path / 'ds'}: "
                             f"Read-only file system")


def test_an_out_below_a_file_is_named(examples_dir, tmp_path, capsys):
    source = tmp_path / "src"
    _one_clip(source, examples_dir)
    (tmp_path / "file").write_text("")
    status = cli.main(["data", "build", str(source), "--out", str(tmp_path / "file" / "ds"), "--quiet"])
    assert status == 1
    assert (f"out: cannot write the dataset to {tmp_path / 'file' / 'ds'}: {tmp_path / 'file'} is not a folder"
            in capsys.readouterr().err)
