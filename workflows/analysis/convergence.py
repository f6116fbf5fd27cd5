"""Does a result converge along a refinement axis? The test behind "Θs converges as the tilt gets
slower" (issue 7: a definition of Θs is chosen once, from convergence).

Contract: ``convergence(ds, var, axis, chain, seed_dim)`` takes the levels of ``axis`` listed in
``chain`` (coarse to fine, e.g. steps of 1°, 0.5°, 0.25°, 0.125° of one tilt axis) and, within
every combination of the other grid axes, compares the *same seeds* (the same prepared piles) at
consecutive levels: the mean and spread over seeds per level, and per consecutive pair the median
and largest ``|paired difference|``. The stated rule: ``var`` has converged along the chain in a
cell when the largest ``|difference|`` of the last pair is at most ``tol`` (for quasi-static steps
the natural tolerance is the coarser step: both runs then lie in [Θ*, Θ* + Δ] of a
path-independent threshold Θ*). Cases with NaN (failed, or no event before the tilt limit) are
left out of a pair.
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


@dataclass(frozen=True)
class ChainCell:
    """One cell of the other axes: ``var`` along the chain, seed by seed."""

    cell: dict[str, Any]
    levels: list[Any]
    mean: list[float]
    std: list[float]
    median_step_change: list[float]  # per consecutive pair, median |paired difference|
    max_step_change: list[float]  # per consecutive pair, largest |paired difference|
    converged: bool


def convergence(ds: xr.Dataset, var: str, axis: str, chain: list[int], tol: float,
                seed_dim: str = "seed") -> list[ChainCell]:
    """Paired change of ``var`` between consecutive levels (indices ``chain``) of ``axis``.

    Args:
        ds: a study archive with dimensions including ``axis`` and ``seed_dim``.
        var: e.g. 'theta_s' or 'theta_moving' [degree].
        axis: the refinement dimension (e.g. the zipped 'tilt' axis).
        chain: level indices along ``axis``, coarse to fine (at least two).
        tol: the largest ``|difference|`` of the last pair that counts as converged [var's unit].
    """
    da = variable(ds, var, (axis, seed_dim), "convergence")
    n = da.sizes[axis]
    if len(chain) < 2 or any(not 0 <= i < n for i in chain):
        raise ValueError(f"convergence: chain = {chain}; allowed: >= 2 level indices in [0, {n})")
    others = [str(d) for d in da.dims if d not in (axis, seed_dim)]
    out: list[ChainCell] = []
    for idx in itertools.product(*[range(da.sizes[d]) for d in others]):
        sel = dict(zip(others, idx, strict=True))
        sub = da.isel(sel).transpose(axis, seed_dim)
        vals = np.asarray(sub.values, dtype=np.float64)[chain]  # (levels, seeds)
        mean = [float(np.nanmean(v)) if np.isfinite(v).any() else math.nan for v in vals]
        std = [float(np.nanstd(v, ddof=1)) if np.isfinite(v).sum() > 1 else math.nan
               for v in vals]
        med, top = [], []
        for a, b in itertools.pairwise(vals):
            d = np.abs(a - b)
            d = d[np.isfinite(d)]
            med.append(float(np.median(d)) if d.size else math.nan)
            top.append(float(d.max()) if d.size else math.nan)
        out.append(ChainCell(
            cell={d: da[d].values[i].item() for d, i in sel.items()},
            levels=[i for i in chain], mean=mean, std=std, median_step_change=med,
            max_step_change=top, converged=bool(top[-1] <= tol),
        ))
    return out


def level_label(ds: xr.Dataset, axis: str, i: int) -> str:
    """A short label of level i of ``axis`` from its coordinates (zip members included)."""
    parts = []
    for name, c in ds.coords.items():
        if c.dims == (axis,) and name != axis:
            v = c.values[i].item()
            parts.append(f"{name}={v:g}" if isinstance(v, float) else f"{name}={v}")
    return ",".join(parts) or f"{axis}={ds[axis].values[i].item()}"


def format_convergence(cells: list[ChainCell], ds: xr.Dataset, var: str, axis: str,
                       tol: float) -> str:
    """Plain-text table: per cell, mean ± std per level and the paired changes between levels."""
    chain = cells[0].levels if cells else []
    lines = [f"{var} along {axis}: levels (coarse to fine)"]
    for k, i in enumerate(chain):
        lines.append(f"  L{k}: {level_label(ds, axis, i)}")
    lines.append(f"converged: largest |paired change| of the last pair <= {tol:g}")
    head = " ".join(f"{'L' + str(k):>13}" for k in range(len(chain)))
    pairs = " ".join(f"{f'|L{k}-L{k + 1}|':>13}" for k in range(len(chain) - 1))
    lines.append(f"{'cell':<28} {head} {pairs}  converged")
    for c in cells:
        cell = ", ".join(f"{k}={v}" for k, v in c.cell.items()) or "all"
        lv = " ".join(f"{m:>7.2f}±{s:<5.2f}" for m, s in zip(c.mean, c.std, strict=True))
        ch = " ".join(f"{md:>6.2f}/{mx:<6.2f}" for md, mx in
                      zip(c.median_step_change, c.max_step_change, strict=True))
        lines.append(f"{cell:<28} {lv} {ch}  {'yes' if c.converged else 'no'}")
    lines.append("(mean±std over seeds per level; changes as median/max over seeds)")
    return "\n".join(lines)
