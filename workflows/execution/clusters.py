"""Workers from a batch scheduler (SLURM, PBS, SGE, LSF) through dask-jobqueue.

Contract: ``BatchCluster`` is what ``repose run --cluster KIND`` asks for; ``plan(batch,
n_cases)`` reads the site's settings from dask's own configuration (``jobqueue.<kind>.*`` in a
``jobqueue.yaml``, or ``DASK_JOBQUEUE__<KIND>__…`` variables: what people on clusters already
keep) and adds only what repose must choose, into a ``JobPlan``; ``JobPlan.job_script()`` is the
script dask-jobqueue would submit (``--dry-run``), ``JobPlan.start()`` the running cluster.
``check_store`` refuses a store the jobs cannot see before any job is submitted, and
``JobPlan.prepare`` proves, on the first job, that they do (before any case runs).

What repose chooses, and why:

- one case per worker thread: ``processes = cores``, so each worker process has one thread and
  runs one case at a time on one Numba thread (``execute.WORKER_ENV`` exported in the job
  script); the kernels hold the GIL, so threads of one process would take turns;
- the number of jobs: dask's adaptive scaling (``cluster.adapt``) between ``min_jobs`` and
  the jobs the cases left to run can use (``ceil(cases / cores)``, or ``max_jobs`` if lower);
  adaptive scaling also replaces a job whose workers left and did not come back within
  ``distributed.deploy.lost-worker-timeout`` (cancelled, preempted, past its walltime, node
  lost): the scheduler gives that job's cases to other workers (a case runs under its claim,
  ``claims``, so none is computed twice) and a new job is submitted; ``JobAdaptive`` adds the
  jobs that ended before their worker came, which dask does not notice (SLURM: ``squeue``);
- worker lifetimes below the walltime (``Retirement``, a worker plugin): at its lifetime a
  worker stops taking cases, a job to replace it is asked for (``JobAdaptive``), it finishes
  the case it runs and retires, handing its packings to another worker, before the batch
  scheduler would kill its job. The end of the walltime is kept free for the worker's start-up
  and its retirement (``LIFETIME_MARGIN``); the lifetimes are spread (``LIFETIME_STAGGER``) so
  the jobs are not all replaced at once. Not distributed's ``--lifetime``: its worker leaves in
  the middle of a case and, when it holds the only copy of a packing (the only worker of a
  one-job run), its retirement is refused and the scheduler counts its leaving as a death of
  the case it ran (three made the case 'failed: worker died', seen with the real SLURM); not
  ``--lifetime-restart``: it restarts the worker inside the same job, which the walltime then
  kills;
- the scheduler's settings of a LocalCluster run: a worker holds only the case it runs
  (worker-saturation 1) and a case is given again to a worker after the one running it died,
  at most ``worker_retries`` times.

The jobs are released when the run ends, also on Ctrl-C (``cluster.close()`` cancels them);
a job whose run was killed outright ends by itself within ``jobqueue.<kind>.death-timeout``
(60 s) once its worker cannot reach the scheduler.
"""

from __future__ import annotations

import asyncio
import logging
import math
import os
import socket
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, get_args

from distributed.core import Status
from distributed.deploy.adaptive import Adaptive
from distributed.deploy.spec import ProcessInterface
from distributed.diagnostics.plugin import WorkerPlugin

from ..study import identity
from .errors import RunError
from .execute import WORKER_ENV

ClusterKind = Literal["slurm", "pbs", "sge", "lsf"]
KINDS: tuple[str, ...] = get_args(ClusterKind)
CLASSES = {"slurm": "SLURMCluster", "pbs": "PBSCluster", "sge": "SGECluster",
           "lsf": "LSFCluster"}
