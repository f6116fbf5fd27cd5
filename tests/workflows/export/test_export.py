"""repose export: extended XYZ that ASE reads back to the state's exact values, for the prepared
pile, the tilted pile on both sides of theta_s and the collapse windows; LAMMPS dumps."""

from __future__ import annotations

import numpy as np
import pytest
from study_helpers import COLLAPSE, TINY, write_study

import engine
from workflows.archive.query import QueryError
from workflows.cli.main import main
from workflows.execution import execute
from workflows.export.frames import case_frames, locate
from workflows.study.loader import load_study

ase_io = pytest.importorskip("ase.io")



@pytest.fixture(scope="module")
def tilt_archive(tmp_path_factory):
    root = tmp_path_factory.mktemp("export")
    execute.run_study(load_study(TINY), root / "tiny.nc", workers=0, stream=None)
    return root / "tiny.nc"


def _check_against(atoms, state: engine.State, radius: float) -> None:
    """Positions, radius, grain id, velocity and orientation read back exactly."""
    n = state.pos.shape[0]
    assert len(atoms) == n
    assert np.array_equal(atoms.positions[:, :2], state.pos)
    assert np.array_equal(atoms.positions[:, 2], np.zeros(n))
    assert np.array_equal(atoms.arrays["radius"], np.full(n, radius))
    assert np.array_equal(atoms.arrays["grain"], state.grain_of)
    assert np.array_equal(atoms.arrays["velo"][:, :2], state.vel)
    mobile = state.grain_of >= 0
    assert np.array_equal(atoms.arrays["orientation"][mobile], state.angle[state.grain_of[mobile]])
    assert list(atoms.symbols[~mobile]) == ["X"] * int((~mobile).sum())
    assert not atoms.pbc.any()


def test_prepared_pile_reads_back_exactly_from_the_stored_packing(tilt_archive, tmp_path,
                                                                  capsys):
    out = tmp_path / "p.xyz"
    assert main(["export", str(tilt_archive), "--where", "aspect=2", "--where", "seed=1",
                 "-o", str(out)]) == 0
    assert "packings" in capsys.readouterr().out  # taken from the store, not prepared again
    located = locate(tilt_archive, {"aspect": "2", "seed": "1"}, None)
    assert located.same_code and located.packing_file is not None
    atoms = ase_io.read(out)
    _check_against(atoms, located.packing.state, 0.4)
    box = located.packing.box
    assert np.allclose(atoms.cell.lengths(), [box.width, box.height, 0.8])
    # the grains are grains: elements of one grain share its orientation and are r_g*2 apart
    g = atoms.arrays["grain"]
    first = np.flatnonzero(g == 0)
    assert len(first) == 2
    assert np.linalg.norm(np.diff(atoms.positions[first], axis=0)) == pytest.approx(0.8, abs=0.05)


def test_tilt_states_before_and_after_theta_s(tilt_archive, tmp_path):
    located = locate(tilt_archive, {"aspect": "2", "seed": "1"}, None)  # the one that fails
    spec = located.case.spec
    result, states = engine.tilt_run(located.packing, spec.contact, spec.run, spec.settings)
    assert result.found == 1
    for what, state, theta in (("before", states.before, result.theta_stable),
                               ("after", states.after, result.theta_s)):
        out = tmp_path / f"{what}.xyz"
        assert main(["export", str(tilt_archive), "--where", "aspect=2", "--where", "seed=1",
                     "--what", what, "-o", str(out)]) == 0
        atoms = ase_io.read(out)
        _check_against(atoms, state, 0.4)  # recomputed: deterministic, so identical
        assert atoms.info["theta"] == theta
        assert atoms.info["gravity_angle_deg"] == pytest.approx(theta, abs=1e-9)
    # something moved between the two: the avalanche is in the difference
    assert not np.array_equal(states.before.pos, states.after.pos)


