"""Errors of the execution layer (a module without heavy imports: the CLI catches them at
start)."""

from __future__ import annotations

from pathlib import Path


class RunError(RuntimeError):
    """A run refused before any case started (bad worker count, unreachable scheduler);
    nothing was computed and no archive written."""


class Interrupted(KeyboardInterrupt):
    """A run stopped by Ctrl-C or SIGTERM after it wrote the archive of what was done.

    Attributes:
        why: what stopped it ('SIGTERM', 'SIGINT' or the interrupt's text).
        archive: the archive written.
        store: the store directory holding every finished case.
        n_done: distinct cases finished (reused or run now); n_cases: distinct cases.
    """

    def __init__(self, why: str, archive: Path, store: Path, n_done: int, n_cases: int) -> None:
        super().__init__(why)
        self.why, self.archive, self.store = why, archive, store
        self.n_done, self.n_cases = n_done, n_cases

    def message(self) -> str:
        left = self.n_cases - self.n_done
        return (f"stopped ({self.why}): archive of {self.n_done} of {self.n_cases} cases "
                f"written to {self.archive}" + (f" (the other {left} 'missing')" if left else "")
                + f"; finished cases are in the store {self.store}; run the same command "
                "again to resume")


class WriteFailed(OSError):
    """A file of the store could not be written (full disk, quota, read-only file system).

    An ``OSError`` with the errno, the system's message and the file (``OSError(errno,
    strerror, filename)``), so it crosses from a dask worker to the run intact. The run stops at
    the first one: every later write would fail the same way.
    """

    def describe(self) -> str:
        return f"cannot write {self.filename}: {self.strerror or self}"


class RunStopped(RuntimeError):
    """A run stopped by a write error (``WriteFailed``), after it wrote what it still could.

    Attributes:
        cause: the write error.
        store: the store directory; n_stored: distinct cases of the study it holds (intact).
        n_cases: distinct cases of the study.
        archive: the archive written, or None; archive_error: why none was written.
    """

    def __init__(self, cause: WriteFailed, store: Path, n_stored: int, n_cases: int,
                 archive: Path | None, archive_error: str = "") -> None:
        super().__init__(cause.describe())
        self.cause, self.store, self.n_stored, self.n_cases = cause, store, n_stored, n_cases
        self.archive, self.archive_error = archive, archive_error

    def message(self) -> str:
        if self.archive is not None:
            arch = (f"archive of {self.n_stored} of {self.n_cases} cases written to "
                    f"{self.archive}")
        elif self.archive_error:
            arch = f"no archive written ({self.archive_error})"
        else:  # the archive was the write that failed
            arch = "no archive written (an earlier one, if any, is left as it was)"
        return (f"stopped: {self.cause.describe()}; the store {self.store} is intact and keeps "
                f"the {self.n_stored} of {self.n_cases} cases finished before; {arch}; free "
                "space and run the same command again to resume")
