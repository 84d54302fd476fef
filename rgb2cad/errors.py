"""One line for an error that no stage expected: what it was and, where one is known, the fix.

Beside `images` at the bottom of the layers: it imports nothing else of rgb2cad.
"""

from __future__ import annotations


def fix_for(exc: BaseException) -> str:
    """The fix to suggest for an unexpected exc, by its kind; '' where none is known."""
    if isinstance(exc, ImportError):
        # A missing module at run time is a broken or partial install, never the user's data
        # (numba reports scipy's absence this way only when a kernel is first compiled).
        return ("a package this environment lacks: `pip install -e .` (or `pip install "
                "rgb2cad`) again in it; if that does not bring it, rgb2cad fails to declare "
                "it, please report it")
    if isinstance(exc, MemoryError):
        return "out of memory: a smaller --size, fewer objects, or fewer --workers"
    if isinstance(exc, OSError):
        return "check the free disk space and the permissions of the output folder"
    return ""


def one_line(exc: BaseException, where: str, expected: tuple, command: str) -> str:
    """The line an error of `where` ends with: an expected error's own message (the stages'
    name the file and the fix; a KeyError's is its argument), else describe_unexpected's
    with how to see the traceback (`rgb2cad -v COMMAND`)."""
    if isinstance(exc, expected):
        message = exc.args[0] if isinstance(exc, KeyError) and exc.args else str(exc)
        return f"{where}: {' '.join(str(message).split())}" if where else str(message)
    return describe_unexpected(exc, where) + f" (`rgb2cad -v {command}` logs the traceback)"


def describe_unexpected(exc: BaseException, where: str = "") -> str:
    """'WHERE: unexpected Kind: message; fix: ...' in one line (the message's own newlines
    folded), for a log line or a command's error."""
    message = " ".join(str(exc).split()) or "(no message)"
    line = f"{where}: " if where else ""
    line += f"unexpected {type(exc).__name__}: {message}"
    fix = fix_for(exc)
    return f"{line}; fix: {fix}" if fix else line
