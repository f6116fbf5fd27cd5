"""Command-line options refused in their own words, before any work (issue 24, item 6).

``ordering --alpha 5`` printed p = 0.13 as "confident yes"; ``--alpha nan``/``-1`` and
``convergence --tol nan`` were accepted; ``--ref 1`` and ``--chain a,b`` answered in Python's
words ("not enough values to unpack", "invalid literal for int()"); ``validate --workers 1000``
estimated "<= 0 s"; ``run --archive-only --no-resume`` said "0 already in store" while it
archived every case.
"""

from __future__ import annotations

import io
import re

import pytest
from study_helpers import TINY

from workflows.cli import main
from workflows.execution import execute
from workflows.study.loader import load_study


def refused(argv: list[str], capsys) -> str:
    with pytest.raises(SystemExit) as info:
        main(argv)
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err
    return err.strip().splitlines()[-1]


@pytest.mark.parametrize("command", ["ordering", "robustness"])
@pytest.mark.parametrize("value", ["5", "nan", "-1", "0", "1", "x"])
def test_alpha_is_a_significance_level(command, value, capsys):
    line = refused([command, "a.nc", "--alpha", value], capsys)
    assert line.endswith(f"argument --alpha: {value}: allowed: a significance level in (0, 1) "
                         "(e.g. 0.01)"), line


@pytest.mark.parametrize("value", ["nan", "inf", "0", "-1", "x"])
def test_tol_is_a_positive_tolerance(value, capsys):
    line = refused(["convergence", "a.nc", "--axis", "tilt", "--chain", "0,1", "--tol", value],
                   capsys)
    assert line.endswith(f"argument --tol: {value}: allowed: a finite number > 0 (the largest "
                         "|paired change| in the variable's units)"), line


@pytest.mark.parametrize("value", ["a,b", "0", "0,-1", ""])
def test_chain_is_level_indices(value, capsys):
    line = refused(["convergence", "a.nc", "--axis", "tilt", "--chain", value, "--tol", "1"],
                   capsys)
    assert line.endswith(f"argument --chain: {value!r}: allowed: two or more level indices "
                         ">= 0, comma-separated, coarse to fine (e.g. 0,1,2)"), line


@pytest.mark.parametrize("argv", [["reference", "a.nc"], ["plot", "line", "a.nc", "--x", "aspect",
                                                         "-o", "f.png"]])
@pytest.mark.parametrize("value", ["1", "1=x", "=3"])
def test_ref_is_level_equals_value(argv, value, capsys):
    line = refused([*argv, "--ref", value], capsys)
    assert line.endswith(f"argument --ref: {value!r}: allowed: LEVEL=VALUE with a number VALUE "
                         "(e.g. 2=40)"), line


def test_validate_estimates_no_zero_time_for_many_workers(capsys):
    assert main(["validate", str(TINY), "--workers", "1000"]) == 0
    out = capsys.readouterr().out
    bound = re.search(r"<= (\S+) (s|min|h) on 1000 workers", out)
    assert bound is not None, out
    assert float(bound.group(1)) > 0, out  # was "<= 0 s": the bound divided one case by 1000


def test_archive_only_without_resume_counts_what_the_store_holds(tmp_path):
    study = load_study(TINY, ["grid.aspect=[1]"])
    execute.run_study(study, tmp_path / "a.nc", workers=0, stream=None)
    log = io.StringIO()
    summary = execute.run_study(study, tmp_path / "a.nc", workers=0, stream=log, resume=False,
                                archive_only=True)
    assert "2 cases, 2 already in" in log.getvalue() and ", 0 to run" in log.getvalue()
    assert (summary.n_reused, summary.n_run) == (2, 0)
