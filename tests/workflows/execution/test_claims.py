"""Many runs on one store: every case computed once; a killed run's lock blocks nothing."""

from __future__ import annotations

import json
import re
import signal
import subprocess
import sys
from pathlib import Path

import pytest
import xarray as xr
from filelock import FileLock, Timeout
from study_helpers import REPO, cli_env

from workflows.execution import execute
from workflows.execution.claims import lock_path
from workflows.execution.store import Store
from workflows.study.loader import load_study

SEEDS = ["--set", "grid.seed=[0,1,2]"]  # 6 cases of the tiny study


def _run_counts(stdout: str) -> tuple[int, int, int]:
    """(cases, reused, run now) of a run's summary line."""
    m = re.search(r"(\d+) cases: (\d+) reused, (\d+) run now", stdout)
    assert m, stdout
    return int(m[1]), int(m[2]), int(m[3])


def test_two_runs_at_once_on_one_store_compute_every_case_once(tiny_path, tmp_path):
    store = tmp_path / "store"
    procs = []
    for name in ("a", "b"):
        cmd = [sys.executable, "-m", "workflows.cli", "run", str(tiny_path), "-o",
               str(tmp_path / f"{name}.nc"), "--store", str(store), "--workers", "0", *SEEDS]
        procs.append(subprocess.Popen(cmd, cwd=REPO, env=cli_env(), stdout=subprocess.PIPE,
                                      stderr=subprocess.PIPE, text=True))
    outs = []
    for p in procs:
        out, err = p.communicate(timeout=240)
        assert p.returncode == 0, err
        outs.append(out)
    counts = [_run_counts(o) for o in outs]
    assert all(n == 6 and reused + run == 6 for n, reused, run in counts), counts
    # each case computed by exactly one of the two runs (without claims both would compute
    # the cases they both saw missing at their start)
    assert sum(run for _n, _r, run in counts) == 6, counts
    prepared = [int(re.search(r"(\d+) packings prepared", o)[1]) for o in outs]
    assert sum(prepared) == 6, prepared  # one packing per seed and aspect, each made once
    records = [json.loads(f.read_text()) for f in Store.at(store).record_files()]
    assert len(records) == 6 and all(r["status"] == "ok" for r in records)
    pids = {p.pid for p in procs}
    assert {r["pid"] for r in records} <= pids  # computed by the runs themselves (workers=0)
    by_pid = {pid: sum(r["pid"] == pid for r in records) for pid in pids}
    assert sorted(by_pid.values()) == sorted(run for _n, _r, run in counts)
    a, b = (xr.open_dataset(tmp_path / f"{n}.nc") for n in ("a", "b"))
    assert (a.status == "ok").all() and (b.status == "ok").all()
    assert (a.case_id.values == b.case_id.values).all()
    xr.testing.assert_identical(a.p_d, b.p_d)  # both archives read the same records


def test_lock_of_a_killed_run_is_released(tiny_path, tmp_path):
    study = load_study(tiny_path, [])
    store = tmp_path / "store"
    store.mkdir()  # lock_path makes the locks folder in an existing store only
    held = [lock_path(store, study.cases[0].case_id), lock_path(store, study.cases[0].stage_id)]
    holder = subprocess.Popen(
        [sys.executable, "-c",
         "import sys, time; from filelock import FileLock\n"
         "locks = [FileLock(p) for p in sys.argv[1:]]\n"
         "[lk.acquire() for lk in locks]\n"
         "print('held', flush=True); time.sleep(600)", *map(str, held)],
        stdout=subprocess.PIPE, text=True)
    assert holder.stdout is not None
    try:
        assert holder.stdout.readline().strip() == "held"
        with pytest.raises(Timeout):  # the lock is real while its holder lives
            FileLock(held[0], timeout=0.2).acquire()
    finally:
        holder.send_signal(signal.SIGKILL)
        holder.wait(timeout=30)
        holder.stdout.close()
    assert all(Path(p).exists() for p in held)  # the killed run's lock files are left behind
    summary = execute.run_study(study, tmp_path / "a.nc", store_root=store, workers=0,
                                stream=None)
    n_stages = len({c.stage_id for c in study.cases})
    assert summary.n_run == 4 and summary.n_ok == 4 and summary.n_stages_prepared == n_stages


def test_a_store_moved_while_its_lock_is_taken_is_not_made_again(tmp_path, monkeypatch):
    """The window between the check and filelock's own mkdir(parents=True): the folders it
    makes at the old place are removed, the user's are kept, and the claim is StoreGone."""
    from filelock import FileLock as RealLock

    from workflows.execution import claims
    from workflows.execution.errors import StoreGone

    folder, moved = tmp_path / "study", tmp_path / "moved"
    store = folder / "store"
    for d in (Store.at(store).cases_dir, Store.at(store).locks_dir):
        d.mkdir(parents=True)
    (tmp_path / "keep").mkdir()  # a folder of the user's beside it

    class MovingLock(RealLock):
        def acquire(self, *args, **kwargs):  # type: ignore[no-untyped-def]
            folder.rename(moved)  # the user moves the study right then
            return super().acquire(*args, **kwargs)

    monkeypatch.setattr(claims, "claim", lambda root, key: MovingLock(
        claims.lock_path(root, key), timeout=-1))
    with pytest.raises(StoreGone), claims.claimed(store, "abc"):
        pass
    assert not folder.exists()  # the lock made study/store/locks again; all of it removed
    assert Store.at(moved / "store").exists() and (tmp_path / "keep").is_dir()
