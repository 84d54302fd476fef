"""Helper processes that end with the process that started them.

Beside `images` at the bottom of the layers: it imports nothing else of rgb2cad.
"""

from __future__ import annotations

import os
import signal
import sys

PR_SET_PDEATHSIG = 1  # linux/prctl.h


def die_with_parent() -> None:
    """Have the kernel end this process (SIGKILL) when its parent dies, killed or not: a
    worker (an evaluation process, a Blender renderer) left behind by a killed run would go
    on using the cores for nothing. Linux only; elsewhere a no-op."""
    if not sys.platform.startswith("linux"):
        return
    import ctypes

    parent = os.getppid()
    try:
        ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
    except (OSError, AttributeError):
        return
    if os.getppid() != parent:  # the parent died before the request took effect
        os._exit(1)