# the batch systems' own words for a job's time limit, for the messages
WALLTIME_FORMATS = {
    "slurm": "MM, MM:SS, HH:MM:SS, D-HH, D-HH:MM or D-HH:MM:SS",
    "pbs": "SS, MM:SS or HH:MM:SS",
    "sge": "SS, MM:SS or HH:MM:SS",
    "lsf": "MM or HH:MM",
}
LIFETIME_MARGIN = (0.10, 300.0)  # (fraction of the walltime, at most [s]) kept free at its end
LIFETIME_STAGGER = (0.05, 240.0)  # (fraction, at most [s]): lifetimes spread by +- this
RETIRE_RETRY = 5.0  # [s] between a retiring worker's tries to hand over what it holds
# folders that each node of a cluster has its own of (or that live in its memory), and the
# file system types that are this node's memory
NODE_LOCAL_DIRS = ("/tmp", "/var/tmp", "/dev/shm", "/run", "/var/run")
NODE_LOCAL_FS = ("tmpfs", "ramfs", "devtmpfs")
PROBE_DIR = "probes"
PLACEHOLDER_SCHEDULER = "tcp://<the run's scheduler address>:<port>"
JOB_CHECK_INTERVAL = 10.0  # [s] between looks at the queue for jobs whose workers never came
# jobs in a row that ended (or were refused) before any worker reached the run: a job that
# cannot start a worker (python or repose missing on the nodes, scheduler unreachable) would
# be submitted again for ever
EARLY_ENDS = 2
# SLURM job states (squeue %T) in which a job's worker will never come
SLURM_ENDED = frozenset({
    "BOOT_FAIL", "CANCELLED", "COMPLETED", "COMPLETING", "DEADLINE", "FAILED", "NODE_FAIL",
    "OUT_OF_MEMORY", "PREEMPTED", "REVOKED", "SPECIAL_EXIT", "TIMEOUT"})
log = logging.getLogger(__name__)


@dataclass(frozen=True)
class BatchCluster:
    """Workers from a batch scheduler (``repose run --cluster KIND``).

    Attributes:
        kind: the batch system, one of ``KINDS``; its settings are dask's configuration
            ``jobqueue.<kind>.*``.
        min_jobs: jobs kept while the run lasts (adaptive scaling's lower bound).
        max_jobs: jobs at most (None: as many as the cases left to run can use).
        shared_store: the store is on a file system every job sees although its path looks
            node-local (a single-node cluster, a shared /tmp): skips ``check_store``'s rule.
    """

    kind: ClusterKind
    min_jobs: int = 0
    max_jobs: int | None = None
    shared_store: bool = False

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise RunError(f"--cluster {self.kind}: allowed: local, {', '.join(KINDS)}")
        if self.min_jobs < 0:
            raise RunError(f"--min-jobs {self.min_jobs}: allowed: an integer >= 0")
        if self.max_jobs is not None and self.max_jobs < max(1, self.min_jobs):
            raise RunError(f"--max-jobs {self.max_jobs}: allowed: an integer >= 1 and >= "
                           f"--min-jobs ({self.min_jobs})")


def _jobqueue() -> Any:
    """The ``dask_jobqueue`` module, imported without the SIGINT handler it sets.

    dask-jobqueue 0.9.0 sets, when its ``runner`` module is imported, a SIGINT handler that
    calls ``sys.exit()``: a Ctrl-C then ended the run with exit code 0, no message and no
    archive (dask/dask-jobqueue#696, fixed after 0.9.0 by #697). The handler that was there
    (the CLI's, which stops the run as Ctrl-C should) is put back.
    """
    import signal
    import threading

    handler = signal.getsignal(signal.SIGINT)
    import dask_jobqueue

    if handler is not None and threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, handler)
    return dask_jobqueue


def _config(kind: str, key: str) -> Any:
    import dask

    _jobqueue()  # registers the jobqueue.* defaults
    return dask.config.get(f"jobqueue.{kind}.{key}", None)


