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
keeps its own setting). A case whose every attempt killed its worker is not recorded (a worker
lost is not the case's failure: it may be the machine's memory, a neighbour, a batch system's
time limit): the study goes on, the run ends with ``errors.CasesLost`` naming it, and the next
plain run computes it again. A LocalCluster worker holds one case at a time (scheduler
worker-saturation 1), so a death counts against the case it ran and no other; the record an
attempt wrote before its worker died is this run's own (``Record.run_id``), not a case reused
from another run. A case's claim (``claims``) is an OS lock, released by the kernel when its
worker dies, so the retry is not blocked by it. Packings of saved stages are loaded by a task,
not scattered from here, so the scheduler can load them again when the worker holding one dies.

Ctrl-C: the LocalCluster's worker processes are started with SIGINT blocked
(``_local_cluster``), so a terminal's Ctrl-C (SIGINT to the whole process group) reaches only
the run, which writes the archive of what is done and closes the cluster; no worker prints a
``KeyboardInterrupt`` traceback.

A store write that fails (``errors.WriteFailed``: full disk, quota) stops the run at once; the
archive of what the store holds is still written if it can be, and ``errors.RunStopped`` says
what was written and where.

Infrastructure is never a case's failure: the worker's task records only the case's own
outcome (``claims``), and nothing the run sees go wrong around a task is recorded. A lost
scheduler or scheduler connection, or a task the scheduler cancelled (``errors.ClusterLost``),
stops the run at once (distributed has already cancelled every future of the client: there is
nothing to wait for); a case whose every worker died (``KilledWorker``) or whose task was lost
otherwise is left unrecorded while the rest of the study runs, and the run ends with
``errors.CasesLost``. Either way the archive of what the store holds is written, the exit is
non-zero, and the next plain run computes the cases left. A store moved or deleted while the run
runs (``errors.StoreGone``: a task found it missing, or records the run had are gone at the end)
stops it without writing an archive, which would lack the cases the store held.

Parallelism (style §3.8–3.9): the Numba cache is warmed in this process (``engine.warm_up`` of
the entry points the cases reach, ``kernel_use``)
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
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any

import engine

from .. import outputs
from ..archive import dataset
from ..study.case import CaseSpec
from ..study.grid import Case
from ..study.loader import Study
from . import packings, provenance
from .claims import run_case_claimed, run_stage_claimed, stage_record
from .errors import (
    CasesLost,
    ClusterLost,
    Infrastructure,
    Interrupted,
    RunError,
    RunStopped,
    StoreGone,
    WriteFailed,
)
from .progress import Progress
from .records import Record
from .store import CorruptRecord, Store, default_store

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
    lost: list[tuple[str, str]] = field(default_factory=list)  # (case label, why): unrecorded


