"""Store and output paths that cannot work are refused in one line before any case is computed,
and streams that cannot be written are said in one line (issue 24, items 4 and 6): several
computed every case and then failed at archive time with "free space and run the same command
again", or ended in a traceback. Read-only folders are real (a read-only bind mount: chmod does
not stop root)."""

from __future__ import annotations

import shutil
import subprocess
import sys

import pytest
from fault_helpers import read_only
from study_helpers import REPO, TINY, cli_env, repose_cli

from workflows.cli.main import main
from workflows.execution import execute
from workflows.study.loader import load_study

pytestmark = pytest.mark.faults


def _one_line(capsys, code: int, argv: list[str]) -> str:
    assert main(argv) == code, argv
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    return err[0]


def _nothing_computed(store) -> bool:
    return not list(store.glob("cases/*.json"))


def test_store_and_archive_paths_that_collide_are_refused_before_work(tmp_path, capsys):
    run = ["run", str(TINY), "--workers", "0", "-q"]
    same = tmp_path / "same"
    line = _one_line(capsys, 1, [*run, "-o", str(same), "--store", str(same)])
    assert line == (f"repose run: --store {same}: is the archive's path (-o {same}); allowed: "
                    "a store folder apart from the archive file")
    assert not same.exists()
    store = tmp_path / "store"
    line = _one_line(capsys, 1, [*run, "-o", str(store / "a.nc"), "--store", str(store)])
    assert f"-o {store / 'a.nc'}: is inside the store {store}" in line
    line = _one_line(capsys, 1, [*run, "-o", str(tmp_path / "b.nc"), "--store",
                                 str(tmp_path / "b.nc" / "store")])
    assert f"--store {tmp_path / 'b.nc' / 'store'}: is inside the archive's path" in line
    plain = tmp_path / "plain"
    plain.write_text("not a store\n")
    line = _one_line(capsys, 1, [*run, "-o", str(tmp_path / "c.nc"), "--store", str(plain)])
    assert line == (f"repose run: --store {plain}: is a file, not a store folder; allowed: a "
                    "folder (made if missing)")
    assert plain.read_text() == "not a store\n"
    assert _nothing_computed(store) and not (tmp_path / "c.nc").exists()


def test_an_archive_in_a_read_only_folder_is_refused_before_work(tmp_path, capsys):
    with read_only(tmp_path / "ro") as ro:
        line = _one_line(capsys, 1, ["run", str(TINY), "--workers", "0", "-q", "-o",
                                     str(ro / "a.nc"), "--store", str(tmp_path / "store")])
        assert line == (f"repose run: -o {ro / 'a.nc'}: cannot write in {ro}: Read-only file "
                        "system; allowed: a path in a writable folder")
    assert _nothing_computed(tmp_path / "store")  # was: every case computed, then no archive


@pytest.mark.parametrize("workers", ["0", "1"])
def test_a_read_only_store_with_cases_to_run_is_refused_before_work(tmp_path, capsys,
                                                                     workers):
    store = tmp_path / "store"
    execute.run_study(load_study(TINY, ["grid.aspect=[1]"]), tmp_path / "one.nc",
                      workers=0, stream=None)
    n = len(list(store.glob("cases/*.json")))
    with read_only(store):
        line = _one_line(capsys, 1, ["run", str(TINY), "--workers", workers, "-q", "-o",
                                     str(tmp_path / "a.nc")])
        assert line.startswith(f"repose run: the store {store} (the default: beside -o): "
                               f"cannot write in {store / 'cases'}: Read-only file system")
        assert "allowed: a writable store, or --archive-only" in line
        assert not (tmp_path / "a.nc").exists()
        # reading a read-only store is fine: the archive of what it holds
        assert main(["run", str(TINY), "-q", "-o", str(tmp_path / "a.nc"),
                     "--archive-only"]) == 0
    assert len(list(store.glob("cases/*.json"))) == n


def test_a_read_only_working_directory_is_said_in_one_line(tmp_path):
    """`run` with its default -o (runs/<name>.nc) and `report` with its default report.html,
    in a folder nothing can be written to: tracebacks before."""
    out = tmp_path / "a.nc"
    execute.run_study(load_study(TINY), out, workers=0, stream=None)
    with read_only(tmp_path / "cwd") as cwd:
        r = repose_cli("run", str(TINY), "--workers", "0", "-q", cwd=cwd, timeout=300)
        assert r.returncode == 1 and "Traceback" not in r.stderr, r.stderr
        assert r.stderr.strip() == ("repose run: the default -o runs/tiny.nc: cannot make its "
                                    "folder runs: Read-only file system; allowed: a path in a "
                                    "writable folder"), r.stderr
        r = repose_cli("report", str(out), cwd=cwd, timeout=300)
        assert r.returncode == 1 and "Traceback" not in r.stderr, r.stderr
        assert r.stderr.strip() == ("repose report: -o report.html: cannot write in .: "
                                    "Read-only file system; allowed: a path in a writable "
                                    "folder"), r.stderr


def test_info_and_query_with_stdout_closed_or_full(tmp_path):
    out = tmp_path / "a.nc"
    execute.run_study(load_study(TINY), out, workers=0, stream=None)
    for command in ("info", "query"):
        closed = subprocess.run(  # repose info A.nc >&-
            [sys.executable, "-m", "workflows.cli", command, str(out)], cwd=REPO, env=cli_env(),
            stdout=None, stderr=subprocess.PIPE, text=True, timeout=120,
            preexec_fn=lambda: __import__("os").close(1))
        assert closed.returncode == 1 and "Traceback" not in closed.stderr, closed.stderr
        assert closed.stderr.strip() == (f"repose {command}: standard output is closed, so "
                                         "nothing could be written; allowed: an open standard "
                                         "output (a terminal, a pipe, > FILE)")
        if shutil.os.path.exists("/dev/full"):
            with open("/dev/full", "w") as full:
                r = subprocess.run([sys.executable, "-m", "workflows.cli", command, str(out)],
                                   cwd=REPO, env=cli_env(), stdout=full, stderr=subprocess.PIPE,
                                   text=True, timeout=120)
            assert r.returncode == 1 and "Traceback" not in r.stderr, r.stderr
            assert r.stderr.strip() == (f"repose {command}: cannot write standard output: No "
                                        "space left on device")


def test_validate_finds_the_path_problems_a_run_would_refuse(tmp_path, capsys):
    same = tmp_path / "same"
    assert main(["validate", str(TINY), "-o", str(same), "--store", str(same)]) == 1
    err = capsys.readouterr().err
    assert f"repose validate: --store {same}: is the archive's path" in err
    assert not same.exists()  # validate makes nothing
    store = tmp_path / "store"
    execute.run_study(load_study(TINY, ["grid.aspect=[1]"]), tmp_path / "one.nc", workers=0,
                      stream=None)
    with read_only(store):
        assert main(["validate", str(TINY), "-o", str(tmp_path / "a.nc")]) == 1
        err = capsys.readouterr().err
        assert f"cannot write in {store / 'cases'}: Read-only file system" in err
        assert main(["validate", str(TINY), "-o", str(tmp_path / "a.nc"), "--set",
                     "grid.aspect=[1]"]) == 0  # nothing left to run: reading is enough
    with read_only(tmp_path / "ro") as ro:
        assert main(["validate", str(TINY), "-o", str(ro / "sub" / "a.nc"), "--store",
                     str(tmp_path / "s2")]) == 1
        assert f"-o {ro / 'sub' / 'a.nc'}: cannot write in {ro}" in capsys.readouterr().err
