"""Analysis commands on files that are not archives, on partial archives, into closed pipes
(issue 14): one line and no traceback; the missing cases are said; no verdict without data."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
import xarray as xr
from study_helpers import TINY, cli_env

from workflows.cli import main

COMMANDS = {  # name: (words before the archive, words after it)
    "query": (["query"], []),
    "plot": (["plot", "line"], ["--x", "aspect", "-o", "f.png"]),
    "series": (["plot", "series"], ["-o", "f.png"]),
    "packing": (["plot", "packing"], ["-o", "f.png"]),
    "ordering": (["ordering"], []),
    "robustness": (["robustness"], []),
    "reference": (["reference"], []),
    "convergence": (["convergence"], ["--axis", "aspect", "--chain", "0,1", "--tol", "1"]),
}


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """A partial archive (aspect 2 never run: 2 of 4 cases missing), a text file, a truncated
    archive and a netCDF file without the repose markers."""
    root = tmp_path_factory.mktemp("hostile")
    part = root / "part.nc"
    store = root / "store"
    assert main(["run", str(TINY), "-o", str(root / "one.nc"), "--store", str(store),
                 "--workers", "0", "--set", "grid.aspect=[1]", "-q"]) == 0
    assert main(["run", str(TINY), "-o", str(part), "--store", str(store), "--archive-only",
                 "-q"]) == 0
    (root / "text.nc").write_text("not netCDF\n")
    (root / "trunc.nc").write_bytes(part.read_bytes()[:2000])
    xr.Dataset({"x": ("a", np.arange(3.0))}).to_netcdf(root / "plain.nc")
    return root


@pytest.mark.parametrize("bad", ["text.nc", "trunc.nc", "plain.nc"])
@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_a_file_that_is_not_an_archive_is_refused_in_one_line(files, bad, command, capsys,
                                                              monkeypatch):
    monkeypatch.chdir(files)
    before, after = COMMANDS[command]
    assert main([*before, str(files / bad), *after]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"{bad}: not a repose archive" in err[0]


def test_query_of_a_partial_archive_says_how_many_cases_are_missing(files, capsys):
    assert main(["query", str(files / "part.nc")]) == 0
    err = capsys.readouterr().err
    assert "partial archive: 2 of 4 cases missing" in err


def test_a_plot_of_a_partial_archive_says_it_in_the_figure(files, capsys, monkeypatch):
    import matplotlib.figure

    texts: list[str] = []
    real = matplotlib.figure.Figure.text

    def spy(self, x, y, s, *a, **k):
        texts.append(s)
        return real(self, x, y, s, *a, **k)

    monkeypatch.setattr(matplotlib.figure.Figure, "text", spy)
    assert main(["plot", "line", str(files / "part.nc"), "--x", "aspect", "-o",
                 str(files / "p.png")]) == 0
    assert "2 of 4 cases missing" in capsys.readouterr().err
    assert any("2 of 4 cases missing" in t for t in texts)


def test_ordering_on_one_level_with_data_is_refused(files, capsys):
    # theta_s is NaN in every tiny case (no avalanche on a lattice): p_d is finite when ok
    assert main(["ordering", str(files / "part.nc"), "--var", "p_d"]) == 2
    err = capsys.readouterr().err
    assert "aspect has 1 level(s) with at least two p_d values (1)" in err  # found or held
    assert "nan" not in err


def test_robustness_gives_no_verdict_on_an_axis_with_one_level_of_data(files, capsys):
    assert main(["robustness", str(files / "part.nc"), "--var", "p_d"]) == 0
    row = next(ln for ln in capsys.readouterr().out.splitlines()
               if ln.strip().startswith("aspect"))
    assert row.endswith("no verdict (1 of 2 levels with data)")  # was "not sensitive"


def test_reference_says_no_data_for_an_empty_cell(files, capsys):
    assert main(["reference", str(files / "part.nc"), "--var", "p_d"]) == 0
    rows = [ln for ln in capsys.readouterr().out.splitlines() if ln.startswith("all")]
    by_level = {ln.split()[1]: ln for ln in rows}
    assert "no data" in by_level["2"] and "not judged" in by_level["2"]
    assert "nan" not in by_level["2"]


def test_output_into_a_closed_pipe_ends_quietly(files):
    p = subprocess.Popen([sys.executable, "-m", "workflows.cli", "query", str(files / "part.nc")],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=cli_env())
    assert p.stdout is not None and p.stderr is not None
    p.stdout.close()  # the reader is gone before anything is written (like `| head -0`)
    err = p.stderr.read().decode()
    assert p.wait(timeout=120) == 141
    assert "Traceback" not in err and "BrokenPipe" not in err
