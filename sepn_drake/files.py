"""Writing files so that a crash, ``kill -9`` or full disk never leaves a half-written file
under its final name, and the file that was there before stays whole; and the one line a
command ends with when a write fails (``write_failure``)."""

import errno
import io
import os
from pathlib import Path

# What a failed write says to do, by errno: the disk (or a quota, or a size limit) is full.
DISK_FULL = {errno.ENOSPC: "The disk is full: free space",
             errno.EDQUOT: "The disk quota is used up: free space",
             errno.EFBIG: "The file is over a size limit (of the file system, or the process's "
                          "ulimit -f): raise it"}


class WriteError(OSError):
    """Writing ``filename`` failed (a full disk, a quota, a size limit, an I/O error) and
    nothing partial was left: the file holds what it held before, or is still absent."""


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


def temporary_path(path: Path, unique: bool = False) -> Path:
    return path.with_name(path.name + (f".tmp-{os.getpid()}" if unique else ".tmp"))


def write_atomically(path: str | Path, data: bytes | str, unique: bool = False) -> None:
    """Writes ``data`` (bytes, or text as UTF-8) to ``path``: to ``path``.tmp with plain
    file I/O (a full disk is an ordinary ``OSError``), fsynced, then renamed over ``path``.
    On any error the temporary file is removed and ``path`` keeps what it held; an
    ``OSError`` is raised as a ``WriteError`` naming ``path``. ``unique``: the temporary
    file is ``path``.tmp-<pid>, for a file that processes sharing a folder write at once."""
    path = Path(path)
    if isinstance(data, str):
        data = data.encode()
    tmp = temporary_path(path, unique)
    try:
        with open(tmp, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException as e:
        tmp.unlink(missing_ok=True)
        if isinstance(e, OSError) and not isinstance(e, WriteError):
            raise WriteError(e.errno, e.strerror or str(e), str(path)) from e
        raise
    fsync_dir(path.parent)


def save_figure(figure, path: str | Path, dpi: int = 120, unique: bool = False) -> None:
    """Saves a matplotlib ``figure`` to ``path`` (its format by the suffix) with
    ``write_atomically``: rendered in memory, so a full disk leaves no half-written image."""
    buffer = io.BytesIO()
    figure.savefig(buffer, format=Path(path).suffix.lstrip(".") or None, dpi=dpi)
    write_atomically(path, buffer.getvalue(), unique)


def write_failure(error: OSError, kept: str, resume: str, path: str | Path | None = None) -> str:
    """The one line a command ends with when writing ``path`` (default the error's
    ``filename``) failed with ``error`` and nothing partial was left: the file and why, what
    it holds now, what else is kept (``kept``: "the finished runs are kept") and what to
    do: free space (on a full disk) and rerun the same command, which then ``resume``s
    ("to servo only the runs left")."""
    path = Path(path if path is not None else error.filename)
    why = (f"[Errno {error.errno}] {error.strerror}" if error.errno
           else error.strerror or str(error))
    holds = "still holds what it held before" if path.exists() else "was not written"
    todo = DISK_FULL.get(error.errno, "Fix that")
    return (f"Writing {path} failed ({why}): nothing partial is left and {path.name} "
            f"{holds}; {kept}. {todo} and rerun the same command {resume}.")


def check_output_file(path: str | Path) -> str:
    """'' if a file can be written at ``path`` (its folder exists and ``path`` is no
    folder), else why not: a command checks before its work, not after it."""
    path = Path(path)
    if path.is_dir():
        return f"{path} is a folder: give a file name"
    if not path.parent.is_dir():
        return f"{path.parent} does not exist: make the folder first or write elsewhere"
    return ""
