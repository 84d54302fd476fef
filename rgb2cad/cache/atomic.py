"""Writing files so that a reader never sees a half-written one."""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator
from pathlib import Path


def temporary_name(path: Path) -> Path:
    """`path` with `.tmp-<pid>` appended: leftovers of a killed run are recognisable
    (see `remove_stale_temporaries`)."""
    path = Path(path)
    return path.with_name(f"{path.name}.tmp-{os.getpid()}")


@contextlib.contextmanager
def atomic_path(path: Path) -> Iterator[Path]:
    """Yield a temporary path beside `path`; rename it onto `path` only if the block succeeds."""
    tmp = temporary_name(path)
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def write_text_atomic(path: Path, text: str) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(text)


class WriteError(OSError):
    """A file that could not be written (a full disk, a file-size limit); the message names
    it and the fix, and nothing half-written is left under its name or a temporary one."""


def write_bytes_atomic(path: Path, data: bytes, fix: str) -> None:
    """Write `data` to `path` through a temporary file, synced to disk, then renamed; on
    failure WriteError naming the file, its reason and `fix`."""
    path = Path(path)
    try:
        with atomic_path(path) as tmp, open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
    except OSError as exc:
        raise WriteError(f"{path}: cannot write ({exc.strerror or exc}); {fix}") from None


def remove_stale_temporaries(folder: Path) -> int:
    """Delete `*.tmp-*` files left in `folder` by killed runs; returns how many."""
    count = 0
    for tmp in Path(folder).glob("*.tmp-*"):
        tmp.unlink(missing_ok=True)
        count += 1
    return count


def remove_dead_temporaries(folder: Path, pattern: str = "*.tmp-*") -> int:
    """Delete the temporary files (temporary_name) in `folder` matching `pattern` whose
    writer has ended: those of a killed run, not of a writer still at work beside us."""
    count = 0
    for tmp in Path(folder).glob(pattern):
        pid = tmp.name.rsplit(".tmp-", 1)[-1]
        if pid.isdigit() and _alive(int(pid)):
            continue
        tmp.unlink(missing_ok=True)
        count += 1
    return count


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's process
        return True
    return pid != 0
