"""One writer per cache folder: a second render into a cache that another is writing would
delete the first one's temporary files (they look like the leftovers of a killed run)."""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator
from pathlib import Path

LOCK_NAME = ".lock"


class CacheLockedError(RuntimeError):
    """Another process is writing to the folder."""


def _try_lock(handle) -> bool:
    """Take a non-blocking exclusive lock on an open file; False if another process has it.
    The operating system drops it when the process ends, killed or not."""
    try:
        import fcntl
    except ImportError:  # Windows
        import msvcrt

        try:
            msvcrt.locking(handle.fileno(), msvcrt.LK_NBLCK, 1)
        except OSError:
            return False
        return True
    try:
        fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        return False
    return True


@contextlib.contextmanager
def exclusive_lock(folder: Path, what: str) -> Iterator[None]:
    """Hold FOLDER/.lock while the block runs; CacheLockedError naming the holder (`what` and
    its pid, as the holder wrote them) if another process holds it."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    with open(folder / LOCK_NAME, "a+") as handle:
        if not _try_lock(handle):
            handle.seek(0)
            holder = handle.read().strip() or "another process"
            raise CacheLockedError(f"{folder}: {holder} is writing to this folder; wait for it "
                                   "to finish, or give another output folder")
        handle.seek(0)
        handle.truncate()
        handle.write(f"{what} (pid {os.getpid()})\n")
        handle.flush()
        yield
