"""Writing files so that a crash, ``kill -9`` or full disk never leaves a half-written file
under its final name, and the file that was there before stays whole."""

import os
from pathlib import Path


def fsync_dir(path: Path) -> None:
    """Makes a rename in directory ``path`` durable (where the platform allows)."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def temporary_path(path: Path) -> Path:
    return path.with_name(path.name + ".tmp")


def write_atomically(path: str | Path, data: bytes | str) -> None:
    """Writes ``data`` (bytes, or text as UTF-8) to ``path``: to ``path``.tmp with plain
    file I/O (a full disk is an ordinary ``OSError``), fsynced, then renamed over ``path``.
    On any error the temporary file is removed and ``path`` keeps what it held."""
    path = Path(path)
    if isinstance(data, str):
        data = data.encode()
    tmp = temporary_path(path)
    try:
        with open(tmp, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    fsync_dir(path.parent)


def check_output_file(path: str | Path) -> str:
    """'' if a file can be written at ``path`` (its folder exists and ``path`` is no
    folder), else why not: a command checks before its work, not after it."""
    path = Path(path)
    if path.is_dir():
        return f"{path} is a folder: give a file name"
    if not path.parent.is_dir():
        return f"{path.parent} does not exist: make the folder first or write elsewhere"
    return ""