def test_collapse_windows_are_a_trajectory(tmp_path):
    path = write_study(tmp_path, COLLAPSE, "c.toml")
    execute.run_study(load_study(path), tmp_path / "c.nc", workers=0, stream=None)
    located = locate(tmp_path / "c.nc", {}, None)
    frames = case_frames(located, "collapse")
    # two windows of 2 time units sampled every 0.5: 5 samples each (both ends)
    assert len(frames) == 10
    out = tmp_path / "c.xyz"
    assert main(["export", str(tmp_path / "c.nc"), "--what", "collapse", "-o", str(out)]) == 0
    traj = ase_io.read(out, index=":")
    assert len(traj) == 10
    assert [a.info["Time"] for a in traj] == pytest.approx([4, 4.5, 5, 5.5, 6, 10, 10.5, 11,
                                                            11.5, 12])
    n_mobile = located.packing.state.n_mobile
    spec = located.case.spec
    res = engine.collapse(located.packing, spec.contact, spec.run, spec.settings)
    assert np.array_equal(traj[6].positions[:, :2], res.windows[1][1])
    assert np.array_equal(traj[6].arrays["velo"][:, :2], res.window_velocities[1][1])
    assert len(traj[0]) == n_mobile
    # the pile slumps: the frames differ and the elements move (non-zero velocities)
    assert not np.array_equal(traj[0].positions, traj[-1].positions)
    assert np.abs(traj[0].arrays["velo"]).max() > 0


def test_lammps_dump(tilt_archive, tmp_path):
    out = tmp_path / "p.dump"
    assert main(["export", str(tilt_archive), "--where", "aspect=2", "--where", "seed=0",
                 "-o", str(out)]) == 0
    lines = out.read_text().splitlines()
    located = locate(tilt_archive, {"aspect": "2", "seed": "0"}, None)
    s = located.packing.state
    assert lines[3] == str(s.pos.shape[0])
    assert lines[8] == "ITEM: ATOMS id type mol x y z radius vx vy vz orientation"
    rows = np.array([[float(x) for x in ln.split()] for ln in lines[9:]])
    assert np.array_equal(rows[:, 3:5], s.pos)
    assert np.array_equal(rows[:, 2], s.grain_of + 1)


def test_refusals_name_what_is_allowed(tilt_archive):
    with pytest.raises(QueryError, match="exactly one case"):
        locate(tilt_archive, {"aspect": "2"}, None)
    located = locate(tilt_archive, {"aspect": "2", "seed": "0"}, None)
    with pytest.raises(QueryError, match=r"^--what collapse: the case's protocol is 'tilt'; "
                       r"allowed: protocols with state 'collapse': collapse$"):
        case_frames(located, "collapse")
    with pytest.raises(QueryError, match=r"--what 'pile'; allowed: prepared, before, after, "
                       r"collapse$"):
        case_frames(located, "pile")


def test_collapse_windows_reach_the_archive_with_named_dimensions(tmp_path):
    import xarray as xr

    path = write_study(tmp_path, COLLAPSE, "c.toml")
    execute.run_study(load_study(path), tmp_path / "c.nc", workers=0, stream=None)
    ds = xr.open_dataset(tmp_path / "c.nc")
    assert ds["windows"].dims == ("aspect", "window", "window_sample", "element", "xy")
    assert ds["window_velocities"].dims == ds["windows"].dims
    assert ds["window_angles"].dims == ("aspect", "window", "window_sample", "grain")
    assert ds["window_times"].dims == ("aspect", "window")
    assert ds["windows"].attrs["units"]
    located = locate(tmp_path / "c.nc", {}, None)
    spec = located.case.spec
    res = engine.collapse(located.packing, spec.contact, spec.run, spec.settings)
    assert np.array_equal(ds["windows"].values[0, 1], res.windows[1])  # exact, float64
    assert np.array_equal(ds["window_angles"].values[0, 0], res.window_angles[0])
    assert list(ds["window_times"].values[0]) == [4.0, 10.0]
