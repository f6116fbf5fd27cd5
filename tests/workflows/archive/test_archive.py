"""The archive: axes as dimensions, CF attributes, provenance; plain xarray reads it."""

from __future__ import annotations

import json

import numpy as np
import pytest
import xarray as xr
from study_helpers import BASE, write_study

from workflows.archive import dataset as archive
from workflows.execution import execute
from workflows.study.loader import load_study
from workflows.study.schema import build_schema

COLLAPSE = BASE.replace('"tilt"', '"collapse"').replace(
    "width = 10.0", "width = 24.0\ninner_width = 6.0").replace(
    'mode = "ramp"\nrate = 0.2', "duration = 60.0\nsample_every = 2.0\nwindows = [10.0]") + """
[grid]
aspect = [1, 2]
[grid.zip.size]
radius = [0.4, 0.35]
height = [6.0, 5.25]
"""


@pytest.fixture(scope="module")
def tilt_archive(tmp_path_factory):
    root = tmp_path_factory.mktemp("tilt")
    study = load_study(__import__("study_helpers").TINY)
    execute.run_study(study, root / "tiny.nc", workers=0, stream=None)
    return root / "tiny.nc", study


@pytest.fixture(scope="module")
def collapse_archive(tmp_path_factory):
    root = tmp_path_factory.mktemp("collapse")
    path = write_study(root, COLLAPSE, "collapse.toml")
    study = load_study(path)
    execute.run_study(study, root / "c.nc", workers=0, stream=None)
    return root / "c.nc", study


def test_axes_are_dimensions_with_coordinates(tilt_archive):
    path, study = tilt_archive
    ds = xr.open_dataset(path)  # plain xarray, default engine
    assert (ds.sizes["aspect"], ds.sizes["seed"]) == (2, 2)
    assert ds.attrs["dimensions_varied"] == "aspect seed"
    # vector results get their own dimension after the grid's (e.g. the tilt history)
    assert all(ds[v].dims[:2] == ("aspect", "seed") for v in ds.data_vars)
    assert ds.aspect.values.tolist() == [1, 2] and ds.seed.values.tolist() == [0, 1]
    assert ds.theta_s.dims == ("aspect", "seed")
    assert ds.aspect.attrs["units"] == "1" and ds.aspect.attrs["parameter"] == "scene.aspect"
    for c in study.cases:
        cell = ds.isel(aspect=c.index[0], seed=c.index[1])
        assert cell.case_id.item() == c.case_id and cell.stage_id.item() == c.stage_id


def test_result_variables_carry_cf_units_and_long_names(tilt_archive):
    ds = xr.open_dataset(tilt_archive[0])
    assert ds.theta_s.attrs["units"] == "degree"
    assert "avalanche" in ds.theta_s.attrs["long_name"]
    assert ds.p_d.attrs["units"] == "1" and ds.psi6.attrs["units"] == "1"
    assert ds.run_time.attrs["units"] == "s"
    assert ds.element_steps.attrs["units"] == "1"
    assert ds.prep_time.attrs["units"] == "1" and ds.prep_time.attrs["units_model"] == "time"
    for name in ("status", "status_reason", "case_id", "stage_id"):
        assert "long_name" in ds[name].attrs and "units" not in ds[name].attrs
    assert (ds.status == "ok").all()
    assert ds.theta_s.dtype == np.float64
    assert ds.reason.dtype.kind in "OU"  # the detector's text result stays text


def test_provenance_attributes(tilt_archive):
    path, study = tilt_archive
    ds = xr.open_dataset(path)
    a = ds.attrs
    assert a["Conventions"] == "CF-1.10 ACDD-1.3"
    assert a["study_text"] == study.text and a["study_name"] == "tiny"
    assert a["code_version"].startswith("repose ")
    assert a["code_commit"]
    for k in ("version_numpy", "version_numba", "version_xarray", "version_netCDF4",
              "version_dask", "host", "started", "finished", "version_python"):
        assert a[k], k
    assert a["n_cases"] == 4 and a["n_ok"] == 4 and a["n_missing"] == 0
    base = json.loads(a["base_parameters"])
    assert base["scene.width"] == 10.0 and "scene.aspect" not in base


