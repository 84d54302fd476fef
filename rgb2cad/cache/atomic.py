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


def remove_stale_temporaries(folder: Path) -> int:
    """Delete `*.tmp-*` files left in `folder` by killed runs; returns how many."""
    count = 0
    for tmp in Path(folder).glob("*.tmp-*"):
        tmp.unlink(missing_ok=True)
        count += 1
    return count