def walltime_seconds(kind: str, text: Any) -> float:
    """A job time limit in the batch system's format, in seconds.

    Raises:
        RunError: not one of ``WALLTIME_FORMATS[kind]``, naming ``jobqueue.<kind>.walltime``.
    """
    bad = RunError(f"jobqueue.{kind}.walltime = {text!r}: allowed: {WALLTIME_FORMATS[kind]}")
    t = str(text).strip()
    days = 0
    if kind == "slurm" and "-" in t:
        d, t = t.split("-", 1)
        if not d.isdigit():
            raise bad
        days = int(d)
    parts = t.split(":")
    if not all(p.isdigit() for p in parts) or len(parts) > 3:
        raise bad
    v = [int(p) for p in parts]
    if days:  # D-HH[:MM[:SS]]
        v += [0] * (3 - len(v))
        h, m, s = v
    elif kind in ("slurm", "lsf"):  # minutes first: M, M:S (slurm) / H:M (lsf), H:M:S
        if len(v) == 3 and kind == "slurm":
            h, m, s = v
        elif len(v) == 2:
            h, m, s = (v[0], v[1], 0) if kind == "lsf" else (0, v[0], v[1])
        elif len(v) == 1:
            h, m, s = 0, v[0], 0
        else:
            raise bad
    else:  # pbs, sge: seconds last
        v = [0] * (3 - len(v)) + v
        h, m, s = v
    return float(((days * 24 + h) * 60 + m) * 60 + s)


def lifetime(walltime_s: float) -> tuple[float, float, float]:
    """(worker lifetime, stagger, deadline) [s from the job's start] for a job time limit.

    A worker stops taking cases at lifetime ± stagger, so the latest comes
    ``LIFETIME_MARGIN`` before the walltime; it leaves at the deadline, half of that margin
    before the walltime, whether or not its case has finished (``Retirement``).
    """
    margin = min(LIFETIME_MARGIN[0] * walltime_s, LIFETIME_MARGIN[1])
    stagger = min(LIFETIME_STAGGER[0] * walltime_s, LIFETIME_STAGGER[1])
    return walltime_s - margin - stagger, stagger, walltime_s - margin / 2


def _human(seconds: float) -> str:
    if seconds < 120:
        return f"{seconds:.0f} s"
    if seconds < 7200:
        return f"{seconds / 60:.1f} min"
    return f"{seconds / 3600:.2f} h"


