"""The ``repose`` command end to end: run, query, plot, robustness; exit codes; light import."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
import xarray as xr
from study_helpers import REPO, cli_env

from workflows.cli import main


@pytest.fixture(scope="module")
def run_archive(tmp_path_factory):
    """The tiny study with a second axis (tilt rate: cases share their packings)."""
    root = tmp_path_factory.mktemp("cli")
    out = root / "tiny.nc"
    rc = main(["run", str(REPO / "tests/workflows/data/tiny.toml"), "-o", str(out),
               "--workers", "0", "--set", "grid.rate=[0.2, 0.3]", "-q"])
    assert rc == 0
    return out


def test_run_reports_shared_stages(run_archive, capsys):
    ds = xr.open_dataset(run_archive)
    assert dict(ds.status.sizes) == {"aspect": 2, "seed": 2, "rate": 2}
    assert (ds.status == "ok").all()
    assert ds.attrs["study_overrides"] == "grid.rate=[0.2, 0.3]"
    rc = main(["run", str(REPO / "tests/workflows/data/tiny.toml"), "-o", str(run_archive),
               "--workers", "0", "--set", "grid.rate=[0.2, 0.3]", "-q"])
    out = capsys.readouterr().out
    assert rc == 0
    assert "8 cases: 8 reused, 0 run now" in out


def test_query_table_csv_json(run_archive, capsys):
    assert main(["query", str(run_archive), "--mean-over", "seed", "--where", "rate=0.2",
                 "theta_s"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].split() == ["aspect", "rate", "theta_s_mean", "theta_s_std",
                                "theta_s_count"]
    assert len(lines) == 4
    assert main(["query", str(run_archive), "--format", "csv", "--where", "aspect=1",
                 "--where", "rate=0.2,0.3", "theta_s", "status"]) == 0
    csv = capsys.readouterr().out.splitlines()
    assert csv[0] == "seed,rate,aspect,theta_s,status" and len(csv) == 5
    assert main(["query", str(run_archive), "--format", "json", "--mean-over", "seed",
                 "--mean-over", "rate"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert [r["aspect"] for r in rows] == [1, 2]
    assert all(r["p_d_count"] == 4 for r in rows)


def test_query_errors_exit_2(run_archive, capsys):
    assert main(["query", str(run_archive), "--where", "k_g=20"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("repose query: --where k_g: not an axis of this archive; allowed: ")
    assert main(["query", str(run_archive), "nosuchvar"]) == 2
    assert "variable 'nosuchvar' is not in the archive" in capsys.readouterr().err


def test_plot_phase_and_line(run_archive, tmp_path, capsys):
    png = tmp_path / "phase.png"
    assert main(["plot", "phase", str(run_archive), "--x", "aspect", "--y", "rate",
                 "-o", str(png)]) == 0
    assert png.read_bytes()[:4] == b"\x89PNG"
    pdf = tmp_path / "line.pdf"
    assert main(["plot", "line", str(run_archive), "--x", "aspect", "--hue", "rate",
                 "--var", "p_d", "-o", str(pdf)]) == 0
    assert pdf.read_bytes()[:4] == b"%PDF"
    avg = tmp_path / "avg.png"
    assert main(["plot", "line", str(run_archive), "--x", "aspect", "--mean-over", "rate",
                 "-o", str(avg)]) == 0
    assert avg.exists()
    assert main(["plot", "line", str(run_archive), "--x", "aspect", "-o",
                 str(tmp_path / "x.png")]) == 2
    assert "axes rate are neither drawn nor averaged" in capsys.readouterr().err


def test_robustness_table_and_json(run_archive, capsys):
    assert main(["robustness", str(run_archive)]) == 0
    out = capsys.readouterr().out
    assert out.startswith("theta_s [degree]:") and "\np_d [1]:" in out
    assert "rule: sensitive if" in out
    assert main(["robustness", str(run_archive), "--var", "p_d", "--format", "json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert [e["axis"] for e in rep[0]["effects"]] == ["aspect", "rate"]
    # the packing does not depend on the tilt rate: p_d is exactly flat along it
    rate = rep[0]["effects"][1]
    assert rate["range"] == 0.0 and rate["verdict"] == "not sensitive"


def test_run_with_a_bad_override_runs_nothing(tmp_path, capsys):
    out = tmp_path / "x.nc"
    assert main(["run", str(REPO / "tests/workflows/data/tiny.toml"), "-o", str(out),
                 "--set", "model.dt=1.0"]) == 2
    err = capsys.readouterr().err
    assert "model.dt = 1.0 — allowed: dt < 0.089" in err
    assert not out.exists() and not (tmp_path / "store").exists()


def test_package_import_is_light():
    code = ("import sys, workflows, workflows.study.loader, workflows.study.grid, workflows.cli\n"
            "heavy = [m for m in ('dask', 'distributed', 'matplotlib', 'xarray') "
            "if m in sys.modules]\nprint(heavy)\n")
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, env=cli_env(),
                         capture_output=True, text=True, check=True).stdout.strip()
    assert out == "[]"


def test_help_and_a_typo_import_no_stage():
    """``repose --help``, ``repose bench --help`` and a mistyped command import neither numpy
    nor a stage that needs it (nor a benchmark): they answer at once."""
    code = ("import sys\nfrom workflows.cli import main\n"
            "for argv in (['--help'], ['bench', '--help'], ['plot', 'packing', '--help'], "
            "['runn']):\n"
            "    try:\n        main(argv)\n    except SystemExit:\n        pass\n"
            "heavy = [m for m in ('numpy', 'numba', 'xarray', 'dask', 'matplotlib', "
            "'bench.engine', 'workflows.archive.query') if m in sys.modules]\n"
            "print(heavy, file=sys.stderr)\n")
    r = subprocess.run([sys.executable, "-c", code], cwd=REPO, env=cli_env(),
                       capture_output=True, text=True, check=True)
    assert r.stderr.strip().splitlines()[-1] == "[]"


def test_summary_plot_of_a_tilt_archive(tmp_path):
    """`repose run` draws Θs against the grid next to the archive (the README's main job)."""
    import numpy as np
    import xarray as xr

    from workflows.cli.study import _summary_plot

    dims = ("aspect", "preparation", "seed")
    ds = xr.Dataset(
        {"theta_s": (dims, np.arange(12.0).reshape(3, 2, 2), {"units": "degree"}),
         "status": (dims, np.full((3, 2, 2), "ok", dtype=object))},  # the archive markers
        coords={"aspect": [1, 2, 3], "preparation": ["lattice", "drop"], "seed": [0, 1]},
        attrs={"dimensions_varied": " ".join(dims)},
    )
    path = tmp_path / "study.nc"
    ds.to_netcdf(path)
    out = _summary_plot(path)
    assert out == path.with_suffix(".png") and out.stat().st_size > 1000
    three = ds.expand_dims(k_g=[10.0, 20.0])
    three.to_netcdf(tmp_path / "three.nc")
    assert _summary_plot(tmp_path / "three.nc") is None  # three axes: no single picture


def test_plot_packing_reports_the_archived_p_d_at_the_case_radius(tmp_path, capsys):
    """A packing made at r_g = 0.2 is analysed at 0.2 (the radius it carries), not at the
    default 0.4: ``repose plot packing`` reports the P_d the run archived."""
    from study_helpers import BASE, TILT_SETTINGS, write_study

    text = BASE.replace('"tilt"', '"prepare"').replace("[protocol]\n" + TILT_SETTINGS, "")
    study = write_study(tmp_path, text + "[model]\nradius = 0.2\n[outputs]\nstructure = true\n")
    out = tmp_path / "r02.nc"
    assert main(["run", str(study), "-o", str(out), "--workers", "0", "-q"]) == 0
    ds = xr.open_dataset(out)
    archived = float(ds.p_d)
    from workflows.api import case_packing

    case = case_packing(out)
    assert case.radius == case.packing.radius == 0.2
    assert case.structure.p_d == archived
    capsys.readouterr()
    assert main(["plot", "packing", str(out), "-o", str(tmp_path / "f.png")]) == 0
    line = capsys.readouterr().out.splitlines()[-1]
    assert line.startswith(f"P_d = {100 * archived:.1f} % ") and line.endswith("r_g = 0.2")
