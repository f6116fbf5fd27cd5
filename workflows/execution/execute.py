"""Running a study's cases on dask.distributed, persisting each as it finishes.

Contract: ``run_study(study, archive)`` runs every case of the study that the store does not
hold yet (``resume=True``, the default), writes each finished case to the store at once
(atomically, see ``store``), saves each new packing (``packings``), and finally assembles and
writes the archive (atomically, see ``archive``). A case that fails or blows up is recorded with
its status and reason and the study goes on. Killing the run at any moment loses only the cases
still running; running it again runs only what is missing. What each fault leaves behind (kill
-9, Ctrl-C, SIGTERM, a dead worker, a damaged record, a full disk) is summed up in the README,
"What survives what".

Worker deaths (retry policy): a dask worker process that dies while it runs a case (killed, out
of memory, a crash) is restarted by its nanny and the scheduler gives the case to a worker
again, up to ``WORKER_RETRIES`` (2) times, so a case is tried at most three times
(``distributed.scheduler.allowed-failures`` of the LocalCluster's scheduler; a ``--scheduler``
keeps its own setting). A case whose every attempt killed its worker is recorded 'failed' with
the reason "worker died: KilledWorker: …" and the study goes on; ``--retry-failed`` runs it
again. A LocalCluster worker holds one case at a time (scheduler worker-saturation 1), so a
death counts against the case it ran and no other; the record an attempt wrote before its worker
died is this run's own (``Record.run_id``), not a case reused from another run. A case's claim
(``claims``) is an OS lock, released by the kernel when its worker dies, so the retry is not
blocked by it. Packings of saved stages are loaded by a task, not scattered from here, so the
scheduler can load them again when the worker holding one dies.

Ctrl-C: the LocalCluster's worker processes are started with SIGINT blocked
(``_local_cluster``), so a terminal's Ctrl-C (SIGINT to the whole process group) reaches only
the run, which writes the archive of what is done and closes the cluster; no worker prints a
``KeyboardInterrupt`` traceback.

A store write that fails (``errors.WriteFailed``: full disk, quota) stops the run at once; the
archive of what the store holds is still written if it can be, and ``errors.RunStopped`` says
what was written and where.

Parallelism (style §3.8–3.9): the Numba cache is warmed in this process (``engine.warm_up``)
before any worker starts, so workers only read it. By default a ``LocalCluster`` with one worker
process per core (``threads_per_worker=1``, ``NUMBA_NUM_THREADS=OMP_NUM_THREADS=1`` in the
workers, bound to 127.0.0.1); ``scheduler='tcp://…'`` uses an existing cluster instead;
``workers=0`` runs every case here, without dask. Tasks: one per stage that has no saved
packing (``tasks.run_stage``), one per case (``tasks.run_case``) depending on its stage's
future, so a packing is made once and shipped by dask to the cases that share it; tasks are
submitted stage by stage, so preparation and protocols interleave.
"""

from __future__ import annotations

import logging
import os
import sys
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any

import engine

from ..archive import dataset
from ..study import identity
from ..study.grid import Case
from ..study.loader import Study
from . import packings, provenance
from .claims import run_case_claimed, run_stage_claimed, stage_record
from .errors import Interrupted, RunError, RunStopped, WriteFailed
from .progress import Progress
from .records import Record
from .store import CorruptRecord, Store

if TYPE_CHECKING:  # clusters imports dask-jobqueue, and this module (WORKER_ENV)
    from .clusters import BatchCluster, JobPlan

WORKER_ENV = {
    "NUMBA_NUM_THREADS": "1",
    "OMP_NUM_THREADS": "1",
    "OPENBLAS_NUM_THREADS": "1",
    "MKL_NUM_THREADS": "1",
}


