"""Is one level of an axis above the others? The test behind "dimers have the largest Θs".

Contract: ``ordering(ds, var, axis, seed_dim)`` compares, within every combination of the other
grid axes, the seed samples of ``var`` at each pair of levels of ``axis`` with a one-sided
Mann–Whitney U test (scipy.stats.mannwhitneyu, exact for small samples, no normality assumed)
and returns one row per (other-axes cell, level a, level b): medians, means, spreads, sample
sizes and the p-value of "a > b". The stated rule: a is above b *with confidence* when
p < ``alpha`` (0.01 by default, Bonferroni-corrected for the pairs compared in one cell);
``largest`` names the level that is above every other one with confidence, or None.
Failed cases (NaN) are left out of the samples.

Piles that held to the tilt's ``max_angle`` (``theta_s`` with ``found = 0`` in an ok case: no
avalanche below it) are not left out: their Θs is larger than every Θs found, since a found one
is at most ``max_angle``; in the rank test they count as +inf, tied among themselves (right
censoring at one angle, which a rank test takes exactly). Means and spreads are of the found
values; ``held_a``/``held_b`` count the others.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from ..archive.query import QueryError, variable

if TYPE_CHECKING:
    import xarray as xr


@dataclass(frozen=True)
class Comparison:
    """One pairwise comparison of seed samples (a versus b) within one cell of the other axes."""

    cell: dict[str, Any]
    a: Any
    b: Any
    n_a: int
    n_b: int
    mean_a: float
    mean_b: float
    std_a: float
    std_b: float
    p_greater: float
    confident: bool
    held_a: int = 0
    held_b: int = 0


def _sample(da: Any) -> np.ndarray:
    """The seeds' values with data: found ones and +inf for the piles that held (NaN out)."""
    v = np.asarray(da.values, dtype=np.float64).ravel()
    return v[~np.isnan(v)]


def _with_held(ds: xr.Dataset, da: Any, var: str) -> Any:
    """``da`` with +inf where an ok tilt found no avalanche below max_angle (module docstring);
    unchanged for other variables or archives without ``found``."""
    if var != "theta_s" or "found" not in ds or "status" not in ds:
        return da
    held = (ds["found"] == 0) & (ds["status"] == "ok")
    return da.where(~held.broadcast_like(da).transpose(*da.dims), np.inf)


def ordering(ds: xr.Dataset, var: str = "theta_s", axis: str = "aspect", seed_dim: str = "seed",
             alpha: float = 0.01) -> tuple[list[Comparison], dict[str, Any]]:
    """Pairwise one-sided comparisons of ``var`` between the levels of ``axis``.

    Args:
        ds: a study archive (xarray Dataset) with dimensions including ``axis`` and ``seed_dim``.
        var: result variable, e.g. 'theta_s' [degree].
        axis: the dimension whose levels are compared, e.g. 'aspect'.
        seed_dim: the dimension of repetitions.
        alpha: family-wise significance level per cell (Bonferroni over its pairs).

    Returns:
        (comparisons, largest): every comparison, and per cell (as a string key) the level that
        is above every other level with confidence, or None.
    """
    from scipy.stats import mannwhitneyu

    da = _with_held(ds, variable(ds, var, (axis, seed_dim), "ordering"), var)
    others = [d for d in da.dims if d not in (axis, seed_dim)]
    levels = list(da[axis].values.tolist())
    counts = ~np.isnan(np.asarray(da.values, dtype=np.float64))
    per_level = np.moveaxis(counts, da.dims.index(axis), 0)
    with_data = [lv for lv, c in zip(levels, per_level, strict=True) if int(c.sum()) >= 2]
    if len(with_data) < 2:
        raise QueryError(
            f"{axis} has {len(with_data)} level(s) with at least two "
            f"{var} values ({', '.join(map(str, with_data)) or 'none'}); a verdict needs two")
    n_pairs = len(levels) * (len(levels) - 1)
    level_alpha = alpha / max(1, n_pairs)
    out: list[Comparison] = []
    largest: dict[str, Any] = {}
    for idx in itertools.product(*[range(da.sizes[d]) for d in others]):
        sel = dict(zip(others, idx, strict=True))
        cell = {d: da[d].values[i].item() for d, i in sel.items()}
        sub = da.isel(sel)
        samples = {lv: _sample(sub.sel({axis: lv})) for lv in levels}
        above: dict[Any, set] = {lv: set() for lv in levels}
        for a, b in itertools.permutations(levels, 2):
            xa, xb = samples[a], samples[b]
            if xa.size < 2 or xb.size < 2:
                p = math.nan
            else:
                p = float(mannwhitneyu(xa, xb, alternative="greater").pvalue)
            conf = bool(p < level_alpha)
            if conf:
                above[a].add(b)
            fa, fb = xa[np.isfinite(xa)], xb[np.isfinite(xb)]
            out.append(Comparison(
                cell=cell, a=a, b=b, n_a=int(xa.size), n_b=int(xb.size),
                mean_a=float(fa.mean()) if fa.size else math.nan,
                mean_b=float(fb.mean()) if fb.size else math.nan,
                std_a=float(fa.std(ddof=1)) if fa.size > 1 else math.nan,
                std_b=float(fb.std(ddof=1)) if fb.size > 1 else math.nan,
                p_greater=p, confident=conf, held_a=int(xa.size - fa.size),
                held_b=int(xb.size - fb.size),
            ))
        top = [lv for lv in levels if len(above[lv]) == len(levels) - 1]
        largest[", ".join(f"{k}={v}" for k, v in cell.items()) or "all"] = top[0] if top else None
    return out, largest


