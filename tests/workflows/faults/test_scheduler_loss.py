"""The dask scheduler of a ``--scheduler`` run killed (SIGKILL, a real ``dask scheduler``
process) after the first finished case: the run stops in one line with a non-zero exit,
records nothing as failed, and a plain rerun computes the cases left (issue 24). Records that
older versions wrote for lost tasks are computed again, never archived as failed."""

from __future__ import annotations

import subprocess
import sys
import time

import pytest
from fault_helpers import FAULTS, DaskCluster
from study_helpers import REPO, TINY, cli_env

from workflows.archive.dataset import open_archive
from workflows.archive.summary import describe_store
from workflows.execution import execute
from workflows.execution.records import Record
from workflows.execution.store import Store
from workflows.study.loader import load_study

pytestmark = [pytest.mark.faults, pytest.mark.cluster]


def test_a_killed_scheduler_stops_the_run_and_records_nothing_as_failed(tmp_path):
    cluster = DaskCluster(tmp_path)
    out, store = tmp_path / "f.nc", tmp_path / "store"
    err_log = tmp_path / "run.err"
    try:
        with err_log.open("w") as err:
            proc = subprocess.Popen(
                [sys.executable, "-m", "workflows.cli", "run", str(FAULTS), "-o", str(out),
                 "--scheduler", cluster.address], cwd=REPO, env=cli_env(),
                stdout=subprocess.PIPE, stderr=err, text=True)
        deadline = time.monotonic() + 300
        while proc.poll() is None and time.monotonic() < deadline:
            if Store.at(store).record_files():  # the first case is finished
                break
            time.sleep(0.02)
        assert proc.poll() is None, "the run ended before the kill: " + err_log.read_text()
        cluster.kill_scheduler()
        t_kill = time.monotonic()
        stdout, _ = proc.communicate(timeout=120)
        took = time.monotonic() - t_kill
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        cluster.stop()
    err = err_log.read_text()
    assert proc.returncode == 1, (stdout, err)
    assert "Traceback" not in err, err
    lines = [ln for ln in err.splitlines() if ln.startswith("repose run:")]
    assert len(lines) == 1, err
    assert lines[0].startswith(f"repose run: stopped: lost the dask scheduler {cluster.address}")
    assert "nothing was recorded for the cases that were queued or running" in lines[0]
    assert "run the same command again" in lines[0]
    records = Store(store, clean=False).records(
        p.stem for p in Store.at(store).record_files())
    assert 1 <= len(records) < 12, len(records)
    assert {r.status for r in records.values()} == {"ok"}  # was 10 'failed' (Cancelled…)
    ds = open_archive(out)  # the archive of what the store held; the rest 'missing'
    status = {str(i): str(s) for i, s in zip(ds.case_id.values.ravel(), ds.status.values.ravel(),
                                             strict=True)}
    assert set(status.values()) == {"ok", "missing"}
    # (the worker, alive, may finish the case it had after the run stopped: a valid record)
    assert 1 <= sum(s == "ok" for s in status.values()) <= len(records)
    assert {i for i, s in status.items() if s == "ok"} <= set(records)

    # the plain rerun computes every case the scheduler took with it (was "0 to run")
    again = execute.run_study(load_study(FAULTS), out, workers=0, stream=None)
    assert (again.n_reused, again.n_run, again.n_ok) == (len(records), 12 - len(records),
                                                         12 - len(records))
    print(f"scheduler killed after {len(records)} of 12 cases: exit 1 {took:.1f} s later")


def test_records_of_lost_tasks_from_older_versions_are_computed_again(tmp_path):
    """A store of the reported bug: cases stored 'failed' with the executor's reason for a lost
    task. A plain run computes them (was: '0 to run') and no archive shows them failed."""
    study = load_study(TINY)  # 4 cases
    store = Store(tmp_path / "store")
    lost = [c for c in study.cases][:2]
    reasons = ["task error: FutureCancelledError: case-x cancelled for reason: "
               "scheduler-connection-lost.", "worker died: KilledWorker: the worker process "
               "running it died 3 times (killed, out of memory or a crash; retried each time)"]
    for c, why in zip(lost, reasons, strict=True):
        rec = Record.from_dict({"id": c.case_id, "kind": "case", "status": "failed",
                                "reason": why, "stage_id": c.stage_id})
        store.put(rec)
        assert store.get(c.case_id).failure == "infrastructure"
    assert "lost (to run again)" in describe_store(tmp_path / "store")  # not 'failed'
    only = execute.run_study(study, tmp_path / "only.nc", workers=0, stream=None,
                             archive_only=True)
    ds = open_archive(only.archive)
    assert "failed" not in {str(s) for s in ds.status.values.ravel()}  # 'missing', not failed
    summary = execute.run_study(study, tmp_path / "a.nc", workers=0, stream=None)
    assert (summary.n_reused, summary.n_run, summary.n_ok) == (0, 4, 4)
    assert {store.get(c.case_id).status for c in lost} == {"ok"}
    assert {store.get(c.case_id).failure for c in study.cases} == {"none"}
