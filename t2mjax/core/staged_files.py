"""Output files that are whole or absent, and never replaced behind a user's back.

A file is written under a staging name unique to this process (`staging_path`), checked, then given its final
name by `commit`, which refuses to replace a file that appeared meanwhile unless told to. `output_locks` holds
an fcntl lock beside each output while a run writes it, so a second process aiming at the same file is refused
at once instead of racing the first (the lock is the kernel's: it goes away with the process, even after kill -9).
"""

import contextlib
import errno
import fcntl
import os
import pathlib
import re
import secrets
import shutil

NAME_MAX_BYTES = 255  # one path component on Linux and macOS file systems
# ".{stem}.partial-{pid}-{8 hex}{suffix}": the longest name made from a stem (pids stay below 2**22 = 7 digits).
STAGING_EXTRA_BYTES = len(".") + len(".partial-") + 7 + len("-") + 8
LONGEST_SUFFIX_BYTES = len(".lock") + len(".mp4")  # a lock file ".{stem}.mp4.lock" or a staged ".mp4"
MAX_STEM_BYTES = NAME_MAX_BYTES - max(STAGING_EXTRA_BYTES + len(".mp4"), len(".") + LONGEST_SUFFIX_BYTES)


def check_stem(stem, field):
    """A file name stem short enough for every file made from it (outputs, staging names, lock files)."""
    size = len(stem.encode("utf-8", "surrogateescape"))
    if size > MAX_STEM_BYTES:
        raise ValueError(f"{field}: {size} bytes in UTF-8, more than the {MAX_STEM_BYTES} a name may have (the "
                         f"file system allows {NAME_MAX_BYTES} per file name, less room for the suffix and the "
                         f"staging name)")
    return stem


def staging_path(final):
    """A hidden name beside `final`, unique to this process and call, with final's suffix (ffmpeg reads it)."""
    final = pathlib.Path(final)
    return final.with_name(f".{final.stem}.partial-{os.getpid()}-{secrets.token_hex(4)}{final.suffix}")


# staging_path's names, and the old folder staged_directory retires before removing it.
STAGING_NAME = re.compile(r"^\..+\.(partial|replaced)-(?P<pid>[0-9]+)-[0-9a-f]{8}(\.[^.]+)?$")


def _process_alive(pid):
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's process: alive
        return True
    return True


def remove_stale_staging(directory):
    """Remove the staging files and folders in `directory` whose process is gone (a run killed with SIGKILL or
    a power cut cannot remove its own); returns their names. A live process' staging is left alone, so this is
    safe beside other writers (a pid from another host that is alive here is kept too: conservative)."""
    removed = []
    directory = pathlib.Path(directory)
    for entry in sorted(directory.iterdir()) if directory.is_dir() else []:
        match = STAGING_NAME.match(entry.name)
        if match is None or _process_alive(int(match["pid"])):
            continue
        if entry.is_dir() and not entry.is_symlink():
            shutil.rmtree(entry, ignore_errors=True)
        else:
            entry.unlink(missing_ok=True)
        removed.append(entry.name)
    return removed


def commit(staging, final, replace=False):
    """Give the complete file `staging` its final name. Without `replace`, a file already at `final` (written
    by someone else since the run began) is kept and FileExistsError names it; staging is removed either way."""
    staging, final = pathlib.Path(staging), pathlib.Path(final)
    try:
        if replace:
            os.replace(staging, final)
            return final
        try:
            os.link(staging, final)  # atomic and refuses an existing name, unlike rename
        except FileExistsError:
            raise FileExistsError(f"{final}: appeared while this run was writing it (another process?); it was "
                                  f"kept, not replaced (pass --force to overwrite)") from None
        except OSError as error:
            if error.errno not in (errno.EPERM, errno.EOPNOTSUPP, errno.EXDEV, errno.EMLINK):
                raise
            if final.exists():  # a file system without hard links: check, then rename
                raise FileExistsError(f"{final}: appeared while this run was writing it; it was kept, not "
                                      f"replaced (pass --force to overwrite)") from None
            os.replace(staging, final)
        return final
    finally:
        staging.unlink(missing_ok=True)


@contextlib.contextmanager
def staged_file(final, replace=True):
    """Yield a staging path beside `final` to write the whole file to; on success `commit` gives it its final
    name (replacing an old file unless replace=False), on failure it is removed."""
    staging = staging_path(final)
    try:
        yield staging
    except BaseException:
        staging.unlink(missing_ok=True)
        raise
    commit(staging, final, replace)


def lock_path(final):
    final = pathlib.Path(final)
    return final.with_name(f".{final.name}.lock")


@contextlib.contextmanager
def output_locks(paths):
    """Hold an exclusive lock beside each of {label: path} for the block; a path another process holds raises
    FileExistsError naming it. The lock files are removed on the way out."""
    held = []
    try:
        for label, path in paths.items():
            lock = lock_path(path)
            lock.parent.mkdir(parents=True, exist_ok=True)
            descriptor = os.open(lock, os.O_RDWR | os.O_CREAT, 0o644)
            try:
                fcntl.flock(descriptor, fcntl.LOCK_EX | fcntl.LOCK_NB)
                # The holder before us may have removed the file we opened: then our lock guards nothing.
                if os.fstat(descriptor).st_ino != os.stat(lock).st_ino:
                    raise BlockingIOError
            except (BlockingIOError, FileNotFoundError):
                os.close(descriptor)
                raise FileExistsError(f"{label} {path}: another process is writing it now (lock {lock}); wait "
                                      f"for it to finish or choose another name") from None
            held.append((lock, descriptor))
        yield
    finally:
        for lock, descriptor in reversed(held):
            lock.unlink(missing_ok=True)
            os.close(descriptor)


def check_new_directory(final, force, field="--out"):
    """A folder to create whole: refused when it exists (unless force) or is a file. Nothing is written."""
    final = pathlib.Path(final)
    if final.exists() and not final.is_dir():
        raise ValueError(f"{field} {final}: is a file; give a folder to create")
    if final.is_dir() and not force:
        raise FileExistsError(f"{field} {final}: already exists (pass --force to replace it)")
    return final


@contextlib.contextmanager
def staged_directory(final, replace=False):
    """Yield a hidden folder beside `final` to fill; on success it becomes `final` (the old one, with replace,
    is removed only after that), on failure it is removed. Never a mix of old and new files."""
    final = pathlib.Path(final)
    final.parent.mkdir(parents=True, exist_ok=True)
    staging = staging_path(final)
    staging.mkdir()
    try:
        yield staging
        retired = None
        if final.exists():
            if not replace:
                raise FileExistsError(f"{final}: appeared while this run was writing it (another process?); it was "
                                      f"kept, not replaced (pass --force to overwrite)")
            retired = final.with_name(f".{final.name}.replaced-{os.getpid()}-{secrets.token_hex(4)}")
            os.rename(final, retired)
        os.rename(staging, final)
        if retired is not None:
            shutil.rmtree(retired)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
