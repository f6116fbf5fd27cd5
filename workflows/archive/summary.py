"""What an archive holds (``repose info``) and what a store holds (``repose ls``), as text.

Contract: ``describe_archive(ds, path)`` reads only the Dataset (no engine, no store): the
study, its axes and their values, the cases by status with the first reasons of those not ok,
the result variables with their units, and the provenance attributes. ``describe_store(root)``
reads the store's case records and packing files (without unpacking the packings): one row
per (study, protocol, code version) with its cases by status, then the packings and the sizes
on disk. Neither writes anything.
"""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..execution.records import STATUSES, Record
from ..execution.store import Store
from .dataset import ARCHIVE_STATUSES
from .query import QueryError, format_frame

if TYPE_CHECKING:
    import xarray as xr

# `repose ls`: records of lost tasks that older versions stored as failed (computed again)
LOST = "lost (to run again)"
PROVENANCE = ("code_version", "code_commit", "host", "platform", "started", "finished",
              "command", "study_file", "study_overrides")


def _size(n: float) -> str:
    for unit in ("B", "kB", "MB", "GB"):
        if n < 1000 or unit == "GB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1000
    return f"{n:.1f} GB"  # pragma: no cover - the loop returns


def _values(v: Any, limit: int = 12) -> str:
    items = [str(x) for x in np.asarray(v).ravel()]
    if len(items) > limit:
        items = [*items[: limit - 2], "…", items[-1]]
    return ", ".join(items)


def describe_archive(ds: xr.Dataset, path: str | Path) -> str:
    """The text of ``repose info`` (see the module docstring)."""
    a = ds.attrs
    lines = [f"{path}: study '{a.get('study_name', '?')}', protocol "
             f"{a.get('study_protocol', '?')}"]
    if a.get("study_description"):
        lines.append(f"  {a['study_description']}")
    dims = [d for d in str(a.get("dimensions_varied", "")).split() if d]
    lines.append("axes:" if dims else "axes: none (one case)")
    for d in dims:
        members = [c for c in ds.coords if ds[c].dims == (d,) and c != d]
        unit = ds[d].attrs.get("units_model") or ds[d].attrs.get("units", "")
        unit = f" [{unit}]" if unit and unit != "1" else ""
        lines.append(f"  {d} ({ds.sizes[d]}){unit}: {_values(ds[d].values)}")
        for m in members:
            lines.append(f"    {m}: {_values(ds[m].values)}")
    status = np.asarray(ds["status"].values).ravel().astype(str) if "status" in ds else (
        np.array([], dtype=str))
    counts = Counter(status.tolist())
    lines.append(f"cases: {status.size}: " + ", ".join(f"{counts.get(s, 0)} {s}"
                                                     for s in ARCHIVE_STATUSES))
    if "status_reason" in ds and status.size:
        reasons = np.asarray(ds["status_reason"].values).ravel().astype(str)
        bad = [i for i, s in enumerate(status) if s in ("failed", "unstable")]
        for i in bad[:5]:
            point = np.unravel_index(i, ds["status"].shape)
            where = ", ".join(f"{d}={ds[d].values[k]}" for d, k in
                              zip(ds["status"].dims, point, strict=True))
            lines.append(f"  {status[i]} at {where}: {reasons[i]}")
        if len(bad) > 5:
            lines.append(f"  … and {len(bad) - 5} more (repose query … status_reason)")
    results = [v for v in ds.data_vars if v not in ("status", "status_reason", "case_id",
                                                    "stage_id")]
    lines.append(f"variables: {len(results)}")
    for v in results:
        extra = [str(d) for d in ds[v].dims if d not in dims]
        unit = ds[v].attrs.get("units_model") or ds[v].attrs.get("units")
        lines.append(f"  {v}{'(' + ', '.join(extra) + ')' if extra else ''}"
                     f"{' [' + unit + ']' if unit else ''}: {ds[v].attrs.get('long_name', '')}")
    lines.append("provenance:")
    for k in PROVENANCE:
        if a.get(k):
            lines.append(f"  {k}: {a[k]}")
    versions = [f"{k[len('version_'):]} {v}" for k, v in a.items() if k.startswith("version_")]
    if versions:
        lines.append("  versions: " + ", ".join(versions))
    return "\n".join(lines) + "\n"


def describe_store(root: str | Path) -> str:
    """The text of ``repose ls`` (see the module docstring).

    Raises:
        QueryError: ``root`` is not a store (no ``cases`` directory).
    """
    import pandas as pd

    root = Path(root)
    store = Store.at(root)
    if not store.exists():
        raise QueryError(f"{root}: not a store (no cases/ directory); allowed: the store of a "
                         "run, by default <archive dir>/store")
    rows = []
    case_bytes = 0
    stages: set[str] = set()
    unreadable = 0
    for f in store.record_files():
        case_bytes += f.stat().st_size
        try:
            d = json.loads(f.read_text(encoding="utf-8"))
        except (OSError, json.JSONDecodeError):
            unreadable += 1
            continue
        params = d.get("params") or {}
        stages.add(str(d.get("stage_id", "")))
        status = d.get("status", "?")
        if status == "failed" and isinstance(d, dict) and not Record.from_dict(d).is_result():
            status = LOST  # an older version's record of a lost task: the next run computes it
        rows.append({"study": params.get("study.name", "?"),
                     "protocol": params.get("study.protocol", "?"),
                     "code": d.get("code", "?"), "status": status,
                     "finished": d.get("finished", ""), "bytes": f.stat().st_size})
    packs = store.packing_files()
    pack_bytes = sum(p.stat().st_size for p in packs)
    lines = [f"{root}: {len(rows)} cases ({_size(case_bytes)}), {len(packs)} packings "
             f"({_size(pack_bytes)})"]
    if unreadable:
        lines.append(f"  {unreadable} case files could not be read")
    if rows:
        df = pd.DataFrame(rows)
        table: list[dict[str, Any]] = []
        for (study, protocol, code), g in df.groupby(["study", "protocol", "code"], sort=True):
            n = g["status"].value_counts()
            table.append({"study": study, "protocol": protocol, "cases": len(g),
                          **{s: int(n.get(s, 0)) for s in STATUSES},
                          **({LOST: int(n[LOST])} if LOST in n else {}),
                          "size": _size(float(g["bytes"].sum())),
                          "last finished": str(g["finished"].max())[:19],
                          "code version": code})
        lines.append(format_frame(pd.DataFrame(table)).rstrip("\n"))
    used = sum(1 for p in packs if p.stem in stages)
    lines.append(f"packings: {len(packs)}, {used} used by the cases above, "
                 f"{len(packs) - used} by none (from cases since replaced or another code)")
    return "\n".join(lines) + "\n"
