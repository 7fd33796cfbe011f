"""One jbc run per output folder: an exclusive, non-blocking lock file that dies with its process.

``with hold(path, "jbc simulate"):`` takes ``path`` (e.g. ``out/.jbc.lock``)
with ``fcntl.flock``; a second holder is refused at once with `LockHeld`
naming the first one's pid and command (written into the file). The
operating system drops the lock when the process ends, however it ends, so
a killed run never leaves a folder locked; a clean exit also removes the
file (the CLI turns SIGTERM into an interrupt, so a terminated run exits
cleanly; only SIGKILL leaves the file, unlocked, for the next run to take). Standard library only (the CLI imports it before anything heavy).
On a platform without ``fcntl`` (Windows) no lock is taken.
"""

from __future__ import annotations

import contextlib
import os
from pathlib import Path

try:
    import fcntl
except ImportError:  # Windows: no advisory locks here
    fcntl = None

__all__ = ["LockHeld", "hold"]


class LockHeld(RuntimeError):
    """The lock file is held by another process; ``pid`` and ``command`` say which (``None`` if unknown)."""

    def __init__(self, path: Path, pid: int | None, command: str | None):
        self.path, self.pid, self.command = path, pid, command
        who = ", ".join(x for x in (f"pid {pid}" if pid is not None else "", command or "") if x) or "unknown"
        super().__init__(f"{path}: held by another jbc run ({who})")


def _holder(fd: int) -> tuple[int | None, str | None]:
    """``(pid, command)`` as the holder wrote them (``None`` where not yet written or unreadable)."""
    try:
        os.lseek(fd, 0, os.SEEK_SET)
        text = os.read(fd, 4096).decode("utf-8", "replace")
    except OSError:
        return None, None
    lines = text.splitlines()
    pid = int(lines[0]) if lines and lines[0].strip().isdigit() else None
    return pid, (lines[1].strip() or None) if len(lines) > 1 else None


@contextlib.contextmanager
def hold(path: str | os.PathLike, command: str):
    """Hold the lock file ``path`` (created if absent) for the ``with`` block.

    Args:
      path: the lock file; its folder must exist.
      command: what holds it, for the message of a refused second holder.

    Raises:
      LockHeld: another process holds it.
      OSError: the file cannot be created or opened.
    """
    path = Path(path)
    if fcntl is None:
        yield path
        return
    for _ in range(10):
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            pid, cmd = _holder(fd)
            os.close(fd)
            raise LockHeld(path, pid, cmd) from None
        except BaseException:
            os.close(fd)
            raise
        # a holder that was releasing may have removed the file we opened: lock the one on disk
        try:
            same = os.stat(path).st_ino == os.fstat(fd).st_ino
        except FileNotFoundError:
            same = False
        if same:
            break
        os.close(fd)
    else:
        raise LockHeld(path, None, None)
    try:
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n{command}\n".encode())
        yield path
    finally:
        with contextlib.suppress(OSError):
            path.unlink()  # still locked: a newcomer that opened it retries on the new file
        os.close(fd)