def default_workers() -> int:
    """One worker per core available to this process."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


def default_store(archive_path: str | Path) -> Path:
    """The store next to an archive: ``<archive dir>/store`` (shared by every study there)."""
    return Path(archive_path).resolve().parent / "store"


@dataclass
class RunSummary:
    """What a run did.

    Attributes:
        n_cases: cases in the study (distinct ids).
        n_reused: found finished in the store.
        n_run: run now; n_ok, n_failed, n_unstable: their outcomes.
        n_stages_prepared: packings made now; n_stages_reused: loaded from the store.
        archive: the archive written.
        elapsed: wall-clock time [s].
        dashboard: the dask dashboard address ('' when none).
    """

    n_cases: int = 0
    n_reused: int = 0
    n_run: int = 0
    n_ok: int = 0
    n_failed: int = 0
    n_unstable: int = 0
    n_stages_prepared: int = 0
    n_stages_reused: int = 0
    archive: Path | None = None
    elapsed: float = 0.0
    dashboard: str = ""
    failures: list[str] = field(default_factory=list)


def warm_cache() -> float:
    """Compile or load every Numba entry point in this process [s] (before workers start)."""
    t0 = time.perf_counter()
    engine.warm_up()
    return time.perf_counter() - t0


def _dashboard_ok() -> bool:
    try:
        import bokeh  # noqa: F401
    except ImportError:
        return False
    return True


SCHEDULER_TIMEOUT = 5.0  # [s] to reach a --scheduler before the run is refused
# times a case is given to a worker again after the worker running it died (the module
# docstring): once is a worker lost to something else (a kill, a neighbour's memory); a case
# that kills three workers in a row kills the next one too
WORKER_RETRIES = 2


def check_workers(workers: int | None) -> None:
    """Refuse a worker count that is neither None (one per core), 0 (no dask) nor >= 1."""
    if workers is not None and (isinstance(workers, bool) or workers < 0):
        raise RunError(f"workers = {workers}: allowed: 0 (run here, without dask) or an "
                       "integer >= 1 (LocalCluster worker processes)")


def check_output(path: Path, study: Study) -> None:
    """Refuse to replace a file that exists and is not an archive of this study (same
    study_name and protocol): ``-o notes.txt`` used to overwrite notes.txt silently.

    Raises:
        RunError: naming the file and what it is.
    """
    if not path.exists():
        return
    import xarray as xr

    what = None
    if path.is_dir():
        what = "a directory"
    else:
        try:
            with xr.open_dataset(path, engine="netcdf4") as ds:
                name, proto = ds.attrs.get("study_name"), ds.attrs.get("study_protocol")
        except (OSError, ValueError, RuntimeError, KeyError, IndexError):
            what = "not a netCDF file"
        else:
            if "status" not in ds.variables or name is None:
                what = "a netCDF file that is not a repose archive"
            elif (name, proto) != (study.name, study.protocol.name):
                what = f"the archive of study '{name}' ({proto})"
    if what is not None:
        raise RunError(f"-o {path}: exists and is {what}; allowed: a new path, an archive of "
                       f"study '{study.name}', or --force to replace it")


def connect(scheduler: str) -> Any:
    """A client of the dask scheduler at this address.

    Raises:
        RunError: not reached within ``SCHEDULER_TIMEOUT`` (or not a scheduler address).
    """
    from distributed import Client

    try:
        return Client(scheduler, timeout=f"{SCHEDULER_TIMEOUT:g}s")
    except (OSError, ValueError, TypeError) as e:
        raise RunError(f"scheduler {scheduler}: not reached within {SCHEDULER_TIMEOUT:g} s "
                       f"({e}); nothing was run, no archive written") from e


def start_client(workers: int | None, scheduler: str | None, client: Any = None,
                 worker_retries: int = WORKER_RETRIES, jobs: JobPlan | None = None
                 ) -> tuple[Any, Any, str]:
    """(client, cluster or None, dashboard address) for a LocalCluster, a batch cluster's
    ``jobs`` (``clusters``) or a scheduler address (``client``: one already connected to it).
    ``worker_retries``: the cluster scheduler's allowed failures (module docstring)."""
    from distributed import Client

    if scheduler:
        client = client if client is not None else connect(scheduler)
        return client, None, client.dashboard_link if _dashboard_ok() else ""
    if jobs is not None:
        cluster = jobs.start(worker_retries)
    else:
        check_workers(workers)
        cluster = _local_cluster(workers or default_workers(), worker_retries)
    try:
        client = Client(cluster)
    except BaseException:  # a Ctrl-C meanwhile: leave no cluster running
        cluster.close()
        raise
    return client, cluster, client.dashboard_link if _dashboard_ok() else ""


