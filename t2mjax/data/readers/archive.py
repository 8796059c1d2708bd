"""A SRC that is a tar archive (.tar, .tar.gz, .tgz, .tar.xz): unpacked into the build's scratch folder, then
walked as a folder. Members are extracted with tarfile's "data" filter, so links out of the archive, absolute
paths and device files are refused rather than written.
"""

import lzma
import pathlib
import tarfile
import zlib

from t2mjax.data import records

SUFFIXES = (".tar", ".tar.gz", ".tgz", ".tar.xz")


def is_archive(path):
    return pathlib.Path(path).name.lower().endswith(SUFFIXES)


def stem(path):
    """The archive's name without its suffix ("corpus.tar.xz" -> "corpus")."""
    name = pathlib.Path(path).name
    return name[:len(name) - len(next(s for s in SUFFIXES if name.lower().endswith(s)))]


def unpack(path, into):
    """Extract the archive at `path` into the new folder `into`; raises ClipSkipped (UNREADABLE) when it cannot."""
    into = pathlib.Path(into)
    into.mkdir(parents=True)
    try:
        with tarfile.open(path) as archive:
            archive.extractall(into, filter="data")
    except (OSError, EOFError, tarfile.TarError, lzma.LZMAError, zlib.error) as error:
        raise records.ClipSkipped(records.UNREADABLE, f"{pathlib.Path(path).name}: not a readable tar archive "
                                                      f"({error})") from None
    return into