def kernel_use(specs: Iterable[CaseSpec]) -> engine.KernelUse:
    """The Numba kernels these cases reach: their preparations' and their protocols'."""
    use = engine.KernelUse()
    for spec in specs:
        prep = spec.prepare
        use = use | engine.preparation_use(spec.contact, spec.run, prep)
        if spec.protocol.kernels is not None:
            n = None if prep.fill_height is not None else (
                prep.n_elements // spec.aspect * spec.aspect)
            use = use | spec.protocol.kernels(spec.contact, spec.run, spec.settings, n)
    return use


def warm_cache(specs: Iterable[CaseSpec]) -> float:
    """Compile or load the Numba entry points these cases reach, in this process [s] (before
    workers start: ``kernel_use``; an entry point no case reaches is not compiled)."""
    t0 = time.perf_counter()
    engine.warm_up(kernel_use(specs))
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


def check_paths(study: Study, archive: Path, store_root: Path, store_given: bool,
                force: bool = False, make: bool = True, option: str = "-o") -> outputs.Target:
    """Check the archive and store paths before any work; the archive's ``outputs.Target``.

    The archive: not the study file, not a file of another kind or study unless ``force``, in
    a folder that can be written (``outputs.check``). The store: not a plain file, neither the
    archive's path nor a folder holding it or held by it.

    Raises:
        RunError: naming the option, the path and what is allowed.
    """
    label = store_label(store_root, store_given)
    a, r = archive.resolve(), store_root.resolve()
    if a == r:
        raise RunError(f"{label}: is the archive's path (-o {archive}); allowed: a store "
                       "folder apart from the archive file")
    if r in a.parents:
        raise RunError(f"-o {archive}: is inside the store {store_root}; allowed: an archive "
                       "outside the store folder")
    if a in r.parents:
        raise RunError(f"{label}: is inside the archive's path -o {archive}; allowed: a "
                       "store folder apart from the archive file")
    if store_root.exists() and not store_root.is_dir():
        raise RunError(f"{label}: is a file, not a store folder; allowed: a folder (made if "
                       "missing)")
    return outputs.check(archive, "archive", inputs=[study.file], force=force, make=make,
                         option=option,
                         identity=outputs.study_identity(study.name, study.protocol.name,
                                                         study.file))


def store_label(root: Path, given: bool) -> str:
    """How messages name the store: the option, or the default."""
    return f"--store {root}" if given else f"the store {root} (the default: beside -o)"


def check_store_folder(root: Path, label: str) -> None:
    """Refuse a store that does not exist and cannot be made: the nearest folder above it
    that exists is not writable (``repose validate``, which makes nothing)."""
    folder = root
    while not folder.exists() and folder != folder.parent:
        folder = folder.parent
    error = outputs.writable(folder) if folder != root else None
    if error is not None:
        raise RunError(f"{label}: cannot be made in {folder}: {error}; allowed: a writable "
                       "folder")


def open_store(root: Path, label: str) -> Store:
    """The store of a run: its folders made, or, when it cannot be written (a read-only
    store), opened as it is for reading (``check_store_writable`` says whether cases can run).

    Raises:
        RunError: no store there and none can be made.
    """
    try:
        return Store(root)
    except OSError as e:
        if not Store.at(root).exists():
            raise RunError(f"{label}: cannot make {e.filename or root}: {e.strerror or e}; "
                           "allowed: a writable folder") from e
        return Store(root, create=False)


def check_store_writable(store: Store, label: str) -> None:
    """Refuse, before any case runs, a store its cases cannot be written to (read-only)."""
    for d in (store.cases_dir, store.packings_dir, store.locks_dir):
        error = "no such folder" if not d.is_dir() else outputs.writable(d)
        if error is not None:
            raise RunError(f"{label}: cannot write in {d}: {error}; cases to run are written "
                           "there; allowed: a writable store, or --archive-only to archive "
                           "what it holds")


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
    client: Any = None,
    notebook: bool = False,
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
        client: a ``distributed.Client`` already connected to a cluster (``workflows.run``
            from Python): the cases run there, and the client is left open.
        notebook: progress as a notebook shows it (``progress.Progress``).

    Returns:
        RunSummary.

    Raises:
        RunError: a bad worker count, an unreachable scheduler, an ``archive_path`` that
            is another file or cannot be written, a store that cannot be one or cannot be
            written with cases to run (``check_paths``, ``check_store_writable``), or a store
            that ``batch``'s jobs cannot see (``clusters.check_store``, ``JobPlan.prepare``),
            before anything is written.
        Interrupted: Ctrl-C or SIGTERM (as ``KeyboardInterrupt``), after the archive of what
            is done was written.
        RunStopped: an infrastructure fault stopped the run: a store or archive write failed
            (full disk, read-only), the store went away (``StoreGone``), the scheduler was
            lost (``ClusterLost``); what could be written was.
        CasesLost: the study ran but some cases have no record for reasons outside them (their
            worker died on every attempt); the archive was written.
    """
    check_workers(workers)
    if batch is not None and (scheduler or workers is not None):
        raise RunError(f"--cluster {batch.kind} brings its own workers: allowed without "
                       "--scheduler and --workers")
    if client is not None and (scheduler or workers is not None or batch is not None):
        raise RunError("a client brings its own workers: allowed without a scheduler, a "
                       "worker count and a batch cluster")
    root = Path(store_root) if store_root else default_store(archive_path)
    label = store_label(root, bool(store_root))
    target = check_paths(study, Path(archive_path), root, bool(store_root), force)
    t_start = time.monotonic()
    started = provenance.now()
    # absolute: workers elsewhere (a batch job, a --scheduler's) may start in another folder
    store = open_store(root.absolute(), label)
    corrupt: list[CorruptRecord] = []
    # --archive-only runs nothing, whatever --no-resume or --retry-failed say: count what the
    # store holds (it said "0 already in store" while it archived every case)
    todo, n_reused = _todo(study, store, resume or archive_only,
                           retry_failed and not archive_only, corrupt)
    if archive_only:
        todo = []
    if todo:
        check_store_writable(store, label)
    summary = RunSummary(n_cases=len({c.case_id for c in study.cases}), n_reused=n_reused)
    progress = Progress(len(todo), stream, notebook=notebook)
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
    given = client
    if given is not None:
        scheduler = str(given.scheduler.address)
    client = given if given is not None else connect(scheduler) if todo and scheduler else None
    jobs = None
    if todo and batch is not None:  # the jobs' settings and store, before any is submitted
        from . import clusters

        jobs = clusters.plan(batch, len(todo))
        clusters.check_store(store.root, batch)

    had = {c.case_id for c in study.cases} - {c.case_id for c in todo}  # intact at the start
    if archive_only:
        had = set(store.records(had))

    def finish(rec: Record, case: Case, reused: bool = False) -> None:
        """Count a case done; a worker wrote its record under its claim (``claims``)."""
        had.add(case.case_id)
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
    fault: Infrastructure | None = None
    try:
        if todo:
            if workers == 0 and not scheduler:
                _run_here(study, todo, store, finish, save_stage, summary, redo, run_id)
            else:
                _run_dask(study, todo, store, finish, save_stage, summary, workers, scheduler,
                          progress, client, redo, worker_retries, run_id, jobs,
                          close_client=given is None)
    except KeyboardInterrupt as e:  # Ctrl-C, SIGTERM (the CLI raises it): archive what is done
        stopped = e
    except (WriteFailed, ClusterLost) as e:  # every further write or task would fail too
        fault = e
    finally:
        summary.elapsed = time.monotonic() - t_start
        left_out: list[CorruptRecord] = []
        records = store.records((c.case_id for c in study.cases), left_out)
        said = {b.path for b in corrupt} if archive_only else set()
        for bad in left_out:  # damaged and not computed again (stopped, --archive-only)
            if bad.path not in said:
                progress.message(f"damaged record ({bad.why}): {bad.path}; left out of the "
                                 "archive")
        damaged = {b.path.stem for b in left_out}
        gone = sorted(had - set(records) - damaged)
        if not store.exists() and not isinstance(fault, StoreGone):
            fault = StoreGone(store.root, f"{store.cases_dir} is missing")
        elif gone and not isinstance(fault, StoreGone):
            fault = StoreGone(store.root, f"{len(gone)} of the {len(had)} records this run "
                                          "had are no longer in it")
        archive_error: WriteFailed | None = None
        summary.archive = None
        if isinstance(fault, StoreGone):
            pass  # an archive of what is left would lack the cases the store held
        else:
            attrs = provenance.collect(study, started, provenance.now(), command)
            ds = dataset.build_dataset(study, records, attrs)
            try:
                summary.archive = dataset.write_archive(ds, target)
            except WriteFailed as e:  # a full disk, a read-only folder, its folder gone
                archive_error = e
    if fault is not None or archive_error is not None:
        cause = fault if fault is not None else archive_error
        assert cause is not None
        why = ("it would lack the cases the store held" if isinstance(
            fault, StoreGone) else "" if archive_error is None or archive_error is cause
            else archive_error.describe())
        raise RunStopped(cause, store.root, len(records), summary.n_cases, summary.archive,
                         why) from cause
    if stopped is not None:
        assert summary.archive is not None
        raise Interrupted(str(stopped) or "interrupted", summary.archive, store.root,
                          len(records), summary.n_cases
                          ) from stopped
    if summary.lost:
        raise CasesLost(summary.lost, summary.archive, store.root, len(records),
                        summary.n_cases)
    return summary


def _stage_record(store: Store, stage_id: str) -> Record | None:
    path = store.packing_path(stage_id)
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
              run_id: str = "", jobs: JobPlan | None = None, close_client: bool = True
              ) -> None:
    from distributed import as_completed
    from distributed.utils import silence_logging_cmgr

    warm = warm_cache(c.spec for c in todo)
    progress.message(f"numba cache warm ({warm:.1f} s)")
    # the run says what goes wrong itself, in one line (a lost scheduler, a dead worker): the
    # client's own log lines would repeat it with tracebacks (its reconnection attempts, which
    # closing the client cancels); distributed's handler, not its loggers (each has a level)
    quiet = silence_logging_cmgr(logging.CRITICAL)
    quiet.__enter__()
    try:
        client, cluster, dash = start_client(workers, scheduler, client, worker_retries, jobs)
    except BaseException:
        quiet.__exit__(None, None, None)
        raise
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
        address = scheduler or "of the LocalCluster"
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
            try:
                result = fut.result()
            except WriteFailed:
                raise
            except Exception as e:  # lost around the task: nothing is recorded (docstring)
                lost = _cluster_lost(e, client, address)
                if lost is not None:
                    raise lost from e
                why = _lost_reason(e)
                if kind == "stage":  # its cases report it
                    progress.message(f"preparation {what} not done: {why}")
                else:
                    summary.lost.append((what.label(), why))
                    progress.message(f"not computed: {what.label()}: {why}; nothing recorded")
                fut.release()
                continue
            fut.release()
            if kind == "stage":
                save_stage(*result)
            else:
                rec, reused = result
                finish(rec, what, reused)
    finally:
        if close_client:  # not a client the caller gave (and keeps using)
            client.close(timeout=CLOSE_TIMEOUT)
        if cluster is not None:
            cluster.close()
        quiet.__exit__(None, None, None)


CLOSE_TIMEOUT = 10.0  # [s] to close a client whose scheduler may be gone


def _cluster_lost(e: BaseException, client: Any, where: str) -> ClusterLost | None:
    """The scheduler side of a task's exception, if it is one: the connection to the
    scheduler lost (the client no longer running, a closed comm) or the task cancelled."""
    from concurrent.futures import CancelledError

    from distributed.comm.core import CommClosedError

    connected = getattr(client, "status", "running") == "running"
    text = _first_line(e)
    if not connected or isinstance(e, CommClosedError) or getattr(
            e, "reason", "") == "scheduler-connection-lost":
        return ClusterLost(f"lost the dask scheduler {where} ({text})")
    if isinstance(e, CancelledError):
        return ClusterLost(f"the dask scheduler {where} cancelled the run's tasks ({text})")
    return None


def _first_line(e: BaseException) -> str:
    text = str(e).strip().splitlines()
    return f"{type(e).__name__}: {text[0]}" if text else type(e).__name__


def _lost_reason(e: BaseException) -> str:
    """Why a task gave no record, in one line (never the case's own failure)."""
    from distributed.scheduler import KilledWorker

    if isinstance(e, KilledWorker):
        return (f"the worker process running it died {e.allowed_failures + 1} times "
                "(KilledWorker: killed, out of memory or a crash; retried each time)")
    return f"its task was lost ({_first_line(e)})"