def _rank(c: Comparison, b: bool = False) -> tuple[float, float]:
    """Which side is larger, for printing a pair once: the share that held, then the mean."""
    held, n, mean = (c.held_b, c.n_b, c.mean_b) if b else (c.held_a, c.n_a, c.mean_a)
    return held / max(n, 1), mean if math.isfinite(mean) else math.inf


def _mean(mean: float, std: float, held: int) -> str:
    """'mean±std' of the found values, and how many held (> max_angle), 16+ wide."""
    text = f"{mean:>8.4g}±{std:<7.3g}" if math.isfinite(mean) else f"{'-':>8} {'':<7}"
    return text + (f" +{held} held" if held else "")


def format_ordering(comparisons: list[Comparison], largest: dict[str, Any], var: str,
                    axis: str) -> str:
    """A plain-text table of the comparisons and the verdict per cell."""
    lines = [f"{var}: is {axis}=a above {axis}=b? one-sided Mann-Whitney U over seeds"]
    if any(c.held_a or c.held_b for c in comparisons):
        lines.append("(+k held: piles with no avalanche below the tilt's max_angle, ranked "
                     "above every found value)")
    lines.append(f"{'cell':<28} {'a':>6} {'b':>6} {'mean_a±std':>16} {'mean_b±std':>16} "
                 f"{'n':>5} {'p(a>b)':>9}  confident")
    for c in comparisons:
        cell = ", ".join(f"{k}={v}" for k, v in c.cell.items()) or "all"
        if c.n_a < 2 or c.n_b < 2:
            if repr(c.a) < repr(c.b):  # once per pair
                lines.append(f"{cell:<28} {c.a!s:>6} {c.b!s:>6}  not compared: {c.n_a} and "
                             f"{c.n_b} seeds with data (2 each needed)")
            continue
        if _rank(c) <= _rank(c, b=True) and not c.confident:
            continue  # print each pair once, in the direction of the larger values
        lines.append(
            # significant digits, not decimals: flow measures per element are ~1e-4
            f"{cell:<28} {c.a!s:>6} {c.b!s:>6} {_mean(c.mean_a, c.std_a, c.held_a)} "
            f"{_mean(c.mean_b, c.std_b, c.held_b)} {c.n_a:>2}/{c.n_b:<2} {c.p_greater:>9.2g}  "
            f"{'yes' if c.confident else 'no'}"
        )
    short = {", ".join(f"{k}={v}" for k, v in c.cell.items()) or "all"
             for c in comparisons if c.n_a < 2 or c.n_b < 2}
    lines.append("largest with confidence: " + "; ".join(
        f"{k}: {v if v is not None else 'not judged (a level has < 2 seeds with data)'}"
        if k in short and v is None else f"{k}: {'none' if v is None else v}"
        for k, v in largest.items()))
    return "\n".join(lines)
