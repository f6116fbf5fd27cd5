"""Nonsense refused before any work, and physically meaningless runs recorded as unstable,
end to end through ``repose`` (issue 24, items 3-6).

Before: a drop at gravity 100 ran and archived status ok with every grain below the floor;
a study path linked to /dev/zero read until memory was gone; ``--set scene.aspect=3`` under an
aspect axis ran the axis' values without a word.
"""

from __future__ import annotations

import xarray as xr
from study_helpers import BASE, write_study

from workflows.cli import main

DROP = BASE.replace('"lattice"', '"drop"')


def _refused(argv: list[str], capsys) -> list[str]:
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err
    return err.strip().splitlines()


def test_a_run_of_nonsense_prints_every_problem_and_runs_nothing(tmp_path, capsys):
    text = DROP.replace('name = "t"', f'name = "{"n" * 300}"') + (
        '[grid.zip."a/b"]\nk_g = [20.0, 30.0]\ngamma = [2.4, 3.0]\n'
        "[grid.zip.status]\nk_g = [20.0, 30.0]\ngamma = [2.4, 3.0]\n")
    out = tmp_path / "a.nc"
    lines = _refused(["run", str(write_study(tmp_path, text)), "-o", str(out), "--workers", "0",
                      "--set", "grid.seed=[18446744073709551616]"], capsys)
    keys = [line.split(" = ")[0].split(": ", 1)[1] for line in lines[:-1]]
    assert sorted(keys) == ["grid.seed", "grid.zip.a/b", "grid.zip.status", "study.name"], lines
    assert lines[-1] == "4 problem(s); nothing was run"
    assert not out.exists() and not (tmp_path / "store").exists()


def test_a_drop_under_a_large_gravity_is_refused_by_key(tmp_path, capsys):
    out = tmp_path / "a.nc"
    lines = _refused(["run", str(write_study(tmp_path, DROP)), "-o", str(out), "--workers", "0",
                      "--set", "model.gravity=100"], capsys)
    assert lines[0].endswith("model.gravity = 100.0 — allowed: <= 2.99 here: a grain released "
                             "at the free-fall speed g/eta moves at most r_g per step of the "
                             "drop (dt = 0.0401, r_g = 0.4, eta = 0.3)")
    assert not out.exists()


def test_grains_through_the_floor_are_archived_unstable_not_ok(tmp_path, capsys):
    # without plate drag no fall speed is known before the run: the grains accelerate through
    # the floor lining, and the case is unstable with the reason, the study goes on
    out = tmp_path / "a.nc"
    text = DROP.replace("n_elements = 40", "n_elements = 6")
    assert main(["run", str(write_study(tmp_path, text)), "-o", str(out), "--workers", "0",
                 "-q", "--set", "model.gravity=10000", "--set", "model.eta=0"]) == 0
    ds = xr.open_dataset(out)
    assert str(ds.status.values) == "unstable"
    reason = str(ds.status_reason.values)
    assert "escaped" in reason or "too_fast" in reason, reason
    assert "1 unstable" in capsys.readouterr().out


def test_a_study_path_linked_to_dev_zero_is_refused_unread(tmp_path, capsys):
    link = tmp_path / "s.toml"
    link.symlink_to("/dev/zero")
    lines = _refused(["validate", str(link)], capsys)
    assert lines[0] == (f"{link}: (file) = (missing) — allowed: a regular file of at most 1 MiB "
                        "(this one is a character device)")


def test_a_set_the_grid_replaces_is_refused(tmp_path, capsys):
    study = write_study(tmp_path, BASE + "[grid]\naspect = [1, 2]\n")
    lines = _refused(["validate", str(study), "--set", "scene.aspect=3"], capsys)
    assert lines[0].endswith("scene.aspect = 3 — allowed: no value here: grid.aspect varies it "
                             "(set the axis: --set grid.aspect=[…])")