def _local_cluster(n: int, worker_retries: int = WORKER_RETRIES) -> Any:
    """A LocalCluster of ``n`` worker processes that a terminal's Ctrl-C does not reach.

    Ctrl-C sends SIGINT to the whole foreground process group, the worker processes too; a
    worker that takes it dies printing a ``KeyboardInterrupt`` traceback (multiprocessing's
    "Process Dask Worker process (from Nanny)"), at any moment from its start on. Only the run
    should act on it: it writes the archive of what is done and closes the cluster, which stops
    the workers. So SIGINT is blocked in this thread while the cluster starts: its threads
    inherit the mask, the worker processes they spawn (now, and when a nanny restarts a dead
    worker) inherit it across fork and exec, and Python leaves it alone, so SIGINT stays pending
    in the workers and is never delivered. SIGTERM and SIGKILL reach them as before. (Making
    the workers ignore SIGINT from a dask preload, as tried first, leaves the seconds of each
    worker's start-up open.) A Ctrl-C or SIGTERM that comes while the cluster starts is held
    and acted on once it is up: the cluster is closed and the signal raised again.
    """
    import signal
    import threading
    from multiprocessing import resource_tracker

    import dask
    from distributed import LocalCluster

    # multiprocessing starts its resource tracker once, from the first thread that spawns a
    # process, and unblocks SIGINT in that thread afterwards: started here first, it leaves
    # the cluster's threads alone
    resource_tracker.ensure_running()
    caught: list[int] = []
    held = (signal.SIGINT, signal.SIGTERM)
    previous: dict[int, Any] = {}
    if threading.current_thread() is threading.main_thread():
        previous = {sig: signal.signal(sig, lambda signum, _frame: caught.append(signum))
                    for sig in held}
    mask = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    # saturation 1: a worker holds only the case it runs (dask's default 1.1 queues a second
    # one on each single-thread worker), so a worker's death counts against that case alone
    saturation = dask.config.set({"distributed.scheduler.worker-saturation": 1.0})
    try:
        cluster = LocalCluster(
            n_workers=n,
            threads_per_worker=1,
            processes=True,
            host="127.0.0.1",
            dashboard_address="127.0.0.1:0",  # a free loopback port (the HTTP server runs)
            # the run reports what goes wrong itself (a case's reason, a dead worker, a failed
            # write): dask's own log lines would repeat it, with its tracebacks
            silence_logs=logging.CRITICAL,
            env=dict(WORKER_ENV),
            scheduler_kwargs={"allowed_failures": worker_retries},
        )
    finally:
        saturation.__exit__(None, None, None)
        signal.pthread_sigmask(signal.SIG_SETMASK, mask)  # a pending Ctrl-C: to `caught`
        for sig, handler in previous.items():
            signal.signal(sig, signal.SIG_DFL if handler is None else handler)
    if caught:
        cluster.close()
        signal.raise_signal(caught[0])  # its own handler now (the CLI's: KeyboardInterrupt)
    return cluster


def _todo(study: Study, store: Store, resume: bool, retry_failed: bool,
          corrupt: list[CorruptRecord]) -> tuple[list[Case], int]:
    """Distinct cases to run now, and how many distinct cases are already finished.

    A stored record that is damaged (``CorruptRecord``) is not finished: its case is run again
    (the worker sets the file aside under the case's claim) and the record is appended to
    ``corrupt``."""
    unique: dict[str, Case] = {}
    for c in study.cases:
        unique.setdefault(c.case_id, c)
    done = store.done_ids()
    if not resume:
        return list(unique.values()), 0
    intact = store.records((cid for cid in unique if cid in done), corrupt)
    todo = [c for cid, c in unique.items() if cid not in intact]
    if retry_failed:
        todo += [c for cid, c in unique.items() if cid in intact and intact[cid].status != "ok"]
    return todo, len(unique) - len(todo)


