"""Prepared packings as small netCDF files, keyed by stage id, so stages are reused.

Contract: ``save_packing(path, stage)`` writes the arrays of ``engine.Packing.to_arrays()`` and
the stage's record (its ``prep_*`` variables with their metadata) to one netCDF file, atomically
(``store.write_atomic``: temporary file, fsync, ``os.replace``; a failed write raises
``errors.WriteFailed``); ``load_packing(path)`` gives back a stage ``Record`` whose ``arrays``
equal the saved ones exactly (float64/int64 values, shapes, scalars and strings). Arrays become
variables whose dimensions are named by their lengths (``d1043``, ``d2``; a square array's
second axis ``d2_1``), so arrays of equal length share a dimension; scalars are 0-d variables;
strings are attributes. The file opens with plain ``xr.open_dataset``.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from .records import Record
from .store import write_atomic

STR_PREFIX = "str:"
KIND_ATTR = "repose_kind"


def _encode(arrays: dict[str, Any]) -> Any:
    import xarray as xr

    data_vars = {}
    attrs: dict[str, str] = {}
    for key, value in arrays.items():
        if isinstance(value, str):
            attrs[STR_PREFIX + key] = value
            continue
        arr = np.asarray(value)
        kind = "bool" if arr.dtype == np.bool_ else (
            "int" if arr.dtype.kind in "iu" else "float")
        if kind == "bool":
            arr = arr.astype(np.int8)
        elif kind == "int":
            arr = arr.astype(np.int64)
        else:
            arr = arr.astype(np.float64)
        dims: list[str] = []
        for i, n in enumerate(arr.shape):  # a square array needs two distinct names
            dims.append(f"d{n}" if f"d{n}" not in dims else f"d{n}_{i}")
        scalar = "scalar" if arr.ndim == 0 and not isinstance(value, np.ndarray) else "array"
        data_vars[key] = xr.Variable(dims, arr, attrs={KIND_ATTR: f"{kind}/{scalar}"})
    return xr.Dataset(data_vars, attrs=attrs)


def save_packing(path: str | Path, stage: Record) -> Path:
    """Write a stage's packing (``stage.arrays``) and record to ``path`` atomically."""
    if stage.arrays is None:
        raise ValueError(f"save_packing: stage {stage.id} has no packing arrays")
    ds = _encode(stage.arrays)
    ds.attrs["stage_record"] = json.dumps(stage.to_dict(), allow_nan=True)
    ds.attrs["title"] = f"repose prepared packing, stage {stage.id}"
    encoding = {k: {"_FillValue": None} for k in ds.data_vars}
    # the file is made in memory and written by the store's atomic writer (temporary file,
    # fsync, rename): a full disk is then an OSError naming the file (``WriteFailed``), where
    # netCDF says only "HDF error", and no half-written file is left behind. The synchronous
    # scheduler: asked which dask scheduler runs, xarray would otherwise make a dask worker
    # open a client to the cluster (which, left open, prints a traceback when the worker stops)
    import dask  # here: the CLI imports this module, and dask takes a second to import

    with dask.config.set(scheduler="synchronous"):
        data = bytes(ds.to_netcdf(engine="netcdf4", encoding=encoding))
    write_atomic(Path(path), data, replace=True)
    return Path(path)


def load_packing(path: str | Path) -> Record:
    """Read a packing file back into a stage Record (``arrays`` exact, ``values``, ``meta``)."""
    import xarray as xr

    with xr.open_dataset(path, engine="netcdf4", mask_and_scale=False,
                         decode_times=False) as ds:
        ds.load()
        arrays: dict[str, Any] = {}
        for key, var in ds.data_vars.items():
            kind, scalar = str(var.attrs.get(KIND_ATTR, "float/array")).split("/")
            arr = np.asarray(var.values)
            if kind == "bool":
                arr = arr.astype(np.bool_)
            elif kind == "int":
                arr = arr.astype(np.int64)
            else:
                arr = arr.astype(np.float64)
            if scalar == "scalar":
                arrays[str(key)] = {"bool": bool, "int": int, "float": float}[kind](arr.item())
            else:
                arrays[str(key)] = np.ascontiguousarray(arr)
        for k, v in ds.attrs.items():
            if k.startswith(STR_PREFIX):
                arrays[k[len(STR_PREFIX):]] = str(v)
        rec = Record.from_dict(json.loads(ds.attrs["stage_record"]))
    rec.arrays = arrays
    return rec
