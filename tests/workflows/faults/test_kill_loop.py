"""SIGKILL of ``repose run`` at 20 random moments over a 12-case study, restarting after each:
no finished case lost or computed again, no unreadable archive, and at the end the study is
complete with the results of a run that was never killed."""

from __future__ import annotations

import os
import random
import re
import signal
import subprocess
import sys
import time
from datetime import datetime
from pathlib import Path

import pytest
import xarray as xr
from fault_helpers import FAULTS, lock_holders, record_files
from study_helpers import REPO, cli_env, timing_free

from workflows.archive.dataset import NotAnArchive, open_archive
from workflows.execution.store import Store

pytestmark = pytest.mark.faults

KILLS = 20
SEED = 14  # the RNG of the kill moments (issue 14)
STRATA = 4  # the moments are spread over quarters of each run's duration


def _cmd(out: Path) -> list[str]:
    # --workers 0: the run computes its cases itself, so the kill lands in a case (not only in
    # a process that hands cases to workers) and /proc/locks tells which one it was in
    return [sys.executable, "-m", "workflows.cli", "run", str(FAULTS), "-o", str(out),
            "--workers", "0", "-q"]


def _epoch(iso: str) -> float:
    return datetime.fromisoformat(iso).timestamp()


def _phases(store: Path, t0: float, t1: float) -> tuple[float, float, float]:
    """(start-up, cases, archive and exit) [s] of an uninterrupted run, from its records."""
    recs = Store(store, clean=False).records(p.stem for p in Store.at(store).record_files())
    first = min(_epoch(r.started) for r in recs.values())
    last = max(_epoch(r.finished) for r in recs.values())
    return first - t0, last - first, t1 - last


def _where(store: Path, pid: int, case_ids: set[str]) -> str:
    """What the run was doing at this instant: in a case, in a packing, or elsewhere."""
    held = {k for k, pids in lock_holders(store).items() if pid in pids}
    if held & case_ids:
        return "case"
    return "packing" if held else "other"


def _check_archive(out: Path, records: dict) -> None:
    if not out.exists():
        return
    try:
        ds = open_archive(out)  # raises NotAnArchive on a truncated or foreign file
    except NotAnArchive as e:
        pytest.fail(f"unreadable archive after a kill: {e}")
    archived = {str(i) for i, s in zip(ds.case_id.values.ravel(), ds.status.values.ravel(),
                                       strict=True) if s != "missing"}
    assert archived <= {name[:-5] for name in records}  # only cases the store holds


def _finish(out: Path, store: Path, seen: dict, ref_out: Path,
            r: subprocess.CompletedProcess | None = None) -> None:
    """A run that was not killed completes the study: it reports what the runs before it
    finished as reused (not run again), those records are unchanged, the archive is the
    uninterrupted run's."""
    if r is None:
        r = subprocess.run(_cmd(out), cwd=REPO, env=cli_env(), capture_output=True, text=True,
                           timeout=600)
    assert r.returncode == 0, r.stderr
    n_kept = len(seen)
    assert re.search(fr"12 cases: {n_kept} reused, {12 - n_kept} run now", r.stdout), r.stdout
    final = record_files(store)
    assert len(final) == 12 and all(final[k] == v for k, v in seen.items())
    xr.testing.assert_identical(timing_free(xr.open_dataset(out)),
                                timing_free(xr.open_dataset(ref_out)))


@pytest.mark.slow  # 3-4 min of twenty real runs: opt-in (-m slow); test_store_resume kills once
def test_twenty_kills_lose_nothing(tmp_path):
    # the uninterrupted reference, which also times the run's phases
    ref_out = tmp_path / "ref" / "faults.nc"
    t0 = time.time()
    r = subprocess.run(_cmd(ref_out), cwd=REPO, env=cli_env(), capture_output=True, text=True,
                       timeout=600)
    assert r.returncode == 0, r.stderr
    startup, cases, tail = _phases(ref_out.parent / "store", t0, time.time())
    per_case = cases / 12
    case_ids = {p.stem for p in Store.at(ref_out.parent / "store").record_files()}

    # Kill, check, restart. A restart that finishes before its moment completes the study: it
    # is checked as the final run of that store, and the next kills go to a new store (the
    # kills land in runs with cases to do, not in runs that only rewrite the archive).
    rng = random.Random(SEED)
    landed = {"case": 0, "packing": 0, "other": 0}
    generation, kills, completed = 0, 0, 0
    seen: dict[str, tuple[int, int, bytes]] = {}
    t_loop = time.monotonic()
    while kills < KILLS:
        out = tmp_path / f"run{generation}" / "faults.nc"
        store = out.parent / "store"
        left = 12 - len(seen)
        # a moment in this run's expected duration (start-up, the cases left, archive),
        # stratified: kill k lands in quarter k mod 4 of it, at a random point there, so the
        # 20 moments cover the whole duration whatever the draws
        quarter = (kills % STRATA + rng.random()) / STRATA
        moment = quarter * (startup + left * per_case + tail)
        proc = subprocess.Popen(_cmd(out), cwd=REPO, env=cli_env(), stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True)
        try:
            deadline = time.monotonic() + moment
            while proc.poll() is None and time.monotonic() < deadline:
                time.sleep(0.005)
            killed = proc.poll() is None
            if killed:
                landed[_where(store, proc.pid, case_ids)] += 1
                os.kill(proc.pid, signal.SIGKILL)
            stdout, err = proc.communicate(timeout=120)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
        if not killed:  # it finished first: the final run of this store
            _finish(out, store, seen, ref_out,
                    subprocess.CompletedProcess(proc.args, proc.returncode, stdout, err))
            generation, completed, seen = generation + 1, completed + 1, {}
            continue
        kills += 1
        assert proc.returncode == -signal.SIGKILL, err
        now = record_files(store) if Store.at(store).exists() else {}
        # every record seen before is still there, the same file (not recomputed)
        assert all(now.get(k) == v for k, v in seen.items())
        st = Store(store, clean=False)
        assert all(st.get(name[:-5]).status == "ok" for name in now)  # every record intact
        _check_archive(out, now)
        seen = now
    loop_time = time.monotonic() - t_loop
    _finish(out, store, seen, ref_out)
    print(f"kills: {kills} ({landed}); stores completed by a run not killed: {completed + 1}; "
          f"reference run phases {startup:.1f} / {cases:.1f} / {tail:.1f} s; "
          f"kill loop {loop_time:.0f} s")
    # the moments reach the computing part of the runs (a case or its packing), not only
    # start-up and archive
    assert landed["case"] + landed["packing"] >= 1