def run_study(
    study: Study,
    archive_path: str | Path,
    store_root: str | Path | None = None,
    workers: int | None = None,
    scheduler: str | None = None,
    resume: bool = True,
    retry_failed: bool = False,
    stream: IO[str] | None = sys.stderr,
    command: str = "",
    archive_only: bool = False,
    force: bool = False,
    worker_retries: int = WORKER_RETRIES,
    batch: BatchCluster | None = None,
) -> RunSummary:
    """Run what is missing of a study and write its archive.

    Args:
        study: a validated ``Study``.
        archive_path: the netCDF archive to write.
        store_root: the store directory (default ``default_store(archive_path)``).
        workers: LocalCluster worker processes (default: one per core); 0: no dask.
        scheduler: address of an existing dask scheduler ('tcp://host:port').
        resume: skip cases the store holds (default); False re-runs and replaces them.
        retry_failed: also re-run cases stored as failed or unstable.
        stream: where progress goes (None: silent).
        command: the command line, for provenance.
        archive_only: run nothing; write the archive of the cases the store already holds
            (the others are 'missing').
        force: replace ``archive_path`` even when it is not an archive of this study.
        worker_retries: times a case is given to a LocalCluster worker again after the worker
            running it died (module docstring).
        batch: workers from a batch scheduler instead of a LocalCluster (``clusters``).

    Returns:
        RunSummary.

    Raises:
        RunError: a bad worker count, an unreachable scheduler, an ``archive_path`` that
            is another file (``check_output``), or a store that ``batch``'s jobs cannot see
            (``clusters.check_store``, ``JobPlan.prepare``), before anything is written.
        Interrupted: Ctrl-C or SIGTERM (as ``KeyboardInterrupt``), after the archive of what
            is done was written.
        RunStopped: a store or archive write failed (full disk); what could be written was.
    """
    check_workers(workers)
    if batch is not None and (scheduler or workers is not None):
        raise RunError(f"--cluster {batch.kind} brings its own workers: allowed without "
                       "--scheduler and --workers")
    if not force:
        check_output(Path(archive_path), study)
    t_start = time.monotonic()
    started = provenance.now()
    # absolute: workers elsewhere (a batch job, a --scheduler's) may start in another folder
    store = Store(Path(store_root).absolute() if store_root else default_store(archive_path))
    corrupt: list[CorruptRecord] = []
    todo, n_reused = _todo(study, store, resume, retry_failed, corrupt)
    if archive_only:
        todo = []
    summary = RunSummary(n_cases=len({c.case_id for c in study.cases}), n_reused=n_reused)
    progress = Progress(len(todo), stream)
    for bad in corrupt:
        progress.message(f"damaged record ({bad.why}): {bad.path}; "
                         + ("left out of the archive" if archive_only else "computed again"))
    if stream is not None:
        progress.message(
            f"study {study.name}: {summary.n_cases} cases, {n_reused} already in "
            f"{store.root}, {len(todo)} to run")
    redo = "all" if not resume else "failed" if retry_failed else "none"
    run_id = uuid.uuid4().hex[:12]
    # reach the scheduler before the try below: an unreachable one writes no archive of
    # nothing but missing cases
    client = connect(scheduler) if todo and scheduler else None
    jobs = None
    if todo and batch is not None:  # the jobs' settings and store, before any is submitted
        from . import clusters

        jobs = clusters.plan(batch, len(todo))
        clusters.check_store(store.root, batch)

    def finish(rec: Record, case: Case, reused: bool = False) -> None:
        """Count a case done; a worker wrote its record under its claim (``claims``)."""
        if reused:  # another run on this store computed it while this one waited
            summary.n_reused += 1
            progress.update(rec, case.label())
            return
        summary.n_run += 1
        if rec.status == "ok":
            summary.n_ok += 1
        elif rec.status == "unstable":
            summary.n_unstable += 1
        else:
            summary.n_failed += 1
        if rec.status != "ok":
            summary.failures.append(f"{case.label()}: {rec.status}: {rec.reason}")
        progress.update(rec, case.label())

    def save_stage(rec: Record, reused: bool) -> None:
        """Count a packing made or loaded (the worker saved it under its claim)."""
        if reused:  # another run on this store prepared it while this one waited
            summary.n_stages_reused += 1
        elif rec.status == "ok" and rec.arrays is not None:
            summary.n_stages_prepared += 1

    stopped: KeyboardInterrupt | None = None
    write_error: WriteFailed | None = None
    try:
        if todo:
            if workers == 0 and not scheduler:
                _run_here(study, todo, store, finish, save_stage, summary, redo, run_id)
            else:
                _run_dask(study, todo, store, finish, save_stage, summary, workers, scheduler,
                          progress, client, redo, worker_retries, run_id, jobs)
    except KeyboardInterrupt as e:  # Ctrl-C, SIGTERM (the CLI raises it): archive what is done
        stopped = e
    except WriteFailed as e:  # full disk: every further write fails too; archive what is done
        write_error = e
    finally:
        summary.elapsed = time.monotonic() - t_start
        left_out: list[CorruptRecord] = []
        records = store.records((c.case_id for c in study.cases), left_out)
        said = {b.path for b in corrupt} if archive_only else set()
        for bad in left_out:  # damaged and not computed again (stopped, --archive-only)
            if bad.path not in said:
                progress.message(f"damaged record ({bad.why}): {bad.path}; left out of the "
                                 "archive")
        attrs = provenance.collect(study, started, provenance.now(), command)
        ds = dataset.build_dataset(study, records, attrs)
        archive_error: WriteFailed | None = None
        try:
            summary.archive = dataset.write_archive(ds, archive_path)
        except (OSError, RuntimeError) as e:  # netCDF reports a full disk as "HDF error"
            archive_error = _write_error(Path(archive_path), e)
            summary.archive = None
    if write_error is not None or archive_error is not None:
        cause = write_error if write_error is not None else archive_error
        assert cause is not None
        raise RunStopped(cause, store.root, len(records), summary.n_cases, summary.archive,
                         "" if archive_error is None or archive_error is cause
                         else archive_error.describe()) from cause
    if stopped is not None:
        assert summary.archive is not None
        raise Interrupted(str(stopped) or "interrupted", summary.archive, store.root,
                          len(records), summary.n_cases
                          ) from stopped
    return summary