@dataclass
class JobPlan:
    """One run's jobs: the site's settings, what repose adds, and the bounds of their number.

    Attributes:
        batch: what was asked for.
        cores, memory, walltime: ``jobqueue.<kind>.cores``, ``memory``, ``walltime``.
        min_jobs, max_jobs: adaptive scaling's bounds for this run.
        lifetime, stagger, deadline: a worker's lifetime, its spread and the time it leaves
            at the latest [s from its job's start] (``lifetime``; None: no walltime set).
        worker_extra_args, job_script_prologue: the site's, with repose's added.
        adaptive: the cluster's adaptive scaling, once started.
    """

    batch: BatchCluster
    cores: int
    memory: str
    walltime: str | None
    min_jobs: int
    max_jobs: int
    lifetime: float | None
    stagger: float | None
    deadline: float | None
    worker_extra_args: list[str] = field(default_factory=list)
    job_script_prologue: list[str] = field(default_factory=list)
    adaptive: JobAdaptive | None = field(default=None, repr=False)  # set by start()

    def job_kwargs(self) -> dict[str, Any]:
        """The keywords repose gives the dask-jobqueue cluster (the rest is configuration)."""
        return {"cores": self.cores, "memory": self.memory, "processes": self.cores,
                "worker_extra_args": list(self.worker_extra_args),
                "job_script_prologue": list(self.job_script_prologue)}

    def describe(self) -> str:
        """One line: the batch system, the jobs and their workers, the lifetimes."""
        life = (f"workers retire from {_human(self.lifetime - (self.stagger or 0))} to "
                f"{_human(self.lifetime + (self.stagger or 0))}, leave by "
                f"{_human(self.deadline or 0)} (walltime {self.walltime})"
                if self.lifetime is not None
                else f"walltime {self.walltime or 'not set'}, no worker lifetime")
        workers = f"{self.cores} worker" + ("s" if self.cores > 1 else "")
        return (f"{CLASSES[self.batch.kind]} (dask-jobqueue): {self.min_jobs} to "
                f"{self.max_jobs} jobs (adaptive) of {workers} (1 thread each, memory "
                f"{self.memory} per job); {life}")

    def job_script(self) -> str:
        """The job script dask-jobqueue would submit (its scheduler address left open)."""
        cls = _cluster_class(self.batch.kind)
        job = cls.job_cls(PLACEHOLDER_SCHEDULER, name="dummy-name", **self.job_kwargs())
        return str(job.job_script())

    def start(self, worker_retries: int) -> Any:
        """The dask-jobqueue cluster, scaling adaptively between the plan's bounds
        (``JobAdaptive``); no job is submitted before a task (``prepare``) asks for one."""
        import dask

        cls = _cluster_class(self.batch.kind)
        options = dict(_config(self.batch.kind, "scheduler-options") or {})
        options["allowed_failures"] = worker_retries
        # saturation 1: a worker holds only the case it runs (as execute._local_cluster)
        with dask.config.set({"distributed.scheduler.worker-saturation": 1.0}):
            try:
                cluster = cls(job_cls=_job_class(cls.job_cls), scheduler_options=options,
                              **self.job_kwargs())
            except ValueError as e:  # dask-jobqueue's words for a bad setting
                raise RunError(f"--cluster {self.batch.kind}: {e}; nothing was submitted"
                               ) from e
        self.adaptive = cluster.adapt(Adaptive=JobAdaptive, kind=self.batch.kind,
                                      minimum_jobs=self.min_jobs, maximum_jobs=self.max_jobs)
        return cluster

    def prepare(self, client: Any, store_root: Path, say: Callable[[str], None]) -> None:
        """Give every worker its ``Retirement``; prove on the first job that the jobs see
        this store and run this code, before any case; refuse the run when jobs end or are
        refused before any worker came.

        The run writes a random token under ``STORE/probes/``; a task on the first worker
        (``probe_worker``) reads it and writes it back beside it; the run reads the reply. The
        same task tells a job that runs another code version (whose records would not be the
        cases' the run asked for).

        Raises:
            RunError: the token not seen or the reply not written (the store is not shared),
                another code version, a submission refused or ``EARLY_ENDS`` jobs ended before
                their workers came; naming the host, the job ids or the batch system's words.
        """
        if self.lifetime is not None:
            client.register_plugin(Retirement(self.lifetime, self.stagger or 0.0,
                                              self.deadline or self.lifetime))
        d = Path(store_root) / PROBE_DIR
        d.mkdir(parents=True, exist_ok=True)
        name, token = uuid.uuid4().hex[:12], uuid.uuid4().hex
        token_file, reply = d / f"{name}.token", d / f"{name}.reply"
        token_file.write_text(token)
        try:
            say(f"waiting for the first {self.batch.kind} job to start (its queue decides "
                "when)")
            fut = client.submit(probe_worker, str(store_root), name, key=f"store-probe-{name}",
                                pure=False)
            seen = self._wait_first_worker(fut)
            fut.release()
            host = seen["host"]
            if seen["token"] != token or seen["error"]:
                raise RunError(
                    f"--store {store_root}: the job on {host} does not see this run's files "
                    "there (" + (seen["error"] or f"the token {token_file} is not there")
                    + "): the store must be on a file system every node mounts; nothing was "
                    "run")
            try:
                answered = reply.read_text() == token
            except OSError:
                answered = False
            if not answered:
                raise RunError(f"--store {store_root}: the job on {host} wrote {reply} but "
                               "this run does not see it: the store must be on a file system "
                               "every node mounts; nothing was run")
            if seen["code"] != identity.code_version():
                raise RunError(f"the job on {host} runs {seen['code']}, this run "
                               f"{identity.code_version()}: the jobs must import the same "
                               "repose (jobqueue python, job-script-prologue); nothing was run")
            say(f"the first job ({host}) sees the store")
        finally:
            for f in (token_file, reply):
                f.unlink(missing_ok=True)
            try:
                d.rmdir()
            except OSError:  # another run's probe is there
                pass

    def _wait_first_worker(self, fut: Any) -> dict[str, str]:
        """The probe's result; a RunError when submissions are refused or jobs end before
        their workers come (``EARLY_ENDS``)."""
        kind = self.batch.kind
        while True:
            try:
                return dict(fut.result(timeout=1.0))
            except TimeoutError:
                pass
            adaptive = self.adaptive
            if adaptive is None:
                continue
            if adaptive.refused:
                raise RunError(f"--cluster {kind}: the batch system refused the job: "
                               f"{adaptive.refused[-1]}; nothing was run")
            if len(adaptive.ended_early) >= EARLY_ENDS:
                raise RunError(
                    f"--cluster {kind}: jobs {', '.join(adaptive.ended_early)} ended before "
                    "their worker reached this run: see their output (jobqueue."
                    f"{kind}.log-directory); can the nodes run jobqueue.{kind}.python with "
                    "repose, and reach this machine (jobqueue."
                    f"{kind}.scheduler-options, interface)?; nothing was run")


