"""Execution on real dask clusters: LocalCluster with 1 and 2 workers, and an external
``dask scheduler`` + ``dask worker`` (subprocesses on 127.0.0.1) reached with ``--scheduler``."""

from __future__ import annotations

import io
import json
import os
import re
import signal
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest
import xarray as xr
from study_helpers import REPO, TINY, cli_env, repose_cli, timing_free

from workflows.execution import execute
from workflows.study.loader import load_study

pytestmark = pytest.mark.cluster


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The tiny study run in-process without dask (workers=0): the values to match."""
    root = tmp_path_factory.mktemp("reference")
    study = load_study(TINY)
    execute.run_study(study, root / "ref.nc", workers=0, stream=None)
    return xr.open_dataset(root / "ref.nc")


def test_one_and_two_workers_give_the_same_archive(tiny_path, tmp_path, reference):
    study = load_study(tiny_path)
    log = io.StringIO()
    one = execute.run_study(study, tmp_path / "w1" / "a.nc", workers=1, stream=log)
    # the run prints the dask dashboard's link (bokeh is a dependency)
    assert re.search(r"dashboard http://127\.0\.0\.1:\d+/status", log.getvalue()), log.getvalue()
    assert one.dashboard.startswith("http://127.0.0.1:")
    two = execute.run_study(study, tmp_path / "w2" / "a.nc", workers=2, stream=None)
    assert one.n_ok == two.n_ok == 4
    a = xr.open_dataset(tmp_path / "w1" / "a.nc")
    b = xr.open_dataset(tmp_path / "w2" / "a.nc")
    xr.testing.assert_identical(timing_free(a), timing_free(b))
    xr.testing.assert_identical(timing_free(a), timing_free(reference))
    # timing variables exist and are positive; they are all that differs
    assert (a.run_time > 0).all() and (b.run_time > 0).all()


def test_local_cluster_workers_run_one_numba_thread(monkeypatch):
    client, cluster, dash = execute.start_client(2, None)
    try:
        with urllib.request.urlopen(dash, timeout=30) as page:  # the dashboard serves its page
            assert page.status == 200
        env = client.run(lambda: (os.environ.get("NUMBA_NUM_THREADS"),
                                  os.environ.get("OMP_NUM_THREADS")))
        assert len(env) == 2 and set(env.values()) == {("1", "1")}
        # SIGINT is blocked in every thread of every worker: a terminal's Ctrl-C, sent to the
        # whole process group, reaches only the run (``execute._local_cluster``)
        blocked = client.run(_sigint_blocked_in_every_thread)
        assert len(blocked) == 2 and all(blocked.values()), blocked
        info = client.scheduler_info()["workers"]
        assert all(w["nthreads"] == 1 for w in info.values())
        assert all(a.startswith("tcp://127.0.0.1:") for a in info)
    finally:
        client.close()
        cluster.close()


def _sigint_blocked_in_every_thread() -> bool:
    masks = []
    for status in Path("/proc/self/task").glob("*/status"):
        try:
            text = status.read_text()
        except FileNotFoundError:  # a thread that ended meanwhile
            continue
        line = next(ln for ln in text.splitlines() if ln.startswith("SigBlk:"))
        masks.append(int(line.split()[1], 16))
    return bool(masks) and all(m & (1 << (signal.SIGINT - 1)) for m in masks)


def _start(cmd: list[str], log: Path) -> subprocess.Popen:
    with log.open("w") as fh:  # the child keeps its own copy of the descriptor
        return subprocess.Popen(cmd, cwd=REPO, env=cli_env({"NUMBA_NUM_THREADS": "1"}),
                                stdout=fh, stderr=subprocess.STDOUT, start_new_session=True)


def _stop(proc: subprocess.Popen) -> None:
    """Stop a process this test started, and its children (its own session)."""
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=20)


def test_external_scheduler_and_worker(tiny_path, tmp_path, reference):
    sched_file = tmp_path / "scheduler.json"
    dask_cli = [sys.executable, "-m", "distributed.cli.dask_scheduler"]
    scheduler = _start([*dask_cli, "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
                        "--scheduler-file", str(sched_file)], tmp_path / "scheduler.log")
    worker = None
    try:
        deadline = time.monotonic() + 60
        while not sched_file.exists() and time.monotonic() < deadline:
            assert scheduler.poll() is None, (tmp_path / "scheduler.log").read_text()
            time.sleep(0.1)
        address = json.loads(sched_file.read_text())["address"]
        assert address.startswith("tcp://127.0.0.1:")
        worker = _start([sys.executable, "-m", "distributed.cli.dask_worker",
                         "--scheduler-file", str(sched_file), "--host", "127.0.0.1",
                         "--nthreads", "1", "--nworkers", "1", "--no-dashboard"],
                        tmp_path / "worker.log")
        out = tmp_path / "ext.nc"
        r = repose_cli("run", str(tiny_path), "-o", str(out), "--scheduler", address)
        assert r.returncode == 0, r.stderr + (tmp_path / "worker.log").read_text()
        assert f"running on {address}" in r.stderr
        assert "4 cases: 0 reused, 4 run now (4 ok, 0 failed, 0 unstable)" in r.stdout
        ds = xr.open_dataset(out)
        xr.testing.assert_identical(timing_free(ds), timing_free(reference))
    finally:
        if worker is not None:
            _stop(worker)
        _stop(scheduler)
