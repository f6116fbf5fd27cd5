"""Errors of the execution layer (a module without heavy imports: the CLI catches them at
start).

Infrastructure faults (a failed write, a lost scheduler, a store that went away, workers that
kept dying) are never a case's failure: nothing is recorded for the cases they touch, the run
says in one line what happened, exits non-zero, and the next plain run computes those cases.
Each such cause has ``describe()`` (what happened, naming the path or the scheduler) and
``advice()`` (what to do before running again).
"""

from __future__ import annotations

import errno as errnos
from pathlib import Path


class RunError(RuntimeError):
    """A run refused before any case started (bad worker count, unreachable scheduler, an
    output or store path that cannot be used); nothing was computed and no archive written."""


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
    """A file could not be written (full disk, quota, read-only file system, its folder gone).

    An ``OSError`` with the errno, the system's message and the file (``OSError(errno,
    strerror, filename)``), so it crosses from a dask worker to the run intact. The run stops at
    the first one: every later write would fail the same way.
    """

    def describe(self) -> str:
        return f"cannot write {self.filename}: {self.strerror or self}"

    def advice(self) -> str:
        if self.errno in (errnos.ENOSPC, errnos.EDQUOT):
            return "free space and run the same command again to resume"
        if self.errno in (errnos.EROFS, errnos.EACCES, errnos.EPERM):
            return "make it writable (or choose another --store or -o) and run the same " \
                   "command again to resume"
        if self.errno == errnos.ENOENT:
            return "put the folder back (or give its new place with --store or -o) and run " \
                   "the same command again to resume"
        return "fix the cause and run the same command again to resume"


class StoreGone(WriteFailed):
    """The store's folder went away while the run ran (moved, deleted): a worker found its
    ``cases`` folder missing, or records the run finished are no longer there."""

    def __init__(self, folder: Path, detail: str) -> None:
        super().__init__(errnos.ENOENT, f"the store's folder is gone ({detail}; moved or "
                                        "deleted while the run ran?)", str(folder))
        self.folder, self.detail = Path(folder), detail

    def __reduce__(self) -> tuple[type, tuple[Path, str]]:  # crosses from a dask worker
        return (type(self), (self.folder, self.detail))

    def describe(self) -> str:
        return f"store {self.filename}: {self.strerror}"


class ClusterLost(RuntimeError):
    """The dask scheduler, or the run's connection to it, was lost while cases ran (the
    scheduler killed, its machine down, the network), or it cancelled the run's tasks.
    distributed cancels every future of a client whose scheduler connection drops, so nothing
    queued or running survives it: the run stops at once instead of waiting for a scheduler
    that may never come back (README, "What survives what")."""

    def describe(self) -> str:
        return str(self)

    def advice(self) -> str:
        return ("nothing was recorded for the cases that were queued or running; start the "
                "scheduler and its workers again (or run without --scheduler) and run the "
                "same command again to compute them")


Infrastructure = WriteFailed | ClusterLost


class RunStopped(RuntimeError):
    """A run stopped by an infrastructure fault (``WriteFailed``, ``StoreGone``,
    ``ClusterLost``), after it wrote what it still could.

    Attributes:
        cause: the fault.
        store: the store directory; n_stored: distinct cases of the study it holds (intact).
        n_cases: distinct cases of the study.
        archive: the archive written, or None; archive_error: why none was written.
    """

    def __init__(self, cause: Infrastructure, store: Path, n_stored: int, n_cases: int,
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
        if isinstance(self.cause, StoreGone):
            kept = ("the cases finished before are in the store wherever it went, none was "
                    "recorded as failed")
        else:
            kept = (f"the store {self.store} is intact and keeps the {self.n_stored} of "
                    f"{self.n_cases} cases finished before")
        return f"stopped: {self.cause.describe()}; {kept}; {arch}; {self.cause.advice()}"


class CasesLost(RuntimeError):
    """Cases a run could not compute for reasons outside them (their worker process died on
    every attempt: ``KilledWorker``; their task was lost), while the rest of the study ran.
    Nothing is recorded for them: the next plain run computes them again.

    Attributes:
        lost: (case label, why) of each; archive: the archive written (or None); store;
        n_stored, n_cases: as ``RunStopped``.
    """

    def __init__(self, lost: list[tuple[str, str]], archive: Path | None, store: Path,
                 n_stored: int, n_cases: int) -> None:
        super().__init__(f"{len(lost)} case(s) not computed")
        self.lost, self.archive, self.store = lost, archive, store
        self.n_stored, self.n_cases = n_stored, n_cases

    def message(self) -> str:
        whys = sorted({why for _label, why in self.lost})
        shown = "; ".join(label for label, _why in self.lost[:5])
        more = f" and {len(self.lost) - 5} more" if len(self.lost) > 5 else ""
        left = self.n_cases - self.n_stored
        arch = (f"archive of {self.n_stored} of {self.n_cases} cases written to {self.archive}"
                + (f" (the other {left} 'missing')" if left else "")
                if self.archive is not None else "no archive written")
        return (f"{len(self.lost)} case(s) not computed, for reasons outside the case "
                f"({' / '.join(whys)}): {shown}{more}; nothing was recorded for them; the store "
                f"{self.store} keeps the {self.n_stored} of {self.n_cases} cases finished; "
                f"{arch}; run the same command again to compute them")
