"""A small disk that fills for real: a tmpfs of a few MiB mounted for one test, on which a
write past its size fails with ENOSPC ("No space left on device") as on a full disk.

Mounting needs root (or CAP_SYS_ADMIN) and the ``mount`` command; where either is
missing, the test is skipped, saying so."""

import errno
import os
import shutil
import subprocess
from pathlib import Path

import pytest

PAGE = 4096  # tmpfs counts its size in pages


class SmallDisk:
    """``path``: the mounted folder. ``fill(leave)`` fills it but ``leave`` bytes (rounded
    up to whole pages) with a ballast file; ``free()`` deletes the ballast."""

    def __init__(self, path: Path):
        self.path = path
        self.ballast = path / "ballast"

    def fill(self, leave: int = 0) -> None:
        chunk = b"\0" * (64 * PAGE)
        with open(self.ballast, "ab", buffering=0) as f:  # unbuffered: short writes, then
            try:                                          # ENOSPC once nothing fits
                while True:
                    f.write(chunk)
            except OSError as e:
                if e.errno != errno.ENOSPC:
                    raise
        size = self.ballast.stat().st_size
        os.truncate(self.ballast, max(0, size - -(-leave // PAGE) * PAGE))

    def available(self) -> int:
        stat = os.statvfs(self.path)
        return stat.f_bavail * stat.f_frsize

    def free(self) -> None:
        self.ballast.unlink(missing_ok=True)


def mount_small_disk(folder: Path, size: str = "4m"):
    """Mounts a tmpfs of ``size`` at ``folder`` (made); pytest.skip where it cannot be."""
    if shutil.which("mount") is None or shutil.which("umount") is None:
        pytest.skip("no mount command to make a small tmpfs that fills for real")
    folder.mkdir(parents=True, exist_ok=True)
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(folder)],
                          capture_output=True, text=True)
    if done.returncode != 0:
        pytest.skip("cannot mount a small tmpfs to fill for real (needs root or "
                    f"CAP_SYS_ADMIN): {(done.stderr.strip().splitlines() or [done.returncode])[0]}")
    return SmallDisk(folder)


def unmount(disk: SmallDisk) -> None:
    if subprocess.run(["umount", str(disk.path)], capture_output=True).returncode != 0:
        subprocess.run(["umount", "-l", str(disk.path)], capture_output=True)


def error_line(proc) -> str:
    """The one line a command that failed (exit 1, no traceback) ended with on stderr."""
    assert proc.returncode == 1 and "Traceback" not in proc.stderr, proc.stderr
    return proc.stderr.strip().splitlines()[-1]