LOW_SPACE = 1 << 20  # [bytes] free below which a failed netCDF write is taken for a full disk


def _write_error(path: Path, e: BaseException) -> WriteFailed:
    """A failed archive write as a ``WriteFailed`` naming the file. netCDF reports a full disk
    as "NetCDF: HDF error" or even "Permission denied" (HDF5 could not create the file): the
    free space of the file system tells."""
    import errno
    import shutil

    try:
        free = shutil.disk_usage(path.parent).free
    except OSError:
        free = None
    if free is not None and free < LOW_SPACE:
        return WriteFailed(errno.ENOSPC, f"{os.strerror(errno.ENOSPC)} ({free} bytes free; "
                                         f"netCDF: {e})", str(path))
    if isinstance(e, OSError) and e.errno:
        return WriteFailed(e.errno, e.strerror or str(e), str(path))
    return WriteFailed(errno.EIO, f"{type(e).__name__}: {e}", str(path))


def _stage_record(store: Store, stage_id: str) -> Record | None:
    path = packings.packing_path(store.packings_dir, stage_id)
    if not path.exists():
        return None
    try:
        return packings.load_packing(path)
    except (OSError, ValueError, KeyError):
        return None  # unreadable: prepare again (the new file replaces it atomically)


def _run_here(study: Study, todo: list[Case], store: Store, finish: Callable,
              save_stage: Callable, summary: RunSummary, redo: str, run_id: str) -> None:
    """Every case in this process, stage by stage (``workers=0``)."""
    for stage_id, group in _by_stage(todo).items():
        stage = _stage_record(store, stage_id)
        if stage is None:
            stage, reused = run_stage_claimed(str(store.root), group[0].spec, stage_id)
            save_stage(stage, reused)
        else:
            summary.n_stages_reused += 1
        for c in group:
            rec, reused = run_case_claimed(str(store.root), c.spec, c.case_id, stage, c.point,
                                           c.params, redo, run_id)
            finish(rec, c, reused)


