"""`repose bench engine --json`: the interface for tools (issue 2), on the cheapest scene.

Runs the real benchmark path (scene built by this engine, written as a LAMMPS data file, read
back, timed) on the 700-monomer hex pile with one repeat; LAMMPS runs only where installed.
"""

from __future__ import annotations

import json
import math

from workflows.cli import main

ARGS = ["engine", "--json", "--scenes", "mono_700_hex", "--reps", "1", "--no-compile",
        "--no-threads"]


def _run(capsys, argv) -> dict:
    assert main(["bench", *argv]) == 0
    return json.loads(capsys.readouterr().out)


def test_without_lammps_prints_our_figures_and_says_why_lammps_is_missing(
        capsys, monkeypatch, tmp_path):
    monkeypatch.setenv("LAMMPS_VENV", str(tmp_path / "none"))
    monkeypatch.setenv("PATH", str(tmp_path))
    res = _run(capsys, ARGS)
    rate = res["element_steps_per_s"]["mono_700_hex"]
    assert rate > 0 and math.isfinite(rate)
    assert res["scenes"]["mono_700_hex"]["n_mobile"] == 700
    assert "skipped" in res["lammps"]["message"]
    assert "ratio_vs_lammps" not in res


def test_unknown_scene_is_refused_with_the_allowed_keys(capsys):
    assert main(["bench", "engine", "--scenes", "mono_42"]) == 2
    assert "allowed: mono_700_settled" in capsys.readouterr().err


def test_friction_scenes_time_both_codes_with_and_without_history(capsys, monkeypatch):
    """The frictional path (mu = 0.3) beside the frictionless one on the same pile, and LAMMPS
    gran/hooke/history (benchmarks/lammps/in.pile.history) beside gran/hooke where installed."""
    import bench.engine as be

    monkeypatch.setattr(be, "FRICTION_SCENES", ("mono_700_hex",))
    res = _run(capsys, ARGS)
    fr = res["friction"]["mono_700_hex"]
    assert fr["mu"] == 0.3
    assert 0.5 < fr["ours"]["cost_ratio"] < 5.0  # friction costs something, not an order more
    assert "half_friction" in res["modes"]["mono_700_hex"]
    if "lammps_element_steps_per_s" in res:
        assert fr["lammps"]["friction_element_steps_per_s"] > 0
        assert fr["ours_vs_lammps_history"] > 0
