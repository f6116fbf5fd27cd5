"""A dask worker process killed (SIGKILL) while it runs a case, on a real LocalCluster: the case
is retried on a worker again, or recorded 'failed' with the reason once its every attempt killed
its worker; the study finishes and writes its archive."""

from __future__ import annotations

import io
import os
import signal
import threading
import time

import pytest
import xarray as xr
from fault_helpers import FAULTS, lock_holders
from study_helpers import timing_free

from workflows.execution import execute
from workflows.execution.store import Store
from workflows.study.loader import load_study

pytestmark = [pytest.mark.faults, pytest.mark.cluster]

GRID = ["grid.aspect=[1, 2]", "grid.seed=[0, 1]"]  # 4 cases, 4 packings


class Killer(threading.Thread):
    """SIGKILLs the process holding a case's claim (the worker running it), ``times[case]``
    times per case: each kill lands after the worker took the claim, before it wrote the
    record (the case computes for a second at least in a new worker: it loads the kernels)."""

    def __init__(self, lock_dir, times: dict[str, int]) -> None:
        super().__init__(daemon=True)
        self.lock_dir, self.times = lock_dir, dict(times)
        self.killed: dict[str, list[int]] = {k: [] for k in times}
        self.stop = threading.Event()

    def run(self) -> None:
        while not self.stop.is_set():
            for case, pids in lock_holders(self.lock_dir).items():
                if case not in self.times or len(self.killed[case]) >= self.times[case]:
                    continue
                for pid in pids - set(self.killed[case]):
                    assert pid != os.getpid()  # a worker process, never the run itself
                    os.kill(pid, signal.SIGKILL)
                    self.killed[case].append(pid)
            time.sleep(0.01)


def test_a_killed_worker_is_retried_then_its_case_recorded_failed(tmp_path):
    study = load_study(FAULTS, GRID)
    ids = [c.case_id for c in study.cases]
    retried, doomed = ids[0], ids[3]  # different packings: killing one case spares the other
    killer = Killer(tmp_path / "store" / "locks", {retried: 1, doomed: 2})
    killer.start()
    log = io.StringIO()
    try:
        # one retry allowed: 'retried' dies once and runs again, 'doomed' dies twice
        summary = execute.run_study(study, tmp_path / "a.nc", workers=2, worker_retries=1,
                                    stream=log)
    finally:
        killer.stop.set()
        killer.join(timeout=10)
    assert len(killer.killed[retried]) == 1 and len(killer.killed[doomed]) == 2, killer.killed
    assert (summary.n_cases, summary.n_run, summary.n_ok, summary.n_failed) == (4, 4, 3, 1), (
        summary.failures, ids)
    store = Store(tmp_path / "store")
    rec = store.get(retried)
    assert rec.status == "ok"
    assert rec.pid not in killer.killed[retried]  # computed again by a live worker
    bad = store.get(doomed)
    assert bad.status == "failed"
    assert bad.reason.startswith("worker died: KilledWorker: the worker process running it "
                                 "died 2 times"), bad.reason
    assert "Traceback" not in log.getvalue()
    ds = xr.open_dataset(tmp_path / "a.nc")
    by_id = {str(i): (str(s), str(r)) for i, s, r in zip(
        ds.case_id.values.ravel(), ds.status.values.ravel(), ds.status_reason.values.ravel(),
        strict=True)}
    assert by_id[doomed] == ("failed", bad.reason)
    assert sum(s == "ok" for s, _r in by_id.values()) == 3

    # the retried case and the others give what a run without faults gives
    ref = tmp_path / "ref" / "ref.nc"
    execute.run_study(study, ref, workers=0, stream=None)
    want = timing_free(xr.open_dataset(ref))
    got = timing_free(ds)
    ok = got.status == "ok"
    for var in ("theta_s", "p_d"):
        xr.testing.assert_identical(got[var].where(ok), want[var].where(ok))
    assert int(ok.sum()) == 3 and by_id[retried][0] == "ok"
