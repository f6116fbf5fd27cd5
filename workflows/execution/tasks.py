"""The two tasks a worker runs: prepare a stage's packing, run a case on it.

Contract: ``run_stage(spec, stage_id)`` prepares the packing of a ``CaseSpec``'s stage;
``run_case(spec, case_id, stage)`` runs the spec's protocol (``workflows.protocols``) on it and
the analyses the outputs ask for. Neither raises: every outcome is a ``Record`` with status
'ok', 'failed' or 'unstable' and a reason, so a study goes on past a bad case. A task receives
the CaseSpec itself (frozen engine objects), so a worker builds nothing from study keys.

Result variables of a record come from the engine's result dataclasses, with the ``units`` and
``long_name`` they declare in their field metadata (style §5.3): the protocol result's fields
under their own names, ``engine.PrepareInfo`` fields prefixed ``prep_``, the structure analysis
(``p_d``, ``psi6``, …) when asked for, and ``run_time`` and ``element_steps`` of the case.
"""

from __future__ import annotations

import dataclasses
import os
import socket
import time
import traceback
from datetime import UTC, datetime
from typing import Any

import numba
import numpy as np

import engine
from engine.params import declared_dims

from ..analysis.structure import STRUCTURE_ATTRS, analyze_packing
from ..protocols import STRUCTURE_RENAMED
from ..study.case import CaseSpec, ProtocolSettings
from .records import Record


def _now() -> str:
    return datetime.now(UTC).isoformat(timespec="milliseconds")


def _plain(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        if value.ndim == 0:
            return _plain(value.item())
        return [_plain(v) for v in value.tolist()]
    if isinstance(value, np.bool_ | bool):
        return int(bool(value))
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.floating):
        return float(value)
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    return value


def _as_vector(v: Any) -> np.ndarray | None:
    """A 1-D numeric array from a list/tuple/array field, or None (ragged, n-D, text)."""
    try:
        arr = np.asarray(v)
    except ValueError:  # ragged tuple of arrays (e.g. trajectory windows)
        return None
    if arr.ndim != 1 or arr.dtype.kind not in "fiub":
        return None
    return arr


def _as_array(v: Any, dims: tuple[str, ...]) -> np.ndarray | None:
    """An n-D float array (n >= 2) of a field declaring as many ``dims``, or None.

    A tuple of arrays (one per trajectory window) is stacked along the first dimension, each
    padded with NaN to the largest shape (a window cut short by the end of the run is shorter).
    """
    parts = [np.asarray(x, dtype=np.float64) for x in v] if isinstance(v, list | tuple) else None
    if parts is None:
        arr = np.asarray(v, dtype=np.float64)
    else:
        if any(p.ndim != len(dims) - 1 for p in parts):
            return None
        shape = tuple(max((p.shape[i] for p in parts), default=0) for i in range(len(dims) - 1))
        arr = np.full((len(parts), *shape), np.nan)
        for k, p in enumerate(parts):
            corner: tuple[int | slice, ...] = (k, *(slice(0, n) for n in p.shape))
            arr[corner] = p
    return arr if arr.ndim == len(dims) else None


def result_variables(result: Any, prefix: str = "") -> tuple[dict[str, Any], dict[str, dict]]:
    """Numbers, strings and arrays of a result dataclass, with their metadata.

    An array result (an array, or a tuple of numbers or of arrays, such as the trajectory
    windows) has the dimensions its field's metadata declares (``engine.params.field_meta``,
    ``dims``); one declared ``archived=False`` is left out. A 1-D result is kept as a list of
    floats, an n-D one (a tuple of arrays stacked, NaN-padded) as nested lists. Integers and
    booleans are kept as integers.

    Raises:
        TypeError: an array result that declares no dims (``engine.params.declared_dims``), or
            whose value does not have as many axes as it declares: programming errors.
    """
    values: dict[str, Any] = {}
    meta: dict[str, dict[str, Any]] = {}
    if result is None:
        return values, meta
    if not dataclasses.is_dataclass(result):
        raise TypeError(f"result of type {type(result).__name__} is not a dataclass")
    owner = type(result).__name__
    for f in dataclasses.fields(result):
        name, v, m = f.name, getattr(result, f.name), f.metadata
        key = name if (not prefix or name.startswith(prefix)) else prefix + name
        if isinstance(v, np.ndarray | list | tuple):
            dims = declared_dims(owner, name, m)
            if dims is None:
                continue
            arr = _as_vector(v) if len(dims) == 1 else _as_array(v, dims)
            if arr is None:
                raise TypeError(f"{owner}.{name}: a value of shape "
                                f"{np.shape(v) if not isinstance(v, tuple) else 'ragged'} "
                                f"for the declared dims {dims}")
            values[key] = ([float(x) for x in arr.astype(np.float64)] if len(dims) == 1
                           else arr.tolist())
            meta[key] = {"dims": list(dims)}
        elif isinstance(v, bool | np.bool_ | int | float | np.integer | np.floating | str):
            values[key] = _plain(v)
            meta[key] = {"dims": []}
        else:
            continue
        for attr in ("units", "units_model", "long_name"):
            if attr in m:
                meta[key][attr] = str(m[attr])
    return values, meta