def _cluster_class(kind: str) -> Any:
    return getattr(_jobqueue(), CLASSES[kind])


def _job_class(base: type) -> type:
    """dask-jobqueue's job class of a kind, closed for good by ``close``.

    dask-jobqueue's ``Job.close`` cancels the job but leaves its status 'running', and
    ``SpecCluster.close`` asserts that every job it made is closed: a job object still
    referenced then (a cancelled job's, a failed submission's traceback) made ``close()``
    raise ``AssertionError`` and leave the other jobs running. This one marks itself closed.
    A submission the batch system refused keeps its words (``refusal``) for the run to say
    and ``JobAdaptive`` to drop (raised, it went to the event loop's log as a traceback and
    the job stayed, 'created', for ever).
    """

    async def start(self: Any) -> None:
        try:
            await base.start(self)  # type: ignore[attr-defined]
        except RuntimeError as e:  # dask-jobqueue's: "Command exited … stderr:\n<words>"
            words = str(e).split("stderr:", 1)[-1]
            self.refusal = "; ".join(line.strip() for line in words.splitlines()
                                     if line.strip())
            self.status = Status.running  # what SpecCluster awaits; there is no job to cancel

    async def close(self: Any) -> None:
        await base.close(self)  # type: ignore[attr-defined]
        await ProcessInterface.close(self)

    return type(base.__name__, (base,), {"start": start, "close": close, "refusal": ""})


async def queue_states(kind: str, job_ids: list[str]) -> set[str] | None:
    """The job ids that the batch system still has queued or running (None: it cannot say).

    SLURM only (``squeue``; a job gone from its list has ended); for the other kinds None, and
    a job of theirs that ends before its worker comes is not noticed (README).
    """
    if kind != "slurm" or not job_ids:
        return None
    proc = await asyncio.create_subprocess_exec(
        "squeue", "-h", "-o", "%i %T", "-j", ",".join(job_ids),
        stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE)
    out, err = await proc.communicate()
    if proc.returncode != 0:  # every id unknown: all ended; anything else: cannot say
        return set() if b"Invalid job id" in err else None
    live = set()
    for line in out.decode().splitlines():
        parts = line.split()
        if len(parts) == 2 and parts[1] not in SLURM_ENDED:
            live.add(parts[0])
    return live


def _job_start() -> float:
    """When this worker's job started [s, epoch]: the oldest of this process, its nanny and
    the job script that started them."""
    import psutil

    p: Any = psutil.Process()
    times = []
    for _ in range(3):
        if p is None:
            break
        times.append(p.create_time())
        p = p.parent()
    return min(times)


