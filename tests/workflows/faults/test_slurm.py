"""``repose run --cluster slurm`` on a real single-node SLURM (``slurm_node``): the results of a
local run, every job released at the end and on Ctrl-C, a job cancelled in the middle of a case
replaced with nothing lost or computed twice, and stores the jobs cannot see refused before any
case runs. Skipped, with the reason, where slurm-wlm and munge are not installed (``.ci/run``
installs them) or the daemons do not start."""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import pytest
from fault_helpers import lock_holders, record_files
from slurm_node import SlurmNode, unavailable
from study_helpers import REPO, TINY, cli_env

from workflows.archive.dataset import open_archive
from workflows.execution import clusters
from workflows.execution.clusters import BatchCluster
from workflows.execution.store import Store
from workflows.study.loader import load_study

pytestmark = [pytest.mark.faults, pytest.mark.cluster]
# dask-jobqueue's defaults loaded before any dask.config.set here: leaving a set begun before
# they were loaded drops them
clusters._jobqueue()

# the tiny study, slower (about 6 s per case) and twice as many cases: a job can be cancelled
# while its worker computes one, with cases left for a replacement job — enough of them that
# the surviving job has not finished them all before the replacement's worker has started
# (at 3 s per case, with the machine loaded, it had: the replacement computed nothing)
SLOW = ["--set", "protocol.rate=0.0025", "--set", "grid.seed=4"]
LOST_WORKER_TIMEOUT = "3s"  # dask's default 15 s before a lost job is replaced, cut for speed


@pytest.fixture(scope="module")
def slurm():
    """A single-node SLURM for this module's tests; stopped by PID at the end.

    Its folder is made directly in the system's temporary folder: munged wants every folder
    above its socket open to all, and pytest's are not."""
    why = unavailable()
    if why:
        pytest.skip(why)
    node = SlurmNode(Path(tempfile.mkdtemp(prefix="repose-slurm-")))
    try:
        try:
            node.start()
        except (RuntimeError, OSError, subprocess.CalledProcessError) as e:
            pytest.skip(f"a single-node SLURM did not start here: {e}")
        yield node
    finally:
        node.stop()
        shutil.rmtree(node.root, ignore_errors=True)


def _env(node: SlurmNode, tmp: Path, **extra: str) -> dict[str, str]:
    """The run's environment: this node, and the site settings a jobqueue.yaml would hold."""
    jq = "DASK_JOBQUEUE__SLURM__"
    return cli_env({
        "SLURM_CONF": str(node.conf),
        jq + "CORES": "1", jq + "MEMORY": "1GB", jq + "WALLTIME": "00:10:00",
        jq + "QUEUE": node.partition, jq + "LOG_DIRECTORY": str(tmp / "jobs"),
        jq + "SCHEDULER_OPTIONS": json.dumps({"host": "127.0.0.1",
                                              "dashboard_address": "127.0.0.1:0"}),
        "DASK_DISTRIBUTED__DEPLOY__LOST_WORKER_TIMEOUT": LOST_WORKER_TIMEOUT,
        **extra})


def _cli(args: list[str], env: dict[str, str], timeout: float = 300
         ) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "workflows.cli", *map(str, args)], cwd=REPO,
                          env=env, capture_output=True, text=True, timeout=timeout)


@contextmanager
def _running(env: dict[str, str], tmp: Path, *args: str) -> Iterator[
        tuple[subprocess.Popen, Path]]:
    """``repose run TINY -o TMP/a.nc --cluster slurm --shared-store ARGS`` in a session of its
    own (a Ctrl-C to its group reaches it alone); killed at the end if it still runs.

    Yields:
        (the process, the file its stderr goes to).
    """
    log = tmp / "run.log"
    cmd = [sys.executable, "-m", "workflows.cli", "run", str(TINY), "-o", str(tmp / "a.nc"),
           "--cluster", "slurm", "--shared-store", *args]
    with log.open("w") as err:
        proc = subprocess.Popen(cmd, cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=err,
                                text=True, start_new_session=True)
    try:
        yield proc, log
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()


def _live_jobs(node: SlurmNode, within: float = 15.0) -> list[tuple[str, str]]:
    """The node's jobs still pending or running after ``within`` seconds (scancel is
    asynchronous: a cancelled job leaves RUNNING within a second or two)."""
    t_end = time.monotonic() + within
    while True:
        live = node.jobs("pending,running,suspended,completing")
        if not live or time.monotonic() > t_end:
            return live
        time.sleep(0.3)