def _failure(rec: Record, exc: BaseException) -> Record:
    if isinstance(exc, engine.Unstable):
        rec.status = "unstable"
        rec.reason = f"{exc.reason} at step {exc.step}: {exc.diagnosis}"
    else:
        rec.status = "failed"
        tb = traceback.extract_tb(exc.__traceback__)
        where = f" (at {tb[-1].filename.rsplit(os.sep, 1)[-1]}:{tb[-1].lineno})" if tb else ""
        rec.reason = f"{type(exc).__name__}: {exc}{where}"
    return rec


def _limit_threads() -> None:
    """One Numba thread in a task: cases run side by side (style §3.9)."""
    if numba.get_num_threads() != 1:
        numba.set_num_threads(1)


def run_stage(spec: CaseSpec[ProtocolSettings], stage_id: str) -> Record:
    """Prepare the packing of a case's stage; never raises.

    Returns:
        A 'stage' Record; when ok, ``arrays`` holds ``engine.Packing.to_arrays()`` and
        ``values`` the ``prep_*`` variables.
    """
    _limit_threads()
    rec = Record(stage_id, "stage", "ok", host=socket.gethostname(), pid=os.getpid(),
                 started=_now(), stage_id=stage_id)
    try:
        packing = engine.prepare(spec.box, spec.shape, spec.contact, spec.run, spec.prepare,
                                 spec.seed)
        rec.arrays = packing.to_arrays()
        rec.values, rec.meta = result_variables(packing.info, prefix="prep_")
    except Exception as e:  # every failure is recorded; the study goes on
        _failure(rec, e)
    rec.finished = _now()
    return rec


def structure_variables(packing: Any) -> tuple[dict[str, Any], dict[str, dict]]:
    """P_d, psi6 and grain-axis order of a packing (``analysis.structure``), with metadata."""
    res = analyze_packing(packing)
    values: dict[str, Any] = {}
    meta: dict[str, dict[str, Any]] = {}
    for k, v in res.scalars().items():
        name = STRUCTURE_RENAMED.get(k, k)
        values[name] = _plain(v)
        meta[name] = {"dims": [], **STRUCTURE_ATTRS.get(k, {})}
    return values, meta


def run_case(spec: CaseSpec[ProtocolSettings], case_id: str, stage: Record) -> Record:
    """Run one case on its prepared stage; never raises.

    Args:
        spec: the case.
        case_id: its identity.
        stage: the stage Record (with the packing arrays).

    Returns:
        A 'case' Record with the protocol's result variables, the packing's ``prep_*``
        variables, the structure analysis if asked for, ``run_time`` [s] and ``element_steps``.
    """
    _limit_threads()
    rec = Record(case_id, "case", "ok", host=socket.gethostname(), pid=os.getpid(),
                 started=_now(), stage_id=stage.id)
    if stage.status != "ok":
        rec.values.update(stage.values)
        rec.meta.update(stage.meta)
        rec.status = stage.status
        rec.reason = f"preparation {stage.status}: {stage.reason}"
        rec.finished = _now()
        return rec
    t0 = time.perf_counter()
    try:
        packing = engine.Packing.from_arrays(dict(stage.arrays or {}))
        if spec.structure:
            v, m = structure_variables(packing)
            rec.values.update(v)
            rec.meta.update(m)
        run = spec.protocol.run
        result = None if run is None else run(packing, spec.contact, spec.run, spec.settings)
        v, m = result_variables(result)
        rec.values.update(v)
        rec.meta.update(m)
        # the protocol's own counters (tilt_element_steps, collapse_element_steps)
        rec.values["element_steps"] = float(sum(
            x for k, x in v.items() if k.endswith("element_steps") and isinstance(x, int | float)
        ))
    except Exception as e:  # every failure is recorded; the study goes on
        _failure(rec, e)
    rec.values.update(stage.values)  # the packing's prep_* variables, after the results
    rec.meta.update(stage.meta)
    rec.values["run_time"] = time.perf_counter() - t0
    rec.meta["run_time"] = {"dims": [], "units": "s",
                            "long_name": "wall-clock time of the case's protocol"}
    rec.meta["element_steps"] = {"dims": [], "units": "1",
                                 "long_name": "element-steps of the case's protocol"}
    rec.finished = _now()
    return rec
