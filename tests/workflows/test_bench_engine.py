"""`repose bench engine --json`: the interface for tools (issue 2), on the cheapest scene.

Runs the real benchmark path (scene built by this engine, written as a LAMMPS data file, read
back, timed) on the 700-monomer hex pile with one repeat; LAMMPS runs only where installed.
"""

from __future__ import annotations

import json
import shutil

import pytest

from workflows import bench

ARGS = ["engine", "--json", "--scenes", "mono_700_hex", "--reps", "1", "--no-compile",
        "--no-threads"]


def _run(capsys, argv) -> dict:
    assert bench.main(argv) == 0
    return json.loads(capsys.readouterr().out)


def test_without_lammps_prints_our_figures_and_says_why_lammps_is_missing(
        capsys, monkeypatch, tmp_path):
    monkeypatch.setenv("LAMMPS_VENV", str(tmp_path / "none"))
    monkeypatch.setenv("PATH", str(tmp_path))
    res = _run(capsys, ARGS)
    rate = res["element_steps_per_s"]["mono_700_hex"]
    assert 1e5 < rate < 1e10
    assert res["scenes"]["mono_700_hex"]["n_mobile"] == 700
    assert "skipped" in res["lammps"]["message"]
    assert "ratio_vs_lammps" not in res


@pytest.mark.skipif(bench.find_lammps()[0] is None and shutil.which("lmp") is None,
                    reason="LAMMPS not installed (bash ../shared/peers/lammps/run.sh install)")
def test_with_lammps_the_ratio_is_ours_over_theirs(capsys):
    res = _run(capsys, ARGS)
    ours = res["element_steps_per_s"]["mono_700_hex"]
    theirs = res["lammps_element_steps_per_s"]["mono_700_hex"]
    assert res["ratio_vs_lammps"]["mono_700_hex"] == pytest.approx(ours / theirs)


def test_unknown_scene_is_refused_with_the_allowed_keys(capsys):
    assert bench.main(["engine", "--scenes", "mono_42"]) == 2
    assert "allowed: mono_700_settled" in capsys.readouterr().err