def _by_stage(todo: list[Case]) -> dict[str, list[Case]]:
    """The cases to run, grouped by their stage (first-use order)."""
    out: dict[str, list[Case]] = {}
    for c in todo:
        out.setdefault(c.stage_id, []).append(c)
    return out


def _run_dask(study: Study, todo: list[Case], store: Store, finish: Callable,
              save_stage: Callable, summary: RunSummary, workers: int | None,
              scheduler: str | None, progress: Progress, client: Any = None,
              redo: str = "none", worker_retries: int = WORKER_RETRIES,
              run_id: str = "", jobs: JobPlan | None = None) -> None:
    from distributed import as_completed
    from distributed.scheduler import KilledWorker

    warm = warm_cache()
    progress.message(f"numba cache warm ({warm:.1f} s)")
    client, cluster, dash = start_client(workers, scheduler, client, worker_retries, jobs)
    summary.dashboard = dash
    try:
        n_workers = len(client.scheduler_info().get("workers", {}))
        where = scheduler or (jobs.describe() if jobs is not None else
                              f"LocalCluster of {n_workers} workers (1 thread each)")
        progress.message(f"running on {where}; " + (f"dashboard {dash}" if dash else
                                                     "no dashboard (needs bokeh)"))
        if jobs is not None:  # the jobs see the store and run this code, or nothing runs
            jobs.prepare(client, store.root, progress.message)
        token = run_id
        futures: dict[Any, tuple[str, Any]] = {}
        for stage_id, group in _by_stage(todo).items():
            # a saved packing is loaded by this task too (under the stage's claim): a task's
            # result can be computed again when the worker holding it dies, scattered data
            # cannot
            claimed_f = client.submit(run_stage_claimed, str(store.root), group[0].spec,
                                      stage_id, key=f"stage-{stage_id}-{token}", pure=False)
            futures[claimed_f] = ("stage", stage_id)
            stage_f = client.submit(stage_record, claimed_f,
                                    key=f"stage-record-{stage_id}-{token}", pure=False)
            for c in group:
                f = client.submit(run_case_claimed, str(store.root), c.spec, c.case_id,
                                  stage_f, dict(c.point), dict(c.params), redo, run_id,
                                  key=f"case-{c.case_id}-{token}", pure=False)
                futures[f] = ("case", c)
        for fut in as_completed(list(futures)):
            kind, what = futures.pop(fut)
            if kind == "stage":
                try:
                    save_stage(*fut.result())
                except WriteFailed:
                    raise
                except Exception as e:  # the cases of this stage report it
                    progress.message(f"preparation {what} did not finish: {e!r}")
                fut.release()
                continue
            reused = False
            try:
                rec, reused = fut.result()
            except WriteFailed:
                raise
            except Exception as e:  # the task was lost: record it, go on
                if isinstance(e, KilledWorker):
                    why = (f"worker died: KilledWorker: the worker process running it died "
                           f"{e.allowed_failures + 1} times (killed, out of memory or a "
                           "crash; retried each time)")
                else:
                    why = f"task error: {type(e).__name__}: {e}"
                rec = Record(what.case_id, "case", "failed", reason=why,
                             stage_id=what.stage_id, started=provenance.now(),
                             finished=provenance.now(), point=dict(what.point),
                             params=dict(what.params), code=identity.code_version(),
                             run_id=run_id)
                # kept only where no run wrote a record (a record another run wrote wins)
                store.put(rec, replace=False)
            fut.release()
            finish(rec, what, reused)
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