class Retirement(WorkerPlugin):
    """A worker's end before its job's walltime, without interrupting a case.

    At its lifetime (± the stagger, counted from its job's start) the worker stops taking
    cases (status closing_gracefully: the scheduler sends it no more, and ``JobAdaptive`` asks
    for a job to replace it), finishes the case it runs, and retires: the scheduler moves what
    it holds (packings) to another worker and removes it as expected, so a case it was given
    and had not started goes elsewhere without counting as a worker death. A retirement needs
    another worker to take what it holds: it is tried again every ``RETIRE_RETRY`` s until the
    replacement has come; at ``deadline`` the worker leaves anyway (its job would be killed).
    """

    name = "repose-retirement"

    def __init__(self, lifetime: float, stagger: float, deadline: float) -> None:
        self.lifetime, self.stagger, self.deadline = lifetime, stagger, deadline
        self._task: asyncio.Task[None] | None = None

    def setup(self, worker: Any) -> None:
        self._task = asyncio.ensure_future(self._retire(worker))

    def teardown(self, worker: Any) -> None:
        if self._task is not None:
            self._task.cancel()

    async def _retire(self, worker: Any) -> None:
        import random

        start = _job_start()
        when = start + self.lifetime + random.uniform(-self.stagger, self.stagger)
        await asyncio.sleep(max(0.0, when - time.time()))
        if worker.status != Status.running:
            return
        worker.status = Status.closing_gracefully  # no more cases for this worker
        logging.getLogger("distributed.worker").info(  # the worker's log, in its job's output
            "Lifetime reached (repose): %d case(s) running, finished before retiring",
            worker.state.executing_count)
        end = start + self.deadline
        while worker.state.executing_count and time.time() < end:
            await asyncio.sleep(0.5)
        while time.time() < end:
            retired = await worker.scheduler.retire_workers(
                workers=[worker.address], close_workers=False, remove=True,
                stimulus_id=f"repose-lifetime-{time.time()}")
            if retired:
                break
            await asyncio.sleep(RETIRE_RETRY)  # no other worker to take its packings yet
        self._task = None  # closing tears this plugin down: it must not cancel the close
        await worker.close(nanny=True, reason="repose-lifetime")


