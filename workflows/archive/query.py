"""Select, reduce and print an archive: the ``repose query`` command and its Python API.

Contract: ``select(ds, where)`` keeps the cases whose coordinates match (a value or a list of
values per axis; a zip member such as ``radius`` selects along its zip dimension; floats match
to a relative 1e-9), ``reduce(ds, mean_over, variables)`` replaces each variable by its
``<var>_mean``, ``<var>_std`` (ddof = 1) and ``<var>_count`` (finite values) over those axes —
failed cases are NaN and are not counted — and ``query_archive`` does both and returns a
``pandas.DataFrame`` with one row per remaining grid point. From Python::

    from workflows.archive.query import query_archive
    df = query_archive("runs/quick.nc", where={"preparation": "drop"}, mean_over=["seed"])
    print(df)                     # aspect, theta_s_mean, theta_s_std, theta_s_count, …

or with xarray alone: ``xr.open_dataset("runs/quick.nc").theta_s.mean("seed")``.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..study.names import HEADLINE_ATTR
from .dataset import MISSING, open_archive

if TYPE_CHECKING:
    import xarray as xr


class QueryError(ValueError):
    """A query that does not fit the archive (unknown axis or variable, no matching case)."""


def parse_value(text: str, coord: Any) -> list[Any]:
    """Parse 'V' or 'V1,V2' for a coordinate of the given dtype.

    Raises:
        QueryError: a value that does not parse as the coordinate's type.
    """
    out: list[Any] = []
    kind = np.asarray(coord.values).dtype.kind
    for part in str(text).split(","):
        part = part.strip()
        try:
            if kind == "b":
                if part.lower() not in ("true", "false", "1", "0"):
                    raise ValueError(part)
                out.append(part.lower() in ("true", "1"))
            elif kind in "iu":
                out.append(int(part))
            elif kind == "f":
                out.append(float(part))
            else:
                out.append(part)
        except ValueError as e:
            raise QueryError(f"{coord.name} = {part!r}: not a value of this axis; allowed: "
                             f"{', '.join(map(str, coord.values.tolist()))}") from e
    return out


def _match(values: np.ndarray, wanted: Any) -> np.ndarray:
    if values.dtype.kind == "f":
        return np.isclose(values, float(wanted), rtol=1e-9, atol=0.0)
    return values == wanted


def select(ds: xr.Dataset, where: Mapping[str, Any]) -> xr.Dataset:
    """Keep the grid points whose coordinates match ``where`` (see the module docstring).

    Args:
        ds: an archive Dataset.
        where: coordinate name → value, list of values, or CLI text 'V1,V2'.

    Raises:
        QueryError: unknown coordinate, or a value that no case has.
    """
    for name, wanted in where.items():
        if name not in ds.coords:
            axes = [c for c in ds.coords if ds[c].ndim == 1 and c in _grid_coords(ds)]
            raise QueryError(f"--where {name}: not an axis of this archive; allowed: "
                             + ", ".join(axes))
        coord = ds.coords[name]
        if coord.ndim != 1:
            raise QueryError(f"--where {name}: not a one-dimensional coordinate")
        dim = coord.dims[0]
        values = wanted if isinstance(wanted, list | tuple) else (
            parse_value(wanted, coord) if isinstance(wanted, str) else [wanted])
        if isinstance(wanted, str) and coord.dtype.kind in "OUS":
            values = parse_value(wanted, coord)
        idx: list[int] = []
        for v in values:
            hits = np.flatnonzero(_match(np.asarray(coord.values), v))
            if hits.size == 0:
                raise QueryError(f"--where {name} = {v!r}: no case has it; allowed: "
                                 + ", ".join(map(str, coord.values.tolist())))
            idx += [int(i) for i in hits if int(i) not in idx]
        ds = ds.isel({dim: idx[0]}) if len(idx) == 1 and len(values) == 1 else ds.isel(
            {dim: idx})
    return ds


def variable(ds: xr.Dataset, var: str, dims: Sequence[str], who: str) -> xr.DataArray:
    """``ds[var]``, checked to exist and to have ``dims`` (ValueError naming what is allowed)."""
    if var not in ds:
        raise ValueError(f"{who}: no variable {var!r}; allowed: {sorted(map(str, ds.data_vars))}")
    da = ds[var]
    for d in dims:
        if d not in da.dims:
            raise ValueError(f"{who}: {var} has no dimension {d!r}; it has {list(da.dims)}")
    return da


def _grid_coords(ds: xr.Dataset) -> list[str]:
    return [str(c) for c in ds.coords if ds[c].ndim == 1 and c != "time"]


def headline(ds: xr.Dataset) -> list[str]:
    """The archive's headline variables that it holds, most telling first (theta_s, p_d, …
    for a tilt): its ``headline_variables`` attribute, written by the run from its protocol's
    ``Protocol.headline``; for an archive without it (an older run, or made by hand) the
    registry's for its ``study_protocol`` (every protocol's when it names none known)."""
    text = ds.attrs.get(HEADLINE_ATTR)
    if text is not None:
        names: Sequence[str] = str(text).split()
    else:  # imported here, for these archives only: the registry imports the engine (numba)
        from .. import protocols

        protocol = ds.attrs.get("study_protocol")
        names = protocols.headline(None if protocol is None else str(protocol))
    return [v for v in names if v in ds.data_vars]


def default_variables(ds: xr.Dataset) -> list[str]:
    """The headline variables (``headline``) where present, else every scalar numeric
    result."""
    dims = set(str(d) for d in (ds.attrs.get("dimensions_varied", "") or "").split())
    found = headline(ds)
    if found:
        return found
    return [str(v) for v, da in ds.data_vars.items()
            if da.dtype.kind == "f" and set(map(str, da.dims)) <= dims]


def _tally(values: np.ndarray) -> str:
    """'block:7 surface:3': each non-empty text and how often it occurs, in sorted order."""
    vals, counts = np.unique([str(x) for x in values if str(x) != ""], return_counts=True)
    return " ".join(f"{v}:{c}" for v, c in zip(vals, counts, strict=True))


def reduce(ds: xr.Dataset, mean_over: Sequence[str],
           variables: Sequence[str]) -> xr.Dataset:
    """``<var>_mean``, ``<var>_std`` and ``<var>_count`` over the ``mean_over`` axes; for a
    text variable ``<var>_count`` (non-empty values) and ``<var>_values`` (each value and how
    often: 'block:7 surface:3').

    Raises:
        QueryError: an axis or variable the archive does not have.
    """
    import xarray as xr

    for v in variables:
        if v not in ds.data_vars:
            raise QueryError(f"variable {v!r} is not in the archive; allowed: "
                             + ", ".join(map(str, ds.data_vars)))
    for d in mean_over:
        if d not in ds.dims:
            raise QueryError(f"--mean-over {d}: not a dimension of the selection; allowed: "
                             + ", ".join(map(str, ds.dims)))
    if not mean_over:
        return ds[list(variables)]
    out = {}
    for v in variables:
        da = ds[v]
        dims = [d for d in mean_over if d in da.dims]
        if da.dtype.kind not in "fiub":
            out[f"{v}_count"] = (da != "").sum(list(mean_over))  # text: count non-empty
            stacked = da.stack(_cases=dims) if dims else da.expand_dims(_cases=[0])
            out[f"{v}_values"] = xr.apply_ufunc(
                _tally, stacked, input_core_dims=[["_cases"]], vectorize=True,
                output_dtypes=[object])
            continue
        out[f"{v}_mean"] = da.mean(dims, skipna=True, keep_attrs=True)
        n = da.notnull().sum(dims)
        std = da.std(dims, skipna=True, ddof=1, keep_attrs=True)
        out[f"{v}_std"] = std.where(n > 1)
        out[f"{v}_count"] = n
    res = xr.Dataset(out)
    return res.drop_vars([c for c in res.coords if any(d in mean_over for d in res[c].dims)])


def missing_note(ds: xr.Dataset) -> str | None:
    """'N of M cases missing …' for a partial archive (status 'missing'), else None."""
    if "status" not in ds.variables:
        return None
    status = np.asarray(ds["status"].values).astype(str).ravel()
    n_missing = int(np.sum(status == MISSING))
    if not n_missing:
        return None
    return (f"partial archive: {n_missing} of {status.size} cases missing (not run); "
            f"results use the {status.size - n_missing} that are")


def query_archive(
    archive: str | Path | Any,
    where: Mapping[str, Any] | None = None,
    mean_over: Sequence[str] = (),
    variables: Sequence[str] = (),
) -> Any:
    """Select and reduce an archive; return a ``pandas.DataFrame`` (one row per point).

    Args:
        archive: path of a netCDF archive, or an opened Dataset.
        where: coordinate → value(s) to keep.
        mean_over: axes to average over (mean, std, count).
        variables: result variables (default ``default_variables``).
    """

    ds = open_archive(archive) if isinstance(archive, str | Path) else archive
    ds = select(ds, where or {})
    variables = list(variables) or default_variables(ds)
    red = reduce(ds, list(mean_over), variables)
    keep = [v for v in red.data_vars]
    if not red.dims:
        import pandas as pd

        row = {str(c): red[c].item() for c in red.coords if red[c].ndim == 0}
        row.update({str(v): red[v].item() for v in keep})
        return pd.DataFrame([row])
    df = red[keep].to_dataframe().reset_index()
    for c in red.coords:  # scalar coordinates left by a single-value selection
        if red[c].ndim == 0 and c not in df.columns:
            df[str(c)] = red[c].item()
    coords = [c for c in df.columns if c not in keep]
    return df[coords + keep]  # coordinates first, then the variables


def _fmt(v: Any) -> str:
    if isinstance(v, float | np.floating):
        return "nan" if not math.isfinite(v) else f"{v:.6g}"
    return str(v)


def format_frame(df: Any, fmt: str = "table") -> str:
    """The DataFrame as an aligned text table, CSV or JSON (NaN → null)."""
    if fmt == "csv":
        return df.to_csv(index=False)
    if fmt == "json":
        rows = []
        for rec in df.to_dict(orient="records"):
            rows.append({k: (None if isinstance(v, float) and not math.isfinite(v) else
                             (v.item() if isinstance(v, np.generic) else v))
                         for k, v in rec.items()})
        return json.dumps(rows, indent=1) + "\n"
    if fmt != "table":
        raise QueryError(f"--format {fmt!r}; allowed: table, csv, json")
    cols = [str(c) for c in df.columns]
    cells = [[_fmt(v) for v in row] for row in df.itertuples(index=False)]
    width = [max([len(c)] + [len(r[i]) for r in cells]) for i, c in enumerate(cols)]
    lines = ["  ".join(c.rjust(w) for c, w in zip(cols, width, strict=True))]
    lines.append("  ".join("-" * w for w in width))
    lines += ["  ".join(v.rjust(w) for v, w in zip(r, width, strict=True)) for r in cells]
    return "\n".join(lines) + "\n"
