"""Log lines of the command line on stderr, beside its progress bars."""

from __future__ import annotations

import logging
import sys


class _TqdmHandler(logging.Handler):
    """Log lines on stderr that do not tear through a running progress bar."""

    def emit(self, record: logging.LogRecord) -> None:
        from tqdm import tqdm

        try:
            tqdm.write(self.format(record), file=sys.stderr)
        except Exception:
            self.handleError(record)


def setup_logging(verbose: int, quiet: bool) -> None:
    level = logging.ERROR if quiet else (logging.DEBUG if verbose else logging.INFO)
    handler = _TqdmHandler()
    handler.setFormatter(logging.Formatter("%(levelname)s: %(message)s"))
    root = logging.getLogger("rgb2cad")
    root.handlers[:] = [handler]
    root.setLevel(level)
    root.propagate = False
    # trimesh prints a traceback for every texture it cannot find (BOP models name one);
    # the geometry still loads, so only its errors are worth showing.
    logging.getLogger("trimesh").setLevel(logging.DEBUG if verbose > 1 else logging.CRITICAL)


def click_error(exc: Exception, command: str, expected: tuple) -> Exception:
    """The one line a command ends with on exc: the message of an expected error (the
    stages' own name the file and the fix; a KeyError's is its argument), else
    errors.describe_unexpected's, the traceback logged at debug level (`-v`)."""
    import click

    from rgb2cad.errors import one_line

    if isinstance(exc, click.exceptions.Exit | click.ClickException | click.Abort):
        return exc
    if isinstance(exc, expected):
        return click.ClickException(one_line(exc, "", expected, command))
    logging.getLogger("rgb2cad").debug("%s failed", command, exc_info=True)
    return click.ClickException(one_line(exc, command, expected, command))
