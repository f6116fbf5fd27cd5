"""The study folder (archive and store) moved, or the store deleted, while ``repose run``
computes: the run stops in one line with a non-zero exit, writes no archive that would lack the
cases the store held, makes no new store at the old place, and the study resumes from the moved
store (issue 24: it ended "exit 0, 12 ok" over an archive with 3 missing)."""

from __future__ import annotations

import shutil
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import pytest
from fault_helpers import FAULTS
from study_helpers import REPO, cli_env

from workflows.archive.dataset import open_archive
from workflows.execution import execute
from workflows.execution.store import Store
from workflows.study.loader import load_study

pytestmark = pytest.mark.faults


def _run_and(out: Path, workers: str, fault: Callable[[], object]) -> tuple[int, str, str]:
    """Start ``repose run``, do ``fault`` once its first case is recorded, wait for its end:
    (exit code, stdout, stderr)."""
    proc = _run_until_first_record(out, workers)
    try:
        fault()
        stdout, err = proc.communicate(timeout=300)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert "Traceback" not in err, err
    return proc.returncode, stdout, err


def _run_until_first_record(out: Path, workers: str) -> subprocess.Popen:
    proc = subprocess.Popen(
        [sys.executable, "-m", "workflows.cli", "run", str(FAULTS), "-o", str(out),
         "--workers", workers, "-q"], cwd=REPO, env=cli_env(), stdout=subprocess.PIPE,
        stderr=subprocess.PIPE, text=True)
    store = Store.at(out.parent / "store")
    deadline = time.monotonic() + 300
    while proc.poll() is None and time.monotonic() < deadline:
        if store.record_files():
            return proc
        time.sleep(0.01)
    proc.kill()
    out_, err = proc.communicate()
    pytest.fail(f"no record before the run ended: {out_} {err}")


@pytest.mark.parametrize("workers", ["0", "1"])
def test_a_study_folder_moved_mid_run_stops_it(tmp_path, workers):
    folder, moved = tmp_path / "study", tmp_path / "moved"
    out = folder / "f.nc"
    code, stdout, err = _run_and(out, workers, lambda: folder.rename(moved))
    assert code == 1, (stdout, err)
    lines = [ln for ln in err.splitlines() if ln.startswith("repose run:")]
    assert len(lines) == 1, err
    assert f"repose run: stopped: store {folder / 'store'}: the store's folder is gone" in lines[0]
    assert "no archive written" in lines[0]
    assert "12 ok" not in stdout
    assert not folder.exists()  # no new store (nor archive) made at the old place
    n = len(Store.at(moved / "store").record_files())
    assert 1 <= n < 12
    if workers != "0":
        return  # the resume below is the same whatever computed the first cases
    # the moved store resumes: what the run finished is there, the rest is computed
    again = execute.run_study(load_study(FAULTS), moved / "f.nc", workers=0, stream=None)
    assert (again.n_reused, again.n_run, again.n_ok) == (n, 12 - n, 12 - n)
    assert int((open_archive(moved / "f.nc").status == "ok").sum()) == 12


def test_a_store_deleted_mid_run_stops_it_without_an_archive(tmp_path):
    out = tmp_path / "f.nc"
    code, stdout, err = _run_and(out, "0", lambda: shutil.rmtree(tmp_path / "store"))
    assert code == 1, (stdout, err)
    assert "the store's folder is gone" in err and "no archive written" in err, err
    assert not out.exists()  # an archive of what is left would miss the deleted cases
    assert not Store.at(tmp_path / "store").exists()