def _job_of(pid: int) -> str:
    """The SLURM job a process runs in ('' for one outside any job)."""
    try:
        env = Path(f"/proc/{pid}/environ").read_bytes().split(b"\0")
    except OSError:
        return ""
    job = next((e for e in env if e.startswith(b"SLURM_JOB_ID=")), b"")
    return job.split(b"=", 1)[1].decode() if job else ""


def _marker_job(node: SlurmNode) -> int:
    """Submit a no-op job; its id (SLURM numbers jobs one after the other)."""
    out = subprocess.run(["sbatch", "--parsable", "-p", node.partition, "-o", "/dev/null",
                          "--wrap", "true"], env=node.env(), capture_output=True, text=True,
                         check=True)
    return int(out.stdout.strip().split(";")[0])


def test_a_study_on_slurm_gives_the_local_results_and_releases_its_jobs(slurm, tmp_path):
    env = _env(slurm, tmp_path)
    local, on_slurm = tmp_path / "local" / "a.nc", tmp_path / "slurm" / "a.nc"
    r = _cli(["run", TINY, "-o", local, "--workers", "0", "-q"], env)
    assert r.returncode == 0, r.stderr
    r = _cli(["run", TINY, "-o", on_slurm, "--cluster", "slurm", "--shared-store"], env)
    assert r.returncode == 0, r.stderr
    assert "running on SLURMCluster (dask-jobqueue): 0 to 4 jobs" in r.stderr, r.stderr
    assert "the first job (" in r.stderr and "sees the store" in r.stderr, r.stderr
    assert "4 ok, 0 failed" in r.stdout, r.stdout
    assert _live_jobs(slurm) == []  # every job released when the run ended
    # the cases ran in the jobs: each job wrote its worker's log where the configuration said
    assert list((tmp_path / "jobs").glob("dask-worker-*.err")), "no job ran a worker"
    cmp = _cli(["compare", local, on_slurm], env)
    assert cmp.returncode == 0, cmp.stdout + cmp.stderr


def test_a_job_cancelled_mid_case_is_replaced_and_nothing_is_lost_or_computed_twice(
        slurm, tmp_path):
    env = _env(slurm, tmp_path)
    out, store = tmp_path / "a.nc", tmp_path / "store"
    case_ids = {c.case_id for c in load_study(TINY, SLOW[1::2]).cases}
    held_by_job: dict[str, set[str]] = {}  # job -> case ids its workers held claims on

    def watch_claims() -> dict[str, str]:
        """Case id -> job of the worker computing it now (stage claims left out)."""
        now = {}
        for key, pids in lock_holders(store).items():
            for pid in pids:
                job = _job_of(pid)
                if job and key in case_ids:
                    now[key] = job
                    held_by_job.setdefault(job, set()).add(key)
        return now

    with _running(env, tmp_path, "--max-jobs", "2", *SLOW) as (proc, log):
        deadline = time.monotonic() + 240
        target = None
        while proc.poll() is None and time.monotonic() < deadline:
            now = {k: j for k, j in watch_claims().items()
                   if k not in {p.stem for p in Store.at(store).record_files()}}
            if now and Store.at(store).record_files():
                target = next(iter(now.items()))  # a case running in a job, one done
                break
            time.sleep(0.05)
        assert target is not None, "no job computed a case: " + log.read_text()
        case_id, job = target
        before = record_files(store)
        submitted = {j for j, _ in slurm.jobs()}
        slurm.scancel(job)
        while proc.poll() is None and time.monotonic() < deadline:
            watch_claims()
            time.sleep(0.05)
        stdout, _ = proc.communicate(timeout=60)
    text = log.read_text()
    assert proc.returncode == 0, text
    assert "8 ok, 0 failed" in stdout, stdout + text
    after = record_files(store)
    # no case lost: all 8 in the store and the archive; none computed twice: every record that
    # was there when the job was cancelled is the same file, unchanged
    assert len(after) == 8
    assert all(after[name] == snap for name, snap in before.items())
    ds = open_archive(out)
    assert (ds.status.values == "ok").all()
    # the cancelled job's case was computed again, elsewhere, after the cancel
    rec = Store(store, clean=False).get(case_id)
    assert rec.status == "ok" and f"{case_id}.json" not in before
    # a job submitted after the cancel (adaptive scaling replacing the lost one) ran cases
    replacements = set(held_by_job) - submitted
    assert replacements, (f"no replacement job computed a case (jobs {held_by_job}, "
                          f"before the cancel {submitted})")
    assert _live_jobs(slurm) == []


