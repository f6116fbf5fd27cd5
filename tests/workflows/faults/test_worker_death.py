"""A dask worker process killed (SIGKILL) while it runs a case, on a real LocalCluster: the case
is retried on a worker again; once its every attempt killed its worker it is left unrecorded
(a lost worker is never the case's failure, issue 24: it was recorded 'failed'), the rest of the
study finishes, the archive is written and the run ends with ``CasesLost``; a plain rerun
computes the case."""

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
from workflows.execution.errors import CasesLost
from workflows.execution.store import Store
from workflows.study.loader import load_study

pytestmark = [pytest.mark.faults, pytest.mark.cluster]

GRID = ["grid.aspect=[1, 2]", "grid.seed=[0, 1]"]  # 4 cases, 4 packings


class Killer(threading.Thread):
    """SIGKILLs the process holding a case's claim (the worker running it), ``times[case]``
    times per case: each kill lands after the worker took the claim, before it wrote the
    record (the case computes for a second at least in a new worker: it loads the kernels)."""

    def __init__(self, store, times: dict[str, int]) -> None:
        super().__init__(daemon=True)
        self.store, self.times = store, dict(times)
        self.killed: dict[str, list[int]] = {k: [] for k in times}
        self.stop = threading.Event()

    def run(self) -> None:
        while not self.stop.is_set():
            for case, pids in lock_holders(self.store).items():
                if case not in self.times or len(self.killed[case]) >= self.times[case]:
                    continue
                for pid in pids - set(self.killed[case]):
                    assert pid != os.getpid()  # a worker process, never the run itself
                    os.kill(pid, signal.SIGKILL)
                    self.killed[case].append(pid)
            time.sleep(0.01)


def test_a_killed_worker_is_retried_then_its_case_left_unrecorded(tmp_path):
    study = load_study(FAULTS, GRID)
    ids = [c.case_id for c in study.cases]
    retried, doomed = ids[0], ids[3]  # different packings: killing one case spares the other
    killer = Killer(tmp_path / "store", {retried: 1, doomed: 2})
    killer.start()
    log = io.StringIO()
    try:
        # one retry allowed: 'retried' dies once and runs again, 'doomed' dies twice
        with pytest.raises(CasesLost) as lost:
            execute.run_study(study, tmp_path / "a.nc", workers=2, worker_retries=1,
                              stream=log)
    finally:
        killer.stop.set()
        killer.join(timeout=10)
    assert len(killer.killed[retried]) == 1 and len(killer.killed[doomed]) == 2, killer.killed
    label = next(c.label() for c in study.cases if c.case_id == doomed)
    assert [lb for lb, _why in lost.value.lost] == [label]
    why = lost.value.lost[0][1]
    assert why.startswith("the worker process running it died 2 times (KilledWorker"), why
    message = lost.value.message()
    assert message.startswith(f"1 case(s) not computed, for reasons outside the case ({why})")
    assert "nothing was recorded for them" in message and "run the same command again" in message
    assert "Traceback" not in log.getvalue()
    store = Store(tmp_path / "store")
    rec = store.get(retried)
    assert rec.status == "ok"
    assert rec.pid not in killer.killed[retried]  # computed again by a live worker
    assert not store.has(doomed)  # was: a 'failed' record, which a plain rerun never ran again
    ds = xr.open_dataset(tmp_path / "a.nc")
    by_id = {str(i): str(s) for i, s in zip(ds.case_id.values.ravel(), ds.status.values.ravel(),
                                            strict=True)}
    assert by_id[doomed] == "missing"
    assert sum(s == "ok" for s in by_id.values()) == 3

    # the plain rerun computes the lost case; every case gives what a run without faults gives
    again = execute.run_study(study, tmp_path / "a.nc", workers=0, stream=None)
    assert (again.n_reused, again.n_run, again.n_ok) == (3, 1, 1)
    ref = tmp_path / "ref" / "ref.nc"
    execute.run_study(study, ref, workers=0, stream=None)
    xr.testing.assert_identical(timing_free(xr.open_dataset(tmp_path / "a.nc")),
                                timing_free(xr.open_dataset(ref)))
