"""Store and resume: atomic per-case files, never rewritten; kill -9 loses no finished case."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import xarray as xr
from study_helpers import REPO, cli_env, timing_free

from workflows.execution import execute
from workflows.execution.records import Record
from workflows.execution.store import Store, write_atomic
from workflows.study.loader import load_study


def file_state(store: Path) -> dict[str, tuple[int, int, bytes]]:
    return {p.name: (p.stat().st_ino, p.stat().st_mtime_ns, p.read_bytes())
            for p in Store.at(store).record_files()}


def test_write_atomic_keeps_existing_unless_replace(tmp_path):
    p = tmp_path / "x.json"
    assert write_atomic(p, b"one", replace=False)
    assert not write_atomic(p, b"two", replace=False)
    assert p.read_bytes() == b"one"
    assert write_atomic(p, b"three", replace=True)
    assert p.read_bytes() == b"three"
    assert [f.name for f in tmp_path.iterdir()] == ["x.json"]  # no temporary left


def test_store_put_never_rewrites_a_finished_case(tmp_path):
    store = Store(tmp_path)
    rec = Record("abc", "case", "ok", values={"theta_s": 30.0})
    assert store.put(rec)
    assert not store.put(Record("abc", "case", "failed", reason="x"))
    assert store.get("abc").status == "ok" and store.get("abc").values == {"theta_s": 30.0}
    assert store.done_ids() == {"abc"}
    with pytest.raises(KeyError):
        store.get("nope")


def test_stray_temporary_files_are_ignored_and_removed(tmp_path):
    store = Store(tmp_path)
    stray = store.cases_dir / ".dead.json.999999999.tmp"
    stray.write_text('{"partial":')
    assert store.done_ids() == set()
    Store(tmp_path)
    assert not stray.exists()


def test_rerun_runs_nothing_and_widened_grid_runs_only_new_cases(tiny_path, tmp_path):
    out = tmp_path / "a.nc"
    s1 = load_study(tiny_path, ["grid.seed=[0]"])
    r1 = execute.run_study(s1, out, workers=0, stream=None)
    assert (r1.n_cases, r1.n_run, r1.n_reused, r1.n_stages_prepared) == (2, 2, 0, 2)
    before = file_state(tmp_path / "store")
    r2 = execute.run_study(s1, out, workers=0, stream=None)
    assert (r2.n_run, r2.n_reused) == (0, 2)
    wide = load_study(tiny_path, ["grid.seed=[0,1]"])
    r3 = execute.run_study(wide, out, workers=0, stream=None)
    assert (r3.n_cases, r3.n_run, r3.n_reused) == (4, 2, 2)
    after = file_state(tmp_path / "store")
    assert len(after) == 4
    assert all(after[k] == v for k, v in before.items())  # same inode, mtime and bytes
    ds = xr.open_dataset(out)
    assert ds.sizes["seed"] == 2 and (ds.status == "ok").all()
    # a protocol axis added later reuses the stored packings
    more = load_study(tiny_path, ["grid.seed=[0,1]", "grid.rate=[0.2,0.3]"])
    r4 = execute.run_study(more, tmp_path / "b.nc", workers=0, stream=None)
    assert (r4.n_run, r4.n_reused, r4.n_stages_prepared, r4.n_stages_reused) == (4, 4, 0, 4)
    assert len(Store.at(tmp_path / "store").packing_files()) == 4


def test_retry_failed_replaces_only_failed_records(tiny_path, tmp_path):
    s = load_study(tiny_path, ["grid.seed=[0]", "grid.aspect=[1]",
                               "grid.n_elements=[40, 100]"])
    execute.run_study(s, tmp_path / "a.nc", workers=0, stream=None)
    ok_before = file_state(tmp_path / "store")
    r = execute.run_study(s, tmp_path / "a.nc", workers=0, stream=None, retry_failed=True)
    assert (r.n_run, r.n_failed, r.n_reused) == (1, 1, 1)
    after = file_state(tmp_path / "store")
    changed = [k for k in after if after[k] != ok_before[k]]
    assert len(changed) == 1
    assert json.loads(after[changed[0]][2])["status"] == "failed"


@pytest.mark.cluster
def test_sigkill_mid_study_then_resume_loses_nothing(tiny_path, tmp_path):
    """kill -9 of the run and its workers; the resumed run completes every case exactly once."""
    overrides = ["--set", "grid.seed=[0,1,2,3,4,5]"]  # 12 cases
    out, store = tmp_path / "killed.nc", tmp_path / "store"
    cmd = [sys.executable, "-m", "workflows.cli", "run", str(tiny_path), "-o", str(out),
           "--workers", "2", *overrides]
    proc = subprocess.Popen(cmd, cwd=REPO, env=cli_env(), stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, start_new_session=True)
    try:
        deadline = time.monotonic() + 240
        while time.monotonic() < deadline and proc.poll() is None:
            if len(Store.at(store).record_files()) >= 3:
                break
            time.sleep(0.02)
        assert proc.poll() is None, "the run finished before it could be killed"
        os.killpg(proc.pid, signal.SIGKILL)  # the run, its scheduler and its workers
    finally:
        if proc.poll() is None:
            proc.wait(timeout=30)
        proc.stderr.close()
    done = file_state(store)
    assert 3 <= len(done) < 12
    for _name, (_i, _t, data) in done.items():
        assert json.loads(data)["status"] == "ok"  # every stored record is complete
    assert not out.exists()  # the archive is written only complete, at the end

    r = subprocess.run(cmd, cwd=REPO, env=cli_env(), capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stderr
    assert f"12 cases: {len(done)} reused, {12 - len(done)} run now" in r.stdout
    final = file_state(store)
    assert len(final) == 12
    assert all(final[k] == v for k, v in done.items())  # finished cases untouched
    ds = xr.open_dataset(out)
    assert (ds.status == "ok").all()
    ids = ds.case_id.values.ravel().tolist()
    assert len(set(ids)) == 12 and {f"{i}.json" for i in ids} == set(final)

    ref_out = tmp_path / "ref" / "ref.nc"
    study = load_study(tiny_path, ["grid.seed=[0,1,2,3,4,5]"])
    execute.run_study(study, ref_out, workers=0, stream=None)
    ref = xr.open_dataset(ref_out)
    xr.testing.assert_identical(timing_free(ds), timing_free(ref))
    assert np.isfinite(ds.p_d).all()