class JobAdaptive(Adaptive):
    """dask's adaptive scaling, which also replaces retiring workers and jobs that never came.

    - A worker that retires at its lifetime (``Retirement``) is counted out of the target at
      once: one more job is asked for while it finishes its case, and its job's place is
      given up (not submitted again) once it has left. Adaptive scale-down never picks it.
    - A job whose workers left the scheduler otherwise (cancelled, preempted, past its
      walltime, node lost) is dropped by the cluster after
      ``distributed.deploy.lost-worker-timeout`` and adaptive scaling submits a new one.
    - A job that ends before its worker reached the scheduler (cancelled or preempted while
      queued or starting, a worker that cannot start there) sends no such news: the cluster
      waited for it for ever. So every ``JOB_CHECK_INTERVAL`` the batch system is asked
      (``queue_states``) about the jobs whose workers have not come yet; one that ended is
      dropped, and the next adapt submits another. A refused submission is dropped likewise
      (and tried again at the next check).

    The scheduler runs in this process (dask-jobqueue starts it here), so the workers'
    states are read from it directly.

    Attributes:
        refused: the batch system's words for each refused submission.
        ended_early: ids of the jobs that ended before their worker came.
    """

    def __init__(self, cluster: Any, kind: str = "slurm", **kwargs: Any) -> None:
        self.kind = kind
        self.refused: list[str] = []
        self.ended_early: list[str] = []
        self._came: set[str] = set()  # ids of jobs whose workers reached the scheduler
        self._said: set[int] = set()  # refused submissions already counted (id of the job)
        self._retiring: set[str] = set()  # jobs whose workers retire by their lifetime
        self._scaling_down: set[str] = set()  # worker names this scaling retires itself
        self._checked = time.monotonic()
        super().__init__(cluster, **kwargs)

    def _workers_of(self) -> dict[str, set[str]]:
        """Job name -> the names its workers have (a job of n processes has n)."""
        spec = self.cluster.worker_spec  # type: ignore[attr-defined]
        return {str(name): {f"{name}{g}" for g in s.get("group", [""])}
                for name, s in spec.items()}

    def _states(self) -> dict[str, Status]:
        """Worker name -> its status on the scheduler."""
        scheduler = self.cluster.scheduler  # type: ignore[attr-defined]
        return {str(ws.name): ws.status for ws in scheduler.workers.values()}

    async def safe_target(self) -> int:
        target = await super().safe_target()
        return int(target) + len(self._retiring)  # their replacements, beyond the bounds

    async def workers_to_close(self, target: int) -> list[str]:
        names = await super().workers_to_close(target)
        retiring = set().union(*(self._workers_of().get(j, set()) for j in self._retiring))
        return [n for n in names if n not in retiring]

    async def scale_down(self, workers: Any) -> None:
        self._scaling_down |= {str(w) for w in workers}
        await super().scale_down(workers)

    async def adapt(self) -> None:
        cluster: Any = self.cluster  # a JobQueueCluster: .workers (jobs), .worker_spec
        states = self._states()
        names = self._workers_of()
        waiting: dict[str, str] = {}
        refused: list[str] = []
        for name, job in list(cluster.workers.items()):
            mine = names.get(str(name), {str(name)})
            if mine & set(states):
                self._came.add(str(job.job_id))
                if any(states.get(w) == Status.closing_gracefully
                       and w not in self._scaling_down for w in mine):
                    self._retiring.add(str(name))
            elif str(name) in self._retiring:  # retired and gone: its place is given up
                self._retiring.discard(str(name))
                cluster.worker_spec.pop(name, None)
                await self._drop(name)
            elif job.job_id is None and job.refusal:
                refused.append(name)
                if id(job) not in self._said:  # said at once; submitted again at a check
                    self._said.add(id(job))
                    self.refused.append(job.refusal)
                    log.warning("%s job submission refused: %s", self.kind, job.refusal)
            elif job.job_id is not None and str(job.job_id) not in self._came:
                waiting[str(job.job_id)] = name
        self._scaling_down &= set(states)
        now = time.monotonic()
        if (waiting or refused) and now - self._checked >= JOB_CHECK_INTERVAL:
            self._checked = now
            live = await queue_states(self.kind, list(waiting))
            ended = [] if live is None else [j for j in waiting if j not in live]
            for job_id in ended:
                self.ended_early.append(job_id)
                log.warning("job %s ended before its worker came; submitting another", job_id)
            for name in refused + [waiting[j] for j in ended]:
                await self._drop(name)
        await super().adapt()

    async def _drop(self, name: str) -> None:
        """Forget a job (cancelled if it still runs); the next adapt submits another in its
        place unless its place was given up. The cluster itself may have dropped it
        meanwhile (its lost-worker timeout)."""
        job = self.cluster.workers.pop(name, None)  # type: ignore[attr-defined]
        if job is not None:
            self._said.discard(id(job))
            await job.close()