def test_ctrl_c_stops_the_run_and_releases_every_job(slurm, tmp_path):
    env = _env(slurm, tmp_path)
    store = tmp_path / "store"
    with _running(env, tmp_path, "--max-jobs", "2", *SLOW) as (proc, log):
        deadline = time.monotonic() + 240
        while proc.poll() is None and time.monotonic() < deadline:
            if Store.at(store).record_files() and slurm.jobs("running"):
                break
            time.sleep(0.05)
        assert proc.poll() is None, "the run ended before Ctrl-C: " + log.read_text()
        os.killpg(proc.pid, signal.SIGINT)  # as a terminal sends it: the whole group
        proc.communicate(timeout=60)
    text = log.read_text()
    assert proc.returncode == 130, text
    assert "stopped (SIGINT): archive of" in text and "Traceback" not in text, text
    assert _live_jobs(slurm) == []


def test_a_node_local_store_is_refused_before_any_job_is_submitted(slurm, tmp_path):
    env = _env(slurm, tmp_path)
    store = Path("/tmp") / f"repose-local-store-{os.getpid()}"
    try:
        first = _marker_job(slurm)
        r = _cli(["run", TINY, "-o", tmp_path / "a.nc", "--store", store, "--cluster",
                  "slurm"], env)
        second = _marker_job(slurm)
    finally:
        shutil.rmtree(store, ignore_errors=True)
    assert r.returncode == 1, r.stderr
    assert f"--store {store}: under /tmp, a folder each node of a cluster has its own" \
        in r.stderr and "nothing was submitted" in r.stderr, r.stderr
    assert "Traceback" not in r.stderr
    assert second == first + 1  # no job between the two markers


def _hiding_python(tmp: Path, store: Path) -> Path:
    """A 'python' for the jobs that sees an empty tmpfs where the store is: what a job on
    another node sees of a store on this node's local disk."""
    wrapper = tmp / "node-local-python"
    wrapper.write_text(
        "#!/bin/sh\n"
        "exec unshare --mount --propagation private sh -c "
        "'mount -t tmpfs tmpfs \"$0\" && exec \"$@\"' "
        f"'{store}' '{sys.executable}' \"$@\"\n")
    wrapper.chmod(0o755)
    return wrapper


def test_a_store_the_jobs_do_not_see_is_refused_before_any_case_runs(slurm, tmp_path):
    store = tmp_path / "store"
    store.mkdir()
    probe = subprocess.run(["unshare", "--mount", "true"], capture_output=True)
    if probe.returncode != 0:
        pytest.skip("unshare --mount is not allowed here: cannot give a job its own view of "
                    "the store")
    env = _env(slurm, tmp_path,
               DASK_JOBQUEUE__SLURM__PYTHON=str(_hiding_python(tmp_path, store)))
    # --shared-store: the user says it is shared, the first job proves it is not
    r = _cli(["run", TINY, "-o", tmp_path / "a.nc", "--store", store, "--cluster", "slurm",
              "--shared-store"], env)
    assert r.returncode == 1, r.stderr
    assert "does not see this run's files there" in r.stderr, r.stderr
    assert "Traceback" not in r.stderr
    assert Store.at(store).record_files() == []  # no case ran
    assert not (store / "probes").exists()  # the probe's files removed
    assert _live_jobs(slurm) == []


def test_the_cluster_closes_with_a_cancelled_job_still_referenced(slurm, tmp_path,
                                                                  monkeypatch):
    import dask
    from distributed import Client

    from workflows.execution.clusters import plan

    monkeypatch.setenv("SLURM_CONF", str(slurm.conf))
    with dask.config.set(_site_config(slurm, tmp_path)):
        cluster = plan(BatchCluster("slurm", max_jobs=1), 1).start(worker_retries=2)
        client = Client(cluster)
        try:
            fut = client.submit(time.sleep, 300, pure=False)  # keeps a job asked for
            client.wait_for_workers(1, timeout=120)
            (job_id, _), = slurm.jobs("running")
            held = [j for j in cluster.workers.values() if j.job_id == job_id]  # a reference
            slurm.scancel(job_id)
            deadline = time.monotonic() + 60
            while any(j.job_id == job_id for j in cluster.workers.values()) \
                    and time.monotonic() < deadline:
                time.sleep(0.2)  # the cluster lets go of the lost job
            assert held and all(j.job_id != job_id for j in cluster.workers.values())
            fut.cancel()
        finally:
            client.close()
            cluster.close()  # dask-jobqueue's job class left it 'running': AssertionError
    assert _live_jobs(slurm) == []


