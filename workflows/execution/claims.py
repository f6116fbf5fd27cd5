"""Per-case and per-stage claims, so that many runs on one store compute every case once.

Contract: ``run_case_claimed`` and ``run_stage_claimed`` are what a worker (or ``--workers 0``,
the run's own process) calls instead of ``tasks.run_case``/``tasks.run_stage``. Each takes an
OS-level lock (``filelock.FileLock``: ``flock``/``fcntl`` on POSIX) on
``STORE/locks/<id>.lock`` for the whole compute-and-write of one case or one packing. Under the
lock it looks in the store first: a record (or packing) another run finished meanwhile is
returned as it is instead of being computed again; otherwise the case is computed, written
atomically (``store``) and the lock released. A second run that reaches a case the first is
computing waits on its lock, then reuses the record. A stored record that is damaged
(``store.CorruptRecord``) is moved to ``STORE/corrupt/`` under the claim and the case computed
again.

Why an OS lock rather than a lock *file* whose presence means "taken": the kernel releases an
``flock`` when the holding process dies, SIGKILL included, so a killed run never leaves a stale
claim; the ``.lock`` file it leaves behind is an empty file that the next run simply locks again.
Lock files are never deleted (deleting a file another process is about to lock would let two
processes hold "the" lock on two different inodes).

A claimed task checks first that its store is still there (``errors.StoreGone`` otherwise:
the store moved or deleted during the run; filelock would quietly make the lock's folders
again, and the case would land in a new store at the old place). Every record it writes says
whose failure it is (``Record.failure``): the task records only the case's own outcome.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from filelock import FileLock

from ..study import identity
from ..study.case import CaseSpec, ProtocolSettings
from . import packings
from .errors import StoreGone, WriteFailed
from .records import Record, failure_kind
from .store import CorruptRecord, Store
from .tasks import run_case, run_stage


def lock_path(store_root: str | Path, key: str) -> Path:
    """The lock file of a case or stage id in a store. Makes the locks folder in an existing
    store only: a store moved or deleted during a run is not made again at its old place
    (FileNotFoundError; ``claimed`` reports it as the store gone). A worker claims its next
    case right after writing a record, which is when a test (or a user) sees the record and
    moves the folder: with ``parents=True`` here, that run made ``STUDY/store/locks`` anew."""
    path = Store.at(store_root).lock_path(key)
    path.parent.mkdir(exist_ok=True)
    return path


def claim(store_root: str | Path, key: str) -> FileLock:
    """A lock (unentered) on one case or stage of a store; waits without limit when entered."""
    return FileLock(lock_path(store_root, key), timeout=-1)


@contextmanager
def claimed(store_root: str | Path, key: str) -> Iterator[None]:
    """Hold the claim on one case or stage of a store for the ``with`` block.

    Raises:
        StoreGone: the store's folder is not there (any more).
        WriteFailed: the lock file cannot be made or locked (a read-only store).
    """
    store = Store.at(store_root)
    cases = store.cases_dir
    if not store.exists():
        raise StoreGone(store.root, f"{cases} is missing")
    before = _inodes(store.root)
    try:
        lock = claim(store_root, key)
        lock.acquire()
    except FileNotFoundError as e:  # moved or deleted between the check and the lock
        raise StoreGone(store.root, f"{cases} is missing") from e
    except OSError as e:
        raise WriteFailed(e.errno, e.strerror or str(e),
                          str(e.filename or store.locks_dir)) from e
    if not store.exists():  # gone between lock_path and acquire, which makes its folders anew
        lock.release()
        _unmake(Path(lock.lock_file), before)
        raise StoreGone(store.root, f"{cases} is missing")
    try:
        yield
    finally:
        lock.release()


def _inodes(folder: Path) -> dict[Path, int]:
    """The inode of a store's folder and of the folders above it (what existed before)."""
    out: dict[Path, int] = {}
    for f in (folder, *folder.parents):
        with contextlib.suppress(OSError):
            out[f] = os.stat(f).st_ino
    return out


def _unmake(lock_file: Path, before: Mapping[Path, int]) -> None:
    """Remove a lock file made at a store's old place and the folders above it that the lock
    made anew (filelock's ``mkdir(parents=True)``): empty, and not the folder that was there
    before (another inode, or none); a folder of the user's is never removed."""
    with contextlib.suppress(OSError):
        lock_file.unlink()
    folder = lock_file.parent
    while folder != folder.parent:
        try:
            if folder in before and os.stat(folder).st_ino == before[folder]:
                return  # the folder that was there before the lock: not ours to remove
            folder.rmdir()  # only an empty folder
        except OSError:
            return
        folder = folder.parent


def _reusable(rec: Record, redo: str) -> bool:
    """Whether a stored record makes computing the case again unnecessary.

    ``redo`` is 'none' (resume: any record), 'failed' (``--retry-failed``: an ok record, which
    another run's retry may have written) or 'all' (``--no-resume``: none)."""
    if redo == "all" or not rec.is_result():  # a legacy record of a lost task: run it
        return False
    return redo == "none" or rec.status == "ok"


def run_case_claimed(store_root: str, spec: CaseSpec[ProtocolSettings], case_id: str, stage: Record,
                     point: Mapping[str, Any], params: Mapping[str, Any],
                     redo: str = "none", run_id: str = "") -> tuple[Record, bool]:
    """Run one case under its claim and write its record to the store.

    Args:
        store_root: the store directory.
        spec, case_id, stage: as ``tasks.run_case``.
        point, params: the case's grid coordinates and values, kept in the record.
        redo: which stored records are computed again: 'none', 'failed' or 'all'.
        run_id: the calling run's id, kept in the record (``Record.run_id``).

    Returns:
        (the record, True when it was another run's record, reused).
    """
    store = Store.at(store_root)
    with claimed(store_root, case_id):
        try:
            old = store.get(case_id)
        except CorruptRecord:  # damaged on disk: kept aside for a look, computed again
            store.set_aside(case_id)
            old = None
        except KeyError:
            old = None
        if old is not None and run_id and old.run_id == run_id:
            return old, False  # this run's: written by an attempt whose worker died after it
        if old is not None and _reusable(old, redo):
            return old, True
        rec = run_case(spec, case_id, stage)
        rec.failure = failure_kind(rec.status, rec.reason)  # the case's own: run_case's
        rec.point = dict(point)
        rec.params = dict(params)
        rec.code = identity.code_version()
        rec.run_id = run_id
        store.put(rec, replace=old is not None)
        return rec, False


def run_stage_claimed(store_root: str, spec: CaseSpec[ProtocolSettings],
                      stage_id: str) -> tuple[Record, bool]:
    """Prepare one stage's packing under its claim and save it, or load the one another run
    saved meanwhile (a failed preparation is returned, not saved, as before).

    Returns:
        (the stage record, True when it was another run's packing, loaded).
    """
    path = Store.at(store_root).packing_path(stage_id)
    with claimed(store_root, stage_id):
        if path.exists():
            try:
                return packings.load_packing(path), True
            except (OSError, ValueError, KeyError):
                pass  # unreadable: prepare again (the new file replaces it atomically)
        rec = run_stage(spec, stage_id)
        if rec.status == "ok" and rec.arrays is not None:
            packings.save_packing(path, rec)
        return rec, False


def stage_record(claimed: tuple[Record, bool]) -> Record:
    """The record of a ``run_stage_claimed`` result (a dask task between a stage and its
    cases)."""
    return claimed[0]
