"""Queries: select by coordinates, reduce over seeds, print table/CSV/JSON; the Python API."""

from __future__ import annotations

import io
import json
import math

import numpy as np
import pandas as pd
import pytest
import xarray as xr

from workflows.archive.query import QueryError, format_frame, query_archive, reduce, select


@pytest.fixture
def ds() -> xr.Dataset:
    """3 aspects x 2 preparations x 2 zipped sizes x 3 seeds, with a NaN (failed case)."""
    a, p, s = [1, 2, 3], ["drop", "lattice"], [0, 1, 2]
    theta = np.arange(3 * 2 * 2 * 3, dtype=float).reshape(3, 2, 2, 3)
    theta[2, 1, 0, 2] = np.nan
    status = np.full(theta.shape, "ok", dtype=object)
    status[2, 1, 0, 2] = "failed"
    return xr.Dataset(
        {"theta_s": (("aspect", "preparation", "size", "seed"), theta,
                     {"units": "degree", "long_name": "angle"}),
         "p_d": (("aspect", "preparation", "size", "seed"), theta / 100, {"units": "1"}),
         "status": (("aspect", "preparation", "size", "seed"), status)},
        coords={"aspect": a, "preparation": p, "seed": s, "size": [0, 1],
                "radius": ("size", [0.4, 0.2])},
        attrs={"dimensions_varied": "aspect preparation size seed"},
    )


def test_select_single_and_several_values(ds):
    one = select(ds, {"aspect": "2", "preparation": "drop"})
    assert "aspect" not in one.dims and one.aspect.item() == 2
    assert one.theta_s.dims == ("size", "seed")
    two = select(ds, {"aspect": "1,3"})
    assert two.aspect.values.tolist() == [1, 3]
    assert select(ds, {"aspect": [3, 1]}).aspect.values.tolist() == [3, 1]


def test_select_by_zip_member_and_float_tolerance(ds):
    sel = select(ds, {"radius": "0.2"})
    assert sel.size.item() == 1 and sel.radius.item() == 0.2
    assert select(ds, {"radius": 0.2 + 1e-12}).size.item() == 1


def test_select_errors_name_what_is_allowed(ds):
    with pytest.raises(QueryError, match="--where k_g: not an axis of this archive; allowed: "
                                         "aspect, preparation, seed, size, radius"):
        select(ds, {"k_g": "20"})
    with pytest.raises(QueryError, match=r"--where aspect = 7: no case has it; allowed: 1, 2, 3"):
        select(ds, {"aspect": "7"})
    with pytest.raises(QueryError, match="not a value of this axis"):
        select(ds, {"aspect": "two"})


def test_reduce_mean_std_count_over_seeds_skips_failed(ds):
    red = reduce(ds, ["seed"], ["theta_s"])
    m, sd, n = red.theta_s_mean, red.theta_s_std, red.theta_s_count
    assert m.dims == ("aspect", "preparation", "size")
    assert m.sel(aspect=1, preparation="drop", size=0).item() == 1.0  # mean of 0, 1, 2
    assert sd.sel(aspect=1, preparation="drop", size=0).item() == 1.0  # ddof = 1
    assert n.sel(aspect=1, preparation="drop", size=0).item() == 3
    failed = dict(aspect=3, preparation="lattice", size=0)
    assert n.sel(**failed).item() == 2
    assert m.sel(**failed).item() == np.mean([30.0, 31.0])
    assert m.attrs["units"] == "degree"
    assert "radius" in red.coords  # the zip member survives a reduction over seeds
    both = reduce(ds, ["seed", "size"], ["theta_s"])
    assert both.theta_s_count.sel(aspect=1, preparation="drop").item() == 6
    assert "radius" not in both.coords


def test_reduce_errors(ds):
    with pytest.raises(QueryError, match="variable 'v_x' is not in the archive"):
        reduce(ds, ["seed"], ["v_x"])
    with pytest.raises(QueryError, match="--mean-over k_g: not a dimension"):
        reduce(ds, ["k_g"], ["theta_s"])


def test_three_line_python_api(ds, tmp_path):
    ds.to_netcdf(tmp_path / "a.nc", engine="netcdf4")
    df = query_archive(tmp_path / "a.nc", where={"preparation": "drop"}, mean_over=["seed"])
    assert isinstance(df, pd.DataFrame)
    assert list(df.columns) == ["aspect", "size", "preparation", "radius", "theta_s_mean",
                                "theta_s_std", "theta_s_count", "p_d_mean", "p_d_std",
                                "p_d_count"]
    assert len(df) == 6
    row = df[(df.aspect == 2) & (df["size"] == 1)].iloc[0]
    assert row.theta_s_mean == 16.0 and row.theta_s_count == 3 and row.preparation == "drop"


def test_formats_table_csv_json(ds):
    df = query_archive(ds, where={"preparation": "lattice", "size": "0"}, mean_over=["seed"],
                       variables=["theta_s"])
    table = format_frame(df, "table").splitlines()
    assert table[0].split() == ["aspect", "preparation", "size", "radius", "theta_s_mean",
                                "theta_s_std", "theta_s_count"]
    assert set(table[1]) <= {"-", " "}
    assert table[2].split() == ["1", "lattice", "0", "0.4", "7", "1", "3"]
    csv = pd.read_csv(io.StringIO(format_frame(df, "csv")))
    assert csv.theta_s_mean.tolist() == [7.0, 19.0, 30.5]
    rows = json.loads(format_frame(df, "json"))
    assert rows[2]["theta_s_mean"] == 30.5 and rows[2]["theta_s_count"] == 2
    assert rows[2]["theta_s_std"] == pytest.approx(math.sqrt(0.5))
    with pytest.raises(QueryError, match="allowed: table, csv, json"):
        format_frame(df, "xml")


def test_json_writes_nan_as_null(ds):
    ds = ds.copy()
    ds["theta_s"][:] = np.nan
    rows = json.loads(format_frame(query_archive(ds, mean_over=["seed"],
                                                 variables=["theta_s"]), "json"))
    assert rows[0]["theta_s_mean"] is None and rows[0]["theta_s_count"] == 0


def test_a_text_variable_reduces_to_its_values_and_how_often():
    styles = np.array([["block", "block", "surface", ""], ["bulk", "bulk", "bulk", "bulk"]])
    ds = xr.Dataset({"fail_style": (("aspect", "seed"), styles)},
                    coords={"aspect": [1, 3], "seed": np.arange(4)})
    red = reduce(ds, ["seed"], ["fail_style"])
    assert red.fail_style_values.sel(aspect=1).item() == "block:2 surface:1"
    assert red.fail_style_values.sel(aspect=3).item() == "bulk:4"
    assert red.fail_style_count.sel(aspect=1).item() == 3
