"""One writer at a time: a second render into a cache that another is writing would delete
the first one's temporary files (they look like the leftovers of a killed run), and two
merges into one repository would each drop the other's objects. The second waits (or, asked
not to, fails naming the first); the operating system frees a killed holder's lock."""

from __future__ import annotations

import contextlib
import os
import time
from collections.abc import Callable, Iterator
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
def file_lock(path: Path, what: str, wait: bool = False,
              on_wait: Callable[[str], None] | None = None) -> Iterator[None]:
    """Hold an exclusive lock on the file `path` while the block runs. Where another
    process holds it: with `wait`, wait for it (telling `on_wait` who holds it), else
    CacheLockedError naming the holder (`what` and its pid, as the holder wrote them)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a+") as handle:
        if not _try_lock(handle):
            handle.seek(0)
            holder = handle.read().strip() or "another process"
            if not wait:
                raise CacheLockedError(f"{path.parent}: {holder} is writing to this folder; "
                                       "wait for it to finish, or give another output folder")
            if on_wait is not None:
                on_wait(holder)
            while not _try_lock(handle):
                time.sleep(0.2)
        handle.seek(0)
        handle.truncate()
        handle.write(f"{what} (pid {os.getpid()})\n")
        handle.flush()
        yield


def exclusive_lock(folder: Path, what: str, wait: bool = False,
                   on_wait: Callable[[str], None] | None = None) -> Iterator[None]:
    """file_lock on FOLDER/.lock: one writer per folder."""
    return file_lock(Path(folder) / LOCK_NAME, what, wait, on_wait)
