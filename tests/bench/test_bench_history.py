"""`repose bench history`: static friction against LAMMPS pair gran/hooke/history (issue 19).

The cross-check runs where Debian's ``lmp`` is on PATH (.ci/run installs it) and skips with a
message elsewhere. Thresholds: with the exact mapping and the matched start the trajectories
differ by <= 1e-5 of the motion at dt = 0.01 (benchmarks/history.md); a 1 % error in any
mapped coefficient (Kt, gamma_n, gamma_t, xmu) moves them by >= 2e-4 (measured there), so the
bound 1e-4 separates the two by a decade each way. Orders: the rolling pair differs at first
order (LAMMPS projects its slip vector on the turning tangent), the dimer at second order (the
Richardson quaternion update dominates), so its error must shrink at least as fast as dt.
"""

from __future__ import annotations

import json
import math
import shutil

import pytest

from bench.history import SCENES, cross_check, lammps_mapping
from workflows.cli import main

LMP = shutil.which("lmp")
needs_lammps = pytest.mark.skipif(
    LMP is None, reason="LAMMPS not installed (no lmp on PATH; Debian: apt-get install lammps)")
AGREE = 1e-4  # of the motion: 10x above the agreement measured, 2x below a 1 % mapping error


@needs_lammps
@pytest.mark.parametrize(("scene", "order"), [("pair", (0.7, 1.3)), ("dimer", (0.7, 3.0))])
def test_friction_trajectories_agree_with_lammps_gran_hooke_history(scene, order):
    assert LMP is not None
    res = cross_check(SCENES[scene], (0.01, 0.005), LMP, starts=("matched",), log=lambda m: None)
    rec = res["starts"]["matched"]
    for run in rec["runs"]:
        assert run["slide_steps"] > 0 and run["stick_steps"] > 0  # both phases tested
        for key, diff in run["rel_diff"].items():
            assert diff < AGREE, (scene, run["dt"], key, diff)
    lo, hi = order
    for key, p in rec["orders"][0].items():
        assert lo <= p <= hi, (scene, key, p)


def test_the_mapping_is_term_for_term():
    pair = lammps_mapping(SCENES["pair"])  # reduced damping mass: the pair's m/2 = meff
    assert (pair["gn"], pair["gt"], pair["xmu"]) == (2.4, 1.2, 0.3)
    assert math.isclose(pair["kt"], 20.0 * 2.0 / 7.0) and pair["kn"] == 20.0
    dimer = lammps_mapping(SCENES["dimer"])  # element mass 1 against the frozen floor; meff 2
    assert (dimer["gn"], dimer["gt"], dimer["grav"], dimer["drag"]) == (1.2, 0.6, 0.1, 0.3)


def test_the_mapping_refuses_what_lammps_cannot_match():
    from dataclasses import replace

    with pytest.raises(ValueError, match=r"gamma_s = 1\.2; allowed: 0"):
        lammps_mapping(replace(SCENES["pair"], contact={"mu": 0.3}))
    two_dimers = replace(SCENES["dimer"], coms=((3.0, 1.3), (5.0, 1.3)), angles=(0.0, 0.0),
                         com_vel=((0.0, 0.0),) * 2, omega=(0.0, 0.0),
                         contact={"gamma_s": 0.0, "mu": 0.3})  # element damping mass
    with pytest.raises(ValueError, match=r"ratios .* differ"):
        lammps_mapping(two_dimers)


def test_without_lammps_the_command_says_how_to_get_it(capsys, monkeypatch, tmp_path):
    monkeypatch.setenv("LAMMPS_VENV", str(tmp_path / "none"))
    monkeypatch.setenv("PATH", str(tmp_path))
    assert main(["bench", "history", "--scenes", "pair", "--levels", "2"]) == 1
    assert "apt-get install lammps" in capsys.readouterr().err


@pytest.mark.parametrize("argv", [["--scenes", "trimer"], ["--levels", "1"], ["--dt", "-1"]])
def test_bad_options_are_refused_with_the_allowed_values(capsys, argv):
    assert main(["bench", "history", *argv]) == 2
    assert "allowed:" in capsys.readouterr().err


@needs_lammps
def test_the_command_prints_json(capsys):
    assert main(["bench", "history", "--json", "--scenes", "spin", "--levels", "2"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert set(res["scenes"]["spin"]["starts"]) == {"matched", "same"}
