"""A result against reference values per level of an axis: the paper's Table I beside ours.

Contract: ``against_reference(ds, var, axis, reference)`` gives, within every combination of
the other grid axes, for each level of ``axis`` that has a reference value: the mean and spread
over seeds and whether the reference lies within one standard deviation of the mean (the stated
rule for "reproduces the value within the seed scatter"; with a deterministic result, std = 0,
only an exact match counts). NaN cases (failed, no event) are left out.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from ..archive.query import variable

if TYPE_CHECKING:
    import xarray as xr

# Olson et al., Table I, simulation column (SPEC §4): Theta_s [degree] and P_d [1] per aspect
PAPER_TABLE1: dict[str, dict[int, float]] = {
    "theta_s": {1: 27.0, 2: 40.0, 3: 16.0},
    "p_d": {1: 0.0, 2: 0.03, 3: 0.30},
    "p_d_bulk": {1: 0.0, 2: 0.03, 3: 0.30},
}


@dataclass(frozen=True)
class ReferenceRow:
    """One level of one cell against its reference value."""

    cell: dict[str, Any]
    level: Any
    n: int
    mean: float
    std: float
    reference: float
    within: bool


def against_reference(ds: xr.Dataset, var: str, axis: str, reference: dict[Any, float],
                      key: str | None = None, seed_dim: str = "seed") -> list[ReferenceRow]:
    """Mean ± std over seeds of ``var`` per level of ``axis`` beside ``reference[level]``.

    ``key`` names the coordinate along ``axis`` whose values index ``reference`` (default: the
    axis itself; e.g. key 'aspect' on a zipped 'shape' axis)."""
    da = variable(ds, var, (axis, seed_dim), "reference")
    others = [str(d) for d in da.dims if d not in (axis, seed_dim)]
    rows: list[ReferenceRow] = []
    for idx in itertools.product(*[range(da.sizes[d]) for d in others]):
        sel = dict(zip(others, idx, strict=True))
        cell = {d: da[d].values[i].item() for d, i in sel.items()}
        sub = da.isel(sel)
        keys = da[key or axis].values.tolist()
        if len(keys) != da.sizes[axis]:
            raise ValueError(f"reference: key {key!r} is not a coordinate along {axis!r}")
        for k, level in enumerate(keys):
            if level not in reference:
                continue
            v = np.asarray(sub.isel({axis: k}).values, dtype=np.float64).ravel()
            v = v[np.isfinite(v)]
            mean = float(v.mean()) if v.size else math.nan
            std = float(v.std(ddof=1)) if v.size > 1 else math.nan
            ref = float(reference[level])
            within = bool(v.size > 1 and abs(mean - ref) <= std)
            rows.append(ReferenceRow(cell, level, int(v.size), mean, std, ref, within))
    return rows


def format_reference(rows: list[ReferenceRow], var: str, axis: str) -> str:
    """Plain-text table of the rows."""
    lines = [f"{var} against the reference per {axis}: within = |mean - reference| <= std"]
    lines.append(f"{'cell':<34} {axis:>7} {'n':>3} {'mean±std':>16} {'reference':>10}  within")
    for r in rows:
        cell = ", ".join(f"{k}={v}" for k, v in r.cell.items()) or "all"
        if r.n == 0:  # every case of the cell missing or failed: nothing to compare
            lines.append(f"{cell:<34} {r.level!s:>7} {r.n:>3} {'no data':>16} "
                         f"{r.reference:>10.3g}  not judged (no case with a value)")
            continue
        spread = f"{r.mean:>8.3g}±{r.std:<7.3g}" if r.n > 1 else f"{r.mean:>8.3g} (n=1) "
        verdict = ("yes" if r.within else "no") if r.n > 1 else "not judged (one seed)"
        lines.append(f"{cell:<34} {r.level!s:>7} {r.n:>3} {spread:>16} "
                     f"{r.reference:>10.3g}  {verdict}")
    return "\n".join(lines)
