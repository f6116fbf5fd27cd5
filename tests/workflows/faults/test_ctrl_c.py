"""Ctrl-C as a terminal sends it, SIGINT to the whole process group of a ``repose run`` on a
LocalCluster (and SIGTERM to the run, as ``kill PID`` sends it): no traceback (the workers
never see SIGINT), the partial archive written and said, a prompt non-zero exit, no process of
the group left."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time

import pytest
from fault_helpers import FAULTS, lock_holders
from study_helpers import REPO, cli_env

from workflows.archive.dataset import open_archive
from workflows.execution.store import Store

pytestmark = [pytest.mark.faults, pytest.mark.cluster]


def _group_gone(pgid: int, within: float) -> bool:
    deadline = time.monotonic() + within
    while time.monotonic() < deadline:
        try:
            os.killpg(pgid, 0)
        except ProcessLookupError:
            return True
        time.sleep(0.1)
    return False


@pytest.mark.parametrize(("sig", "moment"), [("SIGINT", "cluster-start"), ("SIGINT", "mid-case"),
                                             ("SIGTERM", "mid-case")])
def test_ctrl_c_or_sigterm_stops_the_run_cleanly(tmp_path, sig, moment):
    out, store, log = tmp_path / "f.nc", tmp_path / "store", tmp_path / "err.log"
    cmd = [sys.executable, "-m", "workflows.cli", "run", str(FAULTS), "-o", str(out),
           "--workers", "2"]
    with log.open("w") as err:
        proc = subprocess.Popen(cmd, cwd=REPO, env=cli_env(), stdout=subprocess.PIPE,
                                stderr=err, text=True, start_new_session=True)
    try:
        deadline = time.monotonic() + 180
        while proc.poll() is None and time.monotonic() < deadline:
            if moment == "cluster-start":  # the workers are being spawned
                if "numba cache warm" in log.read_text():
                    break
            else:  # a case finished and a worker runs another one now
                done = Store.at(store).record_files()
                held = lock_holders(store)
                if done and any(pids - {proc.pid} for pids in held.values()):
                    break
            time.sleep(0.02)
        assert proc.poll() is None, "the run ended before the signal: " + log.read_text()
        t_sig = time.monotonic()
        if sig == "SIGINT":
            os.killpg(proc.pid, signal.SIGINT)  # the run, its workers, all of the group
        else:
            os.kill(proc.pid, signal.SIGTERM)  # the run only
        proc.communicate(timeout=120)
        took = time.monotonic() - t_sig
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=30)
    err = log.read_text()
    assert proc.returncode == 130, err
    assert "Traceback" not in err and "KeyboardInterrupt" not in err, err
    assert "distributed.nanny" not in err, err
    m = re.search(fr"stopped \({sig}\): archive of (\d+) of 12 cases written to (\S+?)[ ;]", err)
    assert m and m[2] == str(out), err
    assert f"finished cases are in the store {store}" in err
    ds = open_archive(out)  # a complete repose archive, readable
    n_records = len(Store.at(store).record_files())
    assert int((ds.status == "ok").sum()) == int(m[1]) == n_records
    if moment == "mid-case":
        assert 1 <= n_records < 12
    assert _group_gone(proc.pid, 30), "processes of the run are left after it exited"
    print(f"{sig} at {moment}: exit {took:.1f} s after SIGINT, {n_records} of 12 cases archived")