def plan(batch: BatchCluster, n_cases: int) -> JobPlan:
    """The jobs of a run of ``n_cases`` cases from the site's configuration.

    Raises:
        RunError: ``cores`` or ``memory`` not set, a walltime in the wrong format, or
            distributed's lifetime options among the worker's; naming the configuration key.
    """
    kind = batch.kind
    cores, memory = _config(kind, "cores"), _config(kind, "memory")
    if cores is None or memory is None:
        raise RunError(
            f"--cluster {kind}: jobqueue.{kind}.cores and jobqueue.{kind}.memory must be set "
            f"(cores and memory per job): in ~/.config/dask/jobqueue.yaml (jobqueue: {kind}: "
            f"cores: 4, memory: 8GB) or as DASK_JOBQUEUE__{kind.upper()}__CORES=4 "
            f"DASK_JOBQUEUE__{kind.upper()}__MEMORY=8GB; nothing was submitted")
    if isinstance(cores, bool) or not isinstance(cores, int) or cores < 1:
        raise RunError(f"jobqueue.{kind}.cores = {cores!r}: allowed: an integer >= 1")
    args = [str(a) for a in (_config(kind, "worker-extra-args") or [])]
    own = [a for a in args if a.split("=")[0] in
           ("--lifetime", "--lifetime-stagger", "--lifetime-restart")]
    if own:
        raise RunError(
            f"jobqueue.{kind}.worker-extra-args has {own[0].split('=')[0]}: repose retires its "
            "workers itself, from the walltime, without interrupting a case (distributed's "
            "lifetime leaves in the middle of one and counts it as a worker death; "
            "--lifetime-restart restarts the worker inside a job the walltime then kills); "
            "allowed: without distributed's lifetime options")
    walltime = _config(kind, "walltime")
    life = stagger = end = None
    if walltime is not None:
        life, stagger, end = lifetime(walltime_seconds(kind, walltime))
    prologue = [str(line) for line in (_config(kind, "job-script-prologue") or [])]
    prologue += [f"export {k}={v}" for k, v in WORKER_ENV.items()]
    needed = max(1, math.ceil(n_cases / cores))
    top = needed if batch.max_jobs is None else min(batch.max_jobs, needed)
    return JobPlan(batch, cores, str(memory), None if walltime is None else str(walltime),
                   min(batch.min_jobs, top), top, life, stagger, end, args, prologue)


def _mount(path: Path) -> tuple[str, str]:
    """(mount point, file system type) of the file system holding ``path``."""
    best, fstype = "/", ""
    try:
        with open("/proc/self/mounts") as fh:
            for line in fh:
                parts = line.split()
                if len(parts) < 3:
                    continue
                point = parts[1].replace("\\040", " ")
                inside = path == Path(point) or Path(point) in path.parents
                if inside and len(point) >= len(best):
                    best, fstype = point, parts[2]
    except OSError:  # not Linux: no mount table to read
        pass
    return best, fstype


def check_store(store_root: Path, batch: BatchCluster) -> None:
    """Refuse a store that the jobs of a batch cluster cannot see, before any job is submitted.

    A path alone cannot tell whether another node mounts it; what it can tell is the usual
    mistake: a store in a folder that each node has its own of (``NODE_LOCAL_DIRS``, the
    run's ``$TMPDIR``) or in this node's memory (tmpfs). The jobs would then write every case
    where this run cannot read it. ``batch.shared_store`` says the folder is shared (a
    single-node cluster). ``JobPlan.prepare`` then checks the real thing on the first job.

    Raises:
        RunError: naming the store, why, and what is allowed.
    """
    if batch.shared_store:
        return
    path = Path(store_root).resolve()
    local = [Path(d) for d in NODE_LOCAL_DIRS]
    tmpdir = os.environ.get("TMPDIR")
    if tmpdir:
        local.append(Path(tmpdir).resolve())
    under = next((d for d in local if d == path or d in path.parents), None)
    point, fstype = _mount(path)
    why = (f"under {under}, a folder each node of a cluster has its own of" if under
           else f"on {fstype} ({point}), this node's memory" if fstype in NODE_LOCAL_FS
           else "")
    if why:
        raise RunError(
            f"--store {path}: {why}: the {batch.kind} jobs would write their cases where this "
            "run cannot read them; allowed: a store on a file system every node mounts "
            "(--store DIR in home, project or scratch space), or --shared-store when this "
            "one is shared (a single-node cluster); nothing was submitted")


def probe_worker(store_root: str, name: str) -> dict[str, str]:
    """What a job sees of the store (a task): the token the run wrote, and a reply written.

    Returns:
        host, the token read ('' when the file is not there), the worker's code version and
        an error text ('' when it could write its reply).
    """
    d = Path(store_root) / PROBE_DIR
    token_file = d / f"{name}.token"
    try:
        token = token_file.read_text()
    except OSError:
        token = ""
    error = ""
    if token:
        try:
            (d / f"{name}.reply").write_text(token)
        except OSError as e:
            error = f"cannot write {d / (name + '.reply')}: {e.strerror or e}"
    return {"host": socket.gethostname(), "token": token, "code": identity.code_version(),
            "error": error}
