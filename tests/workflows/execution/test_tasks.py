"""A case's outcome: result variables with metadata, failures and blow-ups recorded, not raised."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from engine.params import field_meta
from workflows.archive.dataset import open_archive
from workflows.execution import execute, tasks
from workflows.execution.store import Store
from workflows.study.loader import load_study


def one_case(tiny_path, *overrides):
    return load_study(tiny_path, ["grid.seed=[0]", "grid.aspect=[2]", *overrides]).cases[0]


def test_ok_case_has_results_with_units(tiny_path):
    c = one_case(tiny_path)
    stage = tasks.run_stage(c.spec, c.stage_id)
    assert stage.status == "ok" and stage.arrays is not None
    rec = tasks.run_case(c.spec, c.case_id, stage)
    assert rec.status == "ok" and rec.reason == ""
    v, m = rec.values, rec.meta
    for name in ("theta_s", "found", "p_d", "psi6", "prep_n_grains", "run_time",
                 "element_steps"):
        assert name in v, name
    assert m["theta_s"]["units"] == "degree"
    assert m["p_d"]["units"] == "1"
    assert m["run_time"]["units"] == "s"
    assert v["prep_n_elements"] == 40 and v["prep_n_grains"] == 20
    assert v["element_steps"] == v["tilt_element_steps"] > 0
    assert 0.0 <= v["p_d"] <= 1.0


def test_failing_preparation_is_recorded_and_cases_go_on(tiny_path):
    # 100 elements pass the close-packing bound but not the lattice rows of a 6-high box
    c = one_case(tiny_path, "scene.n_elements=100", "grid.aspect=[1]")
    stage = tasks.run_stage(c.spec, c.stage_id)
    assert stage.status == "failed"
    assert stage.reason.startswith("ValueError: lattice: only 88 of 100 grains fit")
    rec = tasks.run_case(c.spec, c.case_id, stage)
    assert rec.status == "failed"
    assert rec.reason.startswith("preparation failed: ValueError: lattice: only 88")


def test_blow_up_is_unstable_with_the_diagnosis(tiny_path):
    c = one_case(tiny_path, "model.overlap_max_fraction=0.001")
    stage = tasks.run_stage(c.spec, c.stage_id)
    assert stage.status == "unstable"
    assert stage.reason.startswith("overlap at step ")
    assert "beyond 0.001 r_g" in stage.reason


def test_study_with_bad_cases_goes_on_and_archives_status(tiny_path, tmp_path):
    s = load_study(tiny_path, ["grid.seed=[0]", "grid.n_elements=[40, 100]",
                               "grid.aspect=[1]"])
    summary = execute.run_study(s, tmp_path / "a.nc", workers=0, stream=None)
    assert (summary.n_ok, summary.n_failed) == (1, 1)
    ds = open_archive(tmp_path / "a.nc")
    st = ds.status.sel(aspect=1, seed=0)
    assert st.sel(n_elements=40).item() == "ok"
    assert st.sel(n_elements=100).item() == "failed"
    assert "lattice: only 88" in ds.status_reason.sel(aspect=1, seed=0, n_elements=100).item()
    assert np.isnan(ds.theta_s.sel(aspect=1, seed=0, n_elements=100).item())


def test_result_variables_dims_as_declared():
    @dataclasses.dataclass
    class R:
        time: np.ndarray = dataclasses.field(metadata=field_meta("time", "t", ("time",)))
        v_x: np.ndarray = dataclasses.field(metadata=field_meta("length/time", "v", ("time",)))
        profile_x: np.ndarray = dataclasses.field(default_factory=lambda: np.arange(3.0),
                                                  metadata={"dims": ("profile",)})
        frames: tuple = dataclasses.field(default=(np.ones((2, 3, 2)), np.ones((1, 3, 2))),
                                          metadata={"dims": ("w", "s", "e", "xy")})
        final: np.ndarray = dataclasses.field(default_factory=lambda: np.ones((3, 2)),
                                              metadata={"dims": ("e", "xy"), "archived": False})
        n: int = 3
        label: str = "x"

    v, m = tasks.result_variables(R(np.arange(4.0), np.ones(4)))
    assert m["time"]["dims"] == ["time"] and m["v_x"]["dims"] == ["time"]
    assert m["profile_x"]["dims"] == ["profile"] and v["profile_x"] == [0.0, 1.0, 2.0]
    assert "final" not in v  # declared archived=False
    # n-D: stacked, the shorter window NaN-padded
    assert m["frames"]["dims"] == ["w", "s", "e", "xy"]
    frames = np.array(v["frames"])
    assert frames.shape == (2, 2, 3, 2) and np.isnan(frames[1, 1]).all() and frames[1, 0].sum() == 6
    assert v["n"] == 3 and v["label"] == "x" and m["v_x"]["units"] == "1"
    assert m["v_x"]["units_model"] == "length/time"


def test_result_array_without_declared_dims_is_refused():
    """No dimension is inferred from a field's name: an array result that declares none is a
    programming error, named, before anything reaches the archive."""
    @dataclasses.dataclass
    class R:
        profile_x: np.ndarray = dataclasses.field(default_factory=lambda: np.arange(3.0))

    with pytest.raises(TypeError, match=r"R\.profile_x: an array result without declared dims"):
        tasks.result_variables(R())

    @dataclasses.dataclass
    class S:
        pos: np.ndarray = dataclasses.field(default_factory=lambda: np.ones((3, 2)),
                                            metadata={"dims": ("element",)})

    with pytest.raises(TypeError, match=r"S\.pos: .* for the declared dims"):  # axes differ
        tasks.result_variables(S())


def test_protocol_result_dims_are_declared():
    from workflows.protocols import PROTOCOLS

    assert PROTOCOLS["tilt"].result_dims() == ("history", "depth")
    assert PROTOCOLS["collapse"].result_dims() == (
        "time", "profile", "log_sample", "window", "window_sample", "element", "xy", "grain",
        "depth")


@pytest.mark.parametrize("method", ["lattice", "drop"])
def test_cost_estimate_is_an_upper_bound_of_a_real_case(tiny_path, method):
    c = one_case(tiny_path, f"scene.preparation={method}", "scene.feed_rate=1.0")
    prep_bound, tilt_bound = c.spec.element_steps()
    stage = tasks.run_stage(c.spec, c.stage_id)
    rec = tasks.run_case(c.spec, c.case_id, stage)
    assert 0 < stage.values["prep_element_steps"] <= prep_bound
    assert 0 < rec.values["tilt_element_steps"] <= tilt_bound * 1.05  # detector-check overrun


def test_prepare_protocol_gives_the_packing_and_its_structure(tmp_path):
    from study_helpers import BASE, TILT_SETTINGS, write_study

    text = BASE.replace('"tilt"', '"prepare"').replace("[protocol]\n" + TILT_SETTINGS, "")
    s = load_study(write_study(tmp_path, text + "[outputs]\nstructure = true\n"))
    execute.run_study(s, tmp_path / "p.nc", workers=0, stream=None)
    ds = open_archive(tmp_path / "p.nc")
    assert ds.status.item() == "ok"
    assert ds.prep_n_elements.item() == 40 and 0.0 <= ds.p_d.item() <= 1.0
    assert "theta_s" not in ds and ds.element_steps.item() == 0.0
    pk = Store.at(tmp_path / "store").packing_files()
    assert [p.stem for p in pk] == [ds.stage_id.item()]


def test_a_stored_packing_keeps_its_contact_law(tiny_path, tmp_path):
    """The stage's packing, through its netCDF file, has the case's contact law, typed."""
    import engine
    from workflows.execution.packings import load_packing, save_packing

    c = one_case(tiny_path, "model.radius=0.2", "model.rolling=true")
    stage = tasks.run_stage(c.spec, c.stage_id)
    assert stage.status == "ok", stage.reason
    path = save_packing(tmp_path / "p.nc", stage)
    again = engine.Packing.from_arrays(dict(load_packing(path).arrays or {}))
    assert again.contact == c.spec.contact and again.radius == 0.2
    assert type(again.contact.rolling) is bool and type(again.contact.damping_mass) is str