def test_a_job_cancelled_before_its_worker_came_is_replaced(slurm, tmp_path):
    env = _env(slurm, tmp_path)
    with _running(env, tmp_path, "-q") as (proc, log):
        deadline = time.monotonic() + 120
        first = None
        while proc.poll() is None and first is None and time.monotonic() < deadline:
            jobs = slurm.jobs("pending,running")
            first = jobs[0][0] if jobs else None
            time.sleep(0.02)
        assert first is not None, "no job was submitted: " + log.read_text()
        slurm.scancel(first)  # its worker takes seconds to start: it never reached the run
        stdout, _ = proc.communicate(timeout=240)
    text = log.read_text()
    assert proc.returncode == 0, text
    assert "4 ok, 0 failed" in stdout, stdout + text
    assert f"job {first} ended before its worker came; submitting another" in text, text
    job_log = tmp_path / "jobs" / f"dask-worker-{first}.err"  # none if cancelled while queued
    assert not job_log.exists() or "Registered to" not in job_log.read_text()
    assert _live_jobs(slurm) == []


@pytest.mark.parametrize(("setting", "value", "said"), [
    ("PYTHON", "/nonexistent/python3", "ended before their worker reached this run"),
    ("QUEUE", "no-such-partition", "the batch system refused the job: "),
])
def test_jobs_that_cannot_start_a_worker_stop_the_run_before_any_case(
        slurm, tmp_path, setting, value, said):
    env = _env(slurm, tmp_path, **{f"DASK_JOBQUEUE__SLURM__{setting}": value})
    store = tmp_path / "store"
    r = _cli(["run", TINY, "-o", tmp_path / "a.nc", "--cluster", "slurm", "--shared-store"],
             env, timeout=240)
    assert r.returncode == 1, r.stderr
    assert said in r.stderr and "nothing was run" in r.stderr, r.stderr
    assert "Traceback" not in r.stderr
    assert Store.at(store).record_files() == []
    assert _live_jobs(slurm) == []


def _site_config(node: SlurmNode, tmp: Path, **extra: Any) -> dict[str, Any]:
    """``_env``'s jobqueue settings as dask configuration (for a run in this process)."""
    settings: dict[str, Any] = {
        k.removeprefix("DASK_JOBQUEUE__SLURM__").lower().replace("_", "-"): v
        for k, v in _env(node, tmp).items() if k.startswith("DASK_JOBQUEUE__SLURM__")}
    settings["cores"] = 1
    settings["scheduler-options"] = json.loads(settings["scheduler-options"])
    settings.update(extra)
    # key by key: a whole 'jobqueue.slurm' would replace dask-jobqueue's defaults
    return {**{f"jobqueue.slurm.{k}": v for k, v in settings.items()},
            "distributed.deploy.lost-worker-timeout": LOST_WORKER_TIMEOUT}


@pytest.mark.slow  # 1.5-5 min on the 2-CPU test node (comment below): opt-in (-m slow)
def test_workers_retire_at_their_lifetime_without_interrupting_a_case(slurm, tmp_path,
                                                                      monkeypatch):
    import dask

    from workflows.execution import execute

    # lifetimes of 12 ± 1 s from the job's start (a 2 min walltime's would be 1.7 min: too
    # long for a test), the same retirement as any: stop taking cases, finish the running one,
    # hand over, leave. Cases of about a minute (rate 0.0005), so both jobs' lifetimes come in
    # their first case on any machine (at rate 0.005 a quiet machine finished every case before
    # a lifetime: no worker retired). The test node's 2 CPUs hold both jobs, so their
    # replacements start when the retiring workers leave at the 100 s deadline: 1.5-5 minutes
    monkeypatch.setattr(clusters, "lifetime", lambda walltime: (12.0, 1.0, 100.0))
    monkeypatch.setenv("SLURM_CONF", str(slurm.conf))
    study = load_study(TINY, ["protocol.rate=0.0005"])
    with dask.config.set(_site_config(slurm, tmp_path, walltime="00:02:00")):
        summary = execute.run_study(study, tmp_path / "a.nc", stream=None, batch=BatchCluster(
            "slurm", max_jobs=2, shared_store=True))
    assert (summary.n_ok, summary.n_failed) == (4, 0), summary.failures
    logs = {p.stem: p.read_text() for p in (tmp_path / "jobs").glob("dask-worker-*.err")}
    retired = [t for t in logs.values() if "Reason: repose-lifetime" in t]
    assert len(retired) >= 2, "workers did not retire by their lifetime"
    # at least one was in the middle of a case then, and finished it
    assert any(re.search(r"Lifetime reached \(repose\): [1-9] case", t) for t in retired)
    for name, text in logs.items():  # no case interrupted, no job killed by its walltime
        assert "Task cancelled" not in text and "TIME LIMIT" not in text, name
    assert _live_jobs(slurm) == []