def test_zip_dimension_and_time_dimension(collapse_archive):
    path, _study = collapse_archive
    ds = xr.open_dataset(path)
    assert dict(ds.sizes)["size"] == 2 and ds.size.values.tolist() == [0, 1]
    assert ds.radius.dims == ("size",) and ds.radius.values.tolist() == [0.4, 0.35]
    assert ds.height.values.tolist() == [6.0, 5.25]
    assert ds.v_x.dims == ("aspect", "size", "time")
    assert ds.time.attrs["units"] == "1" and ds.time.attrs["units_model"] == "time"
    np.testing.assert_array_equal(ds.time.values[:3], [0.0, 2.0, 4.0])
    assert ds.v_x.attrs["units_model"] == "length/time"
    assert ds.slope_deg.attrs["units"] == "degree"
    assert ds.profile_h.dims[-1] == "profile"
    # selecting by a zip member's value works with plain xarray
    small = ds.swap_dims(size="radius").sel(radius=0.35)
    assert small.height.item() == 5.25


def test_missing_cases_are_nan_with_status_missing(tilt_archive, tmp_path):
    path, study = tilt_archive
    store = path.parent / "store"
    from workflows.execution.store import Store

    records = Store(store).records([c.case_id for c in study.cases[:3]])
    ds = archive.build_dataset(study, records)
    assert ds.status.values.ravel().tolist() == ["ok", "ok", "ok", "missing"]
    assert np.isnan(ds.theta_s.values[1, 1]) and ds.attrs["n_missing"] == 1
    out = archive.write_archive(ds, tmp_path / "partial.nc")
    back = xr.open_dataset(out)
    assert back.status.values.ravel().tolist() == ["ok", "ok", "ok", "missing"]
    assert [p.name for p in tmp_path.iterdir()] == ["partial.nc"]  # no temporary left


def test_stale_temporary_archive_of_a_killed_writer_is_removed(tilt_archive, tmp_path):
    _path, study = tilt_archive
    stale = tmp_path / ".a.nc.999999999.tmp"
    stale.write_bytes(b"half an archive")
    ds = archive.build_dataset(study, {})
    archive.write_archive(ds, tmp_path / "a.nc")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.nc"]
    assert (xr.open_dataset(tmp_path / "a.nc").status == "missing").all()


def test_outputs_variables_restricts_the_archive(tmp_path):
    p = write_study(tmp_path, BASE + '[outputs]\nvariables = ["theta_s"]\n')
    study = load_study(p)
    execute.run_study(study, tmp_path / "a.nc", workers=0, stream=None)
    ds = xr.open_dataset(tmp_path / "a.nc")
    assert set(ds.data_vars) == {"theta_s", "status", "status_reason", "case_id", "stage_id"}


def test_param_attrs_from_the_engine_field_metadata():
    params = build_schema("tilt").params
    assert archive.param_attrs(params["model.k_g"]) == {
        "units": "1", "units_model": "1/time^2", "long_name": "spring constant",
        "parameter": "model.k_g"}
    # a text coordinate has no units
    assert archive.param_attrs(params["scene.preparation"]) == {
        "long_name": "preparation", "parameter": "scene.preparation"}


# the result dimensions of each array variable after the grid's, as the archive had them when
# they were inferred from the field names (the engine's field metadata declares them now)
TILT_DIMS = {"fail_depth_share": ("depth",), **{f"history_{n}": ("history",) for n in (
    "theta", "fraction", "fraction_small", "surface_length", "moving", "ke", "evaluations",
    "residual")}}
COLLAPSE_DIMS = {
    "time": ("time",), "v_x": ("time",), "ke": ("time",), "moving_fraction": ("time",),
    "profile_x": ("profile",), "profile_h": ("profile",), "depth_share": ("depth",),
    **{f"log_{n}": ("log_sample",) for n in ("time", "slope", "height", "com_x")},
    "window_times": ("window",), "window_angles": ("window", "window_sample", "grain"),
    "windows": ("window", "window_sample", "element", "xy"),
    "window_velocities": ("window", "window_sample", "element", "xy")}


@pytest.mark.parametrize(("which", "expected"), [("tilt", TILT_DIMS),
                                                 ("collapse", COLLAPSE_DIMS)])
def test_result_dims_are_the_declared_ones(which, expected, request):
    path, study = request.getfixturevalue(f"{which}_archive")
    ds = xr.open_dataset(path)
    grid = set(study.grid.dims)
    extra = {str(v): tuple(str(d) for d in ds[v].dims if d not in grid)
             for v in ds.variables if str(v) not in ds.dims or str(v) == "time"}
    assert {v: d for v, d in extra.items() if d} == expected
    assert "final_pos" not in ds  # declared archived=False
