"""The study archive: one xarray Dataset per study, stored as netCDF (netCDF4 engine).

Contract: ``build_dataset(study, records, attrs)`` lays the finished cases out on the grid —
one dimension per axis (a zip group is one dimension with a coordinate per member), with the
axis values as coordinates — and adds every result variable, with the ``units`` and
``long_name`` its engine dataclass declares (copied generically from the record metadata).
Vector results get their own dimension (``v_x(…, time)``, the ``time`` coordinate shared when
every case sampled the same times); cases that did not run are NaN with status 'missing'.
Numeric results are float64 (NaN where a case failed), text results are strings. Always present:
``status`` ('ok', 'failed', 'unstable', 'missing'), ``status_reason``, ``case_id``,
``stage_id``. ``write_archive`` writes through ``outputs`` (a temporary file renamed), so an
archive on disk is always complete; ``xr.open_dataset(path)`` reads it with no repose code.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .. import outputs
from ..execution.records import STATUSES, Record
from ..study.names import RESULT_PREFIX, SAMPLE_TIME, STATUS_VARIABLES

if TYPE_CHECKING:  # annotations only: reading an archive needs neither the engine nor numba
    import xarray as xr

    from ..study.loader import Study
    from ..study.schema import Param

REFERENCES = ("C. J. Olson, C. Reichhardt, M. McCloskey and R. J. Zieve, Effect of Grain "
              "Geometry on Angle of Repose and Dynamics, arXiv:cond-mat/0011508")
# counts and flags are int64; a case without the value (failed, missing) holds this fill value,
# written as the variable's _FillValue (netCDF's default int64 fill: readers mask it)
INT_FILL = -9223372036854775806
# wall-clock timings are marked (ACDD coverage_content_type): they differ between two runs of
# the same study, so comparisons of results leave them out (``result_variables``)
WALL_CLOCK = {"coverage_content_type": "auxiliaryInformation",
              "comment": "wall-clock time of this run on its host; not a result"}
DIM_NAMES = {
    "history": "row of the tilt history (one per step, check or minimisation, in order)",
    "profile": "column of the final height profile",
    "window": "trajectory window",
    "window_sample": "sample within a trajectory window (window_every apart)",
    "element": "mobile element",
    "grain": "grain",
    "xy": "vector component (0: x, 1: y)",
    "depth": "layer below the free surface (0: the surface layer; the last: all deeper)",
    "log_sample": "sample of the log-time record (log_time)",
}
CF_ATTRS = ("units", "units_model", "long_name")  # copied from the engine's field metadata
ALWAYS = STATUS_VARIABLES
MISSING = "missing"  # the status of a grid point without a record (not run)
ARCHIVE_STATUSES: tuple[str, ...] = (*STATUSES, MISSING)  # the archive's ``status`` values
STATUS_ATTRS = {
    "status": {"long_name": f"case outcome: {', '.join(ARCHIVE_STATUSES[:-1])} or "
                            f"{ARCHIVE_STATUSES[-1]}"},
    "status_reason": {"long_name": "why a case is not ok (empty when ok)"},
    "case_id": {"long_name": "case identity (sha256 of its resolved parameters and code)"},
    "stage_id": {"long_name": "identity of the case's preparation stage (packing)"},
}


def param_attrs(p: Param) -> dict[str, str]:
    """CF attributes of a parameter coordinate: the engine field's ``units`` and ``long_name``
    (text coordinates have no units)."""
    attrs = {"units": p.units or "1", "long_name": p.long_name or p.path, "parameter": p.path}
    if p.units_model:
        attrs["units_model"] = p.units_model
    if p.kind == "str":
        attrs.pop("units")
    return attrs


def _coords(study: Study) -> dict[str, Any]:
    import xarray as xr

    coords: dict[str, Any] = {}
    schema = study.schema
    for axis in study.grid.axes:
        if axis.zipped:
            coords[axis.dim] = xr.Variable(axis.dim, np.arange(axis.size),
                                           {"long_name": f"index of zipped axes {axis.key}"})
        for path, values in axis.members:
            attrs = param_attrs(schema.params[path])
            name = schema.dim_name(path)
            coords[name] = xr.Variable(axis.dim, np.asarray(values), attrs)
    return coords


def _vector_dims(records: Mapping[str, Record]) -> dict[str, int]:
    """Size of each result dimension: the largest over the records (shorter ones NaN-padded)."""
    sizes: dict[str, int] = {}
    for rec in records.values():
        for name, m in rec.meta.items():
            dims = m.get("dims") or []
            value = rec.values.get(name)
            for d in dims:
                if not isinstance(value, list):
                    break
                sizes[d] = max(sizes.get(d, 0), len(value))
                value = value[0] if value else None
    return sizes


def _fill(arr: np.ndarray, idx: tuple[int, ...], value: list[Any]) -> None:
    """Write a nested list into arr[idx] (its leading corner: shorter lists leave NaN)."""
    a = np.asarray(value, dtype=np.float64)
    if a.ndim == arr.ndim - len(idx):
        corner: tuple[int | slice, ...] = (*idx, *(slice(0, n) for n in a.shape))
        arr[corner] = a


def build_dataset(
    study: Study, records: Mapping[str, Record], attrs: Mapping[str, str] | None = None
) -> xr.Dataset:
    """The archive Dataset of a study from its stored records (see the module docstring).

    Args:
        study: the validated ``Study``.
        records: case id → Record (any subset of the study's cases).
        attrs: global attributes (``provenance.collect``).
    """
    import xarray as xr

    grid = study.grid
    dims = grid.dims
    shape = grid.shape
    cases = study.cases
    coords = _coords(study)
    taken = set(coords) | set(dims)
    vec_sizes = _vector_dims(records)
    # variables in first-seen order, with the first metadata seen
    order: dict[str, dict[str, Any]] = {}
    for c in cases:
        rec = records.get(c.case_id)
        if rec is None:
            continue
        for name in rec.values:
            if name not in order:
                order[name] = dict(rec.meta.get(name, {"dims": []}))
    wanted = set(study.base.get("outputs.variables") or ())

    # a 'time' shared by every case becomes the coordinate of the time dimension
    time_coord = None
    if "time" in order and order["time"].get("dims") == ["time"]:
        vecs = [records[c.case_id].values["time"] for c in cases
                if c.case_id in records and isinstance(records[c.case_id].values.get("time"),
                                                       list)]
        longest = max(vecs, key=len) if vecs else []
        if vecs and all(v == longest[: len(v)] for v in vecs):
            time_coord = np.asarray(longest, dtype=np.float64)

    data: dict[str, Any] = {}
    for name, meta in order.items():
        if name == "time" and time_coord is not None:
            continue
        if wanted and name not in wanted and name not in ALWAYS:
            continue
        extra = tuple(meta.get("dims") or ())
        values = [(c.index, records[c.case_id].values.get(name)) for c in cases
                  if c.case_id in records]
        is_text = any(isinstance(v, str) for _, v in values)
        out_name = name if name not in taken else RESULT_PREFIX + name
        if out_name == "time":
            out_name = SAMPLE_TIME
        if is_text:
            arr = np.full(shape, "", dtype=object)
            for idx, v in values:
                arr[idx] = "" if v is None else str(v)
            extra = ()
        elif extra:
            arr = np.full((*shape, *(vec_sizes.get(d, 0) for d in extra)), np.nan)
            for idx, v in values:
                if isinstance(v, list):
                    _fill(arr, idx, v)
        elif values and all(isinstance(v, int) for _, v in values if v is not None):
            # counts and flags: integers, INT_FILL (the netCDF _FillValue) where a case has none
            arr = np.full(shape, INT_FILL, dtype=np.int64)
            for idx, v in values:
                if v is not None:
                    arr[idx] = int(v)
        else:
            arr = np.full(shape, np.nan)
            for idx, v in values:
                if isinstance(v, int | float):
                    arr[idx] = float(v)
        var_attrs = {k: meta[k] for k in CF_ATTRS if meta.get(k)}
        if is_text:
            var_attrs.pop("units", None)
        if var_attrs.get("units") == "s":  # wall-clock: not a result (see WALL_CLOCK)
            var_attrs.update(WALL_CLOCK)
        var = xr.Variable((*dims, *extra), arr, var_attrs)
        if arr.dtype.kind == "i" and (arr == INT_FILL).any():
            var.encoding["_FillValue"] = INT_FILL
        data[out_name] = var

    status = np.full(shape, MISSING, dtype=object)
    reason = np.full(shape, "not run", dtype=object)
    case_ids = np.full(shape, "", dtype=object)
    stage_ids = np.full(shape, "", dtype=object)
    for c in cases:
        case_ids[c.index] = c.case_id
        stage_ids[c.index] = c.stage_id
        rec = records.get(c.case_id)
        if rec is not None:
            status[c.index] = rec.status
            reason[c.index] = rec.reason
    for name, arr in (("status", status), ("status_reason", reason), ("case_id", case_ids),
                      ("stage_id", stage_ids)):
        data[name] = xr.Variable(dims, arr, STATUS_ATTRS[name])
    if time_coord is not None:
        coords["time"] = xr.Variable("time", time_coord, {
            k: v for k, v in order["time"].items() if k in CF_ATTRS})
    for var in data.values():  # every result dimension gets a coordinate (CF)
        for d in var.dims:
            if d not in coords and d not in dims:
                coords[d] = xr.Variable(d, np.arange(var.sizes[d]), {
                    "units": "1", "long_name": DIM_NAMES.get(d, f"index along {d}")})
    ds = xr.Dataset(data, coords=coords)
    counts = {s: int(np.sum(status == s)) for s in ARCHIVE_STATUSES}
    base = {k: v for k, v in study.base.items()
            if not any(k in a.paths for a in study.grid.axes)}
    ds.attrs.update({
        "Conventions": "CF-1.10 ACDD-1.3",
        "title": f"repose study {study.name}: {study.description}".rstrip(": "),
        "source": "repose (Olson, Reichhardt, McCloskey & Zieve granular model)",
        "dimensions_varied": " ".join(dims),
        "base_parameters": json.dumps(base, sort_keys=True, default=list),
        "n_cases": len(cases),
        **{f"n_{k}": v for k, v in counts.items()},
    })
    ds.attrs["references"] = REFERENCES
    if attrs:
        ds.attrs.update(dict(attrs))
    if "history" not in ds.attrs:
        finished = ds.attrs.get("finished", "")
        command = ds.attrs.get("command", "repose run")
        ds.attrs["history"] = f"{finished}: {command}".lstrip(": ")
    return ds


def base_parameter(ds: xr.Dataset, key: str, default: Any = None) -> Any:
    """A study value that is not a grid axis (e.g. 'model.radius'), from the archive's
    ``base_parameters`` attribute (``build_dataset``); ``default`` when absent or unreadable."""
    try:
        base = json.loads(str(ds.attrs.get("base_parameters", "{}")))
    except ValueError:
        return default
    return base.get(key, default) if isinstance(base, dict) else default


def result_variables(ds: xr.Dataset) -> list[str]:
    """Names of the variables (data and coordinates) that are results: all but the wall-clock
    timings (``WALL_CLOCK``). Two runs of one study agree on these exactly."""
    names = [*ds.coords, *ds.data_vars]
    # units 's' too: archives written before the mark have their timings unmarked (the model
    # has no seconds: simulated times are in [time], units '1')
    return [str(v) for v in names if ds[v].attrs.get("coverage_content_type")
            != WALL_CLOCK["coverage_content_type"] and ds[v].attrs.get("units") != "s"]


def write_archive(ds: xr.Dataset, path: str | Path | outputs.Target) -> Path:
    """Write the Dataset to ``path`` (netCDF4) through the guarded writer (``outputs``: a
    temporary file, fsync, an atomic rename; a failed write is ``WriteFailed`` naming it).

    Numeric variables are deflated (zlib level 4): per-case histories are padded with NaN to the
    longest one, which compresses ~35x (the 144-case convergence archive: 74 MB -> 2 MB);
    strings are left as they are (netCDF has no filters for variable-length data).
    """
    encoding = {v: {"zlib": True, "complevel": 4, **{
        k: ds[v].encoding[k] for k in ("_FillValue",) if k in ds[v].encoding
        and ds[v].dtype.kind in "iu"}} for v in ds.data_vars if ds[v].dtype.kind in "fiub"}
    return outputs.as_target(path, "archive").write(
        lambda tmp: ds.to_netcdf(tmp, engine="netcdf4", format="NETCDF4", encoding=encoding))


class NotAnArchive(ValueError):
    """A file that is not a repose archive: not netCDF, truncated, or without the markers."""


MARKER_VAR, MARKER_ATTR = "status", "dimensions_varied"  # every archive has both (build_dataset)


def open_archive(path: str | Path) -> xr.Dataset:
    """Open an archive (loaded into memory, file closed).

    Raises:
        FileNotFoundError: no such file.
        NotAnArchive: a file that is not netCDF, is truncated, or lacks the repose markers
            (a ``status`` variable and a ``dimensions_varied`` attribute).
    """
    import xarray as xr

    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such file")
    try:
        with xr.open_dataset(path, engine="netcdf4") as ds:
            ds = ds.load()
    except (OSError, ValueError, RuntimeError, KeyError, IndexError) as e:
        raise NotAnArchive(f"{path}: not a repose archive (not a readable netCDF file: "
                           f"{type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''})"
                           ) from e
    missing = ([f"variable {MARKER_VAR!r}"] if MARKER_VAR not in ds.variables else []) + (
        [f"attribute {MARKER_ATTR!r}"] if MARKER_ATTR not in ds.attrs else [])
    if missing:
        raise NotAnArchive(f"{path}: not a repose archive (netCDF without "
                           f"{' or '.join(missing)})")
    return ds
