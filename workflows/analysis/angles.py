"""The dynamic against the static angle of repose, pile by pile: Θr after a collapse, Θs by tilting.

Contract: ``paired_angles(dynamic, static)`` lays a collapse archive's final slope (``slope_deg``,
Θr) beside a tilt archive's Θs (``theta_s``) on the grid cells the two share (same axes and
values: a collapse study and a tilt study of the same packings, e.g. studies/collapse.toml and
studies/collapse_theta_s.toml, whose cases share their stage), and tests per cell over the seeds
"Θr < Θs" (what experiments find) with a one-sided Wilcoxon signed-rank test on the paired
differences (scipy.stats.wilcoxon, exact for small samples), and the opposite direction; with
``pool`` other axes (the preparations) are pooled with the seeds. The smallest p of n pairs is
2^-n (0.016 for 6): a verdict per cell of a few seeds needs the pooled test. A pile that held
to the tilt's largest angle has no Θs; its last held angle (``theta_stable``, where ``found`` =
0) is taken as a lower bound, which can only weaken the test of Θr < Θs, and is counted
(``n_held``).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..archive.query import QueryError, variable


@dataclass(frozen=True)
class AnglePair:
    """Θr and Θs of the piles of one grid cell (the seeds), and the test of Θr < Θs.

    Attributes:
        cell: the cell's coordinates (every shared axis but the seeds).
        n: piles with both angles.
        n_held: of them, piles that held to the tilt's largest angle (Θs a lower bound).
        mean_r, std_r: Θr over the piles [degree].
        mean_s, std_s: Θs over the piles [degree].
        mean_diff, std_diff: Θr - Θs over the piles [degree].
        below: fraction of the piles with Θr < Θs.
        p_less: one-sided Wilcoxon signed-rank p of "Θr < Θs" (nan with fewer than 2 pairs).
        p_greater: the same of "Θr > Θs" (what the model may do instead).
    """

    cell: dict[str, Any]
    n: int
    n_held: int
    mean_r: float
    std_r: float
    mean_s: float
    std_s: float
    mean_diff: float
    std_diff: float
    below: float
    p_less: float
    p_greater: float


def _std(x: np.ndarray) -> float:
    return float(x.std(ddof=1)) if x.size > 1 else math.nan


def static_angles(static: Any, var_s: str = "theta_s") -> tuple[Any, Any]:
    """Θs of a tilt archive with the held piles' last held angle in place of nan, and a mask of
    those (False where the tilt found Θs)."""
    theta = variable(static, var_s, (), "angles")
    if "found" in static and "theta_stable" in static:
        held = (static["found"] == 0) & static["theta_stable"].notnull()
        return theta.where(~held, static["theta_stable"]), held
    return theta, theta.isnull() & False


def paired_angles(dynamic: Any, static: Any, var_r: str = "slope_deg",
                  var_s: str = "theta_s", seed_dim: str = "seed",
                  pool: tuple[str, ...] = ()) -> list[AnglePair]:
    """Θr of ``dynamic`` against Θs of ``static`` per cell of their shared grid (module
    docstring); the axes in ``pool`` are pooled with the seeds (e.g. the preparations, for a
    verdict per grain shape over every pile).

    Raises:
        QueryError: a variable is missing, or the archives share no cell or no seed axis.
    """
    import xarray as xr
    from scipy.stats import wilcoxon

    try:
        r = variable(dynamic, var_r, (seed_dim,), "angles")
        s, held = static_angles(static, var_s)
        variable(static, var_s, (seed_dim,), "angles")
    except ValueError as e:
        raise QueryError(str(e)) from None
    r, s, held = xr.align(r, s, held, join="inner")
    if r.size == 0:
        raise QueryError("angles: the two archives share no grid cell (the same axes and values "
                         f"are needed); dynamic: {dict(dynamic.sizes)}, static: "
                         f"{dict(static.sizes)}")
    samples = (seed_dim, *pool)
    others = [str(d) for d in r.dims if d not in samples]
    out: list[AnglePair] = []
    for idx in itertools.product(*[range(r.sizes[d]) for d in others]):
        sel = dict(zip(others, idx, strict=True))
        cell = _cell(r, sel)
        a = np.asarray(r.isel(sel).values, dtype=np.float64).ravel()
        b = np.asarray(s.isel(sel).values, dtype=np.float64).ravel()
        h = np.asarray(held.isel(sel).values, dtype=bool).ravel()
        ok = np.isfinite(a) & np.isfinite(b)
        a, b, h = a[ok], b[ok], h[ok]
        d = a - b
        p = q = math.nan
        if d.size >= 2 and np.any(d != 0):
            p = float(wilcoxon(d, alternative="less").pvalue)
            q = float(wilcoxon(d, alternative="greater").pvalue)
        out.append(AnglePair(
            cell=cell, n=int(d.size), n_held=int(h.sum()),
            mean_r=float(a.mean()) if a.size else math.nan, std_r=_std(a),
            mean_s=float(b.mean()) if b.size else math.nan, std_s=_std(b),
            mean_diff=float(d.mean()) if d.size else math.nan, std_diff=_std(d),
            below=float(np.mean(d < 0)) if d.size else math.nan, p_less=p, p_greater=q,
        ))
    return out


def _cell(da: Any, sel: dict[str, int]) -> dict[str, Any]:
    """The coordinates of one cell: each dimension's value, and the values of the coordinates
    along it (a zipped axis: its index, and the parameters it zips)."""
    out: dict[str, Any] = {}
    for d, i in sel.items():
        zipped = {str(name): c.values[i].item() for name, c in da.coords.items()
                  if name != d and c.dims == (d,)}
        out.update(zipped or {d: da[d].values[i].item()})
    return out


def format_angles(pairs: list[AnglePair], alpha: float = 0.01) -> str:
    """A plain-text table of ``paired_angles``; 'yes' where p < alpha / (number of cells)."""
    level = alpha / max(1, len(pairs))
    lines = ["Theta_r (collapse, final flank slope) against Theta_s (tilt) of the same piles; "
             "one-sided Wilcoxon signed-rank test of Theta_r < Theta_s over seeds",
             f"(confident: p < {alpha:g} / {len(pairs)} cells = {level:.2g}; held: piles that "
             "held to the tilt's largest angle, Theta_s = its last held angle, a lower bound)",
             f"{'cell':<44} {'n':>3} {'held':>4} {'Theta_r':>13} {'Theta_s':>13} "
             f"{'r - s':>13} {'r<s':>5} {'p(r<s)':>9} {'p(r>s)':>9}  r<s confident"]
    for c in pairs:
        cell = ", ".join(f"{k}={v}" for k, v in c.cell.items()) or "all"
        lines.append(
            f"{cell:<44} {c.n:>3} {c.n_held:>4} {c.mean_r:>6.2f}±{c.std_r:<6.2f} "
            f"{c.mean_s:>6.2f}±{c.std_s:<6.2f} {c.mean_diff:>6.2f}±{c.std_diff:<6.2f} "
            f"{c.below:>5.2f} {c.p_less:>9.2g} {c.p_greater:>9.2g}  "
            f"{'yes' if c.p_less < level else 'no'}")
    return "\n".join(lines)
