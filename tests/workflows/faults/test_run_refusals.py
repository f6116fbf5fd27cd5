"""A run refused before it starts: bad worker counts, an unreachable scheduler (issue 14)."""

from __future__ import annotations

import pytest
from study_helpers import TINY, repose_cli

from workflows.execution import execute
from workflows.execution.errors import RunError
from workflows.study.loader import load_study


def test_run_study_refuses_a_negative_worker_count(tmp_path):
    # --workers -1 made a "LocalCluster of 0 workers" and hung
    with pytest.raises(RunError, match=r"workers = -1: allowed: 0 .* or an integer >= 1"):
        execute.run_study(load_study(TINY), tmp_path / "a.nc", workers=-1, stream=None)
    assert not (tmp_path / "a.nc").exists()


def test_cli_refuses_negative_workers_and_zero_for_validate(tmp_path):
    r = repose_cli("run", str(TINY), "--workers", "-1", "-o", str(tmp_path / "a.nc"), timeout=60)
    assert r.returncode == 2 and "--workers: -1: allowed: an integer >= 0" in r.stderr
    r = repose_cli("validate", str(TINY), "--workers", "0", timeout=60)
    assert r.returncode == 2 and "--workers: 0: allowed: an integer >= 1" in r.stderr
    assert not (tmp_path / "a.nc").exists()


def test_an_unreachable_scheduler_is_a_clear_error_and_writes_nothing(tmp_path):
    # port 1 on loopback: nothing listens; was a traceback after 30 s and an archive of
    # nothing but missing cases
    r = repose_cli("run", str(TINY), "--scheduler", "tcp://127.0.0.1:1", "-o",
                   str(tmp_path / "a.nc"), timeout=120)  # a hang fails here
    assert r.returncode == 1, r.stderr
    assert "scheduler tcp://127.0.0.1:1: not reached within 5 s" in r.stderr
    assert "no archive written" in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "a.nc").exists()


@pytest.mark.parametrize(("name", "content"), [
    ("victim.txt", b"my notes\n"), ("other.nc", None), ("plain.nc", "plain")])
def test_an_output_that_is_not_an_archive_of_this_study_is_not_overwritten(
        tmp_path, name, content):
    import numpy as np
    import xarray as xr

    victim = tmp_path / name
    if content is None:  # an archive of another study (another name)
        execute.run_study(load_study(TINY, ["study.name=other", "grid.aspect=[1]",
                                            "grid.seed=1"]),
                          victim, workers=0, stream=None)
    elif content == "plain":
        xr.Dataset({"x": ("a", np.arange(3.0))}).to_netcdf(victim)
    else:
        victim.write_bytes(content)
    before = victim.read_bytes()
    study = load_study(TINY, ["grid.aspect=[1]", "grid.seed=1"])
    with pytest.raises(RunError, match=r"exists and is .*; allowed: .* --force"):
        execute.run_study(study, victim, workers=0, stream=None)
    assert victim.read_bytes() == before  # -o victim.txt was overwritten silently
    summary = execute.run_study(study, victim, workers=0, stream=None, force=True)
    assert summary.n_ok + summary.n_reused == 1  # (the other study computed the same case)
    assert xr.open_dataset(victim).attrs["study_name"] == "tiny"
    # the archive of this study is replaced without --force (a rerun, more seeds)
    assert execute.run_study(study, victim, workers=0, stream=None).n_reused == 1


def test_cli_run_refuses_to_overwrite_a_text_file(tmp_path):
    victim = tmp_path / "victim.txt"
    victim.write_text("my notes\n")
    r = repose_cli("run", str(TINY), "-o", str(victim), "--workers", "0", timeout=120)
    assert r.returncode == 1 and "Traceback" not in r.stderr
    assert f"-o {victim}: exists and is a file that repose did not write, not the archive " \
           "of study 'tiny'" in r.stderr
    assert victim.read_text() == "my notes\n"
