"""Standard output of a command: closed at start, or failing on write, said in one line.

Contract: ``run_guarded(func, args)`` calls a command with ``sys.stdout`` wrapped so that an
``OSError`` while writing or flushing it (a full device, an I/O error; not a closed pipe, which
``BrokenPipeError`` reports as before) becomes ``StdoutFailed``, and flushes it before
returning, so the failure is seen while the CLI can still say it (Python's own final flush
would print "Exception ignored …" and exit 120). A process started with standard output closed
(``repose info A.nc >&-``) has ``sys.stdout`` None: ``stdout_closed()`` tells, and the CLI
refuses to start rather than print nothing and exit 0.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Callable
from typing import Any


class StdoutFailed(OSError):
    """Writing standard output failed (the system's errno and message)."""

    def describe(self) -> str:
        return f"cannot write standard output: {self.strerror or self}"


class _Guarded:
    """A text stream whose write and flush failures are ``StdoutFailed``."""

    def __init__(self, stream: Any) -> None:
        self._stream = stream

    def write(self, text: str) -> int:
        try:
            return int(self._stream.write(text))
        except BrokenPipeError:
            raise
        except OSError as e:
            raise StdoutFailed(e.errno, e.strerror or str(e)) from e

    def flush(self) -> None:
        try:
            self._stream.flush()
        except BrokenPipeError:
            raise
        except OSError as e:
            raise StdoutFailed(e.errno, e.strerror or str(e)) from e

    def __getattr__(self, name: str) -> Any:
        return getattr(self._stream, name)


def stdout_closed() -> bool:
    """Whether the process was started with standard output closed."""
    return sys.stdout is None


def run_guarded(func: Callable[[Any], Any], args: Any) -> int:
    """``func(args)`` as an exit code, with standard output guarded (module docstring)."""
    real = sys.stdout
    sys.stdout = _Guarded(real)
    try:
        code = int(func(args) or 0)
        sys.stdout.flush()
        return code
    finally:
        sys.stdout = real


def silence_stdout() -> None:
    """Point file descriptor 1 at /dev/null, so the interpreter's final flush of what could
    not be written does not fail again."""
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError, AttributeError):  # no real stdout (a test's capture)
        pass
    finally:
        os.close(devnull)
