"""Is a result sensitive to a parameter? Per-axis effects against the seed-to-seed scatter.

Contract: ``analyze(ds, var)`` takes an archive whose grid has a ``seed`` axis (the replicates)
and, for every other axis, reports

- ``range``: max − min of the seed means along the axis, averaged over the other axes (the
  axis' main-effect profile), and ``worst_range``: the largest such range at fixed values of
  the other axes;
- ``sigma_seed``: the seed-to-seed scatter, the pooled within-cell standard deviation
  sqrt(SS_within / df_within) over all grid points with at least two finite seeds;
- ``F``, ``p``: the main-effect F-test of the axis against that scatter (fixed-effects ANOVA
  with seeds as replicates: F = (SS_axis / (L − 1)) / (SS_within / df_within));
- ``fraction``: the axis' share of the total sum of squares (variance decomposition; the
  rest is split into ``seed`` — the within-cell share — and ``interactions`` — what remains);
- ``S1``, ``ST``: first-order and total Sobol indices of the seed means over the grid
  (uniform weight per grid point; exact for a full grid), and where the grid allows it
  (≥ 20 finite cases, every axis numeric or categorical with ≥ 2 levels) SALib's
  moment-independent delta and its S1 estimate (``SALib.analyze.delta``) on the raw cases.

Verdict rule (``RULE``): an axis is **sensitive** when its main effect is significant
(p < alpha, default 0.05) AND its range exceeds the seed-to-seed scatter (range > sigma_seed);
otherwise **not sensitive**. Without replicates (fewer than two seeds anywhere) the verdict is
'undetermined'. Failed and unstable cases are NaN and leave the analysis; with missing cases the
grid is unbalanced and the decomposition approximate (reported as ``balanced = false``).
"""

from __future__ import annotations

import contextlib
import io
import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    import xarray as xr

RULE = ("sensitive if the axis' main effect is significant against the seed-to-seed scatter "
        "(F-test, p < {alpha:g}) and the range of its seed means exceeds the seed-to-seed "
        "standard deviation; otherwise not sensitive")
SALIB_MIN_CASES = 20
SALIB_RESAMPLES = 20  # bootstrap resamples of the confidence intervals


@dataclass
class AxisEffect:
    """Effect of one axis on one variable (module docstring for each quantity)."""

    var: str
    axis: str
    levels: list[Any]
    profile: list[float]
    range: float
    worst_range: float
    sigma_seed: float
    ratio: float
    F: float
    p: float
    fraction: float
    S1: float
    ST: float
    salib_delta: float = math.nan
    salib_S1: float = math.nan
    verdict: str = ""


@dataclass
class RobustnessReport:
    """Per-axis effects of one variable, the variance decomposition and the rule used."""

    var: str
    units: str
    seed_dim: str
    n_cases: int
    n_finite: int
    sigma_seed: float
    seed_fraction: float
    interaction_fraction: float
    balanced: bool
    rule: str
    salib: str
    effects: list[AxisEffect] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        return _clean(d)

    def __str__(self) -> str:
        """The table ``repose robustness`` prints (``format_report``)."""
        return format_report([self])


def _clean(v: Any) -> Any:
    if isinstance(v, dict):
        return {k: _clean(x) for k, x in v.items()}
    if isinstance(v, list):
        return [_clean(x) for x in v]
    if isinstance(v, float | np.floating):
        return None if not math.isfinite(v) else float(v)
    if isinstance(v, np.generic):
        return v.item()
    return v


def _axes(ds: xr.Dataset, var: str, seed_dim: str) -> list[str]:
    return [str(d) for d in ds[var].dims if d != seed_dim]


def analyze(
    ds: xr.Dataset, var: str = "theta_s", seed_dim: str = "seed", alpha: float = 0.05,
    salib: bool = True,
) -> RobustnessReport:
    """Robustness of ``var`` to every grid axis (see the module docstring).

    Args:
        ds: an archive Dataset (``archive.open_archive``), possibly a selection of one.
        var: a scalar result variable, e.g. 'theta_s' or 'p_d'.
        seed_dim: the replicate axis.
        alpha: significance level of the verdict rule.
        salib: also compute SALib delta indices where the grid allows it.

    Raises:
        ValueError: unknown variable, a variable with non-grid dimensions, or no axis to test.
    """
    from scipy import stats

    if var not in ds.data_vars:
        raise ValueError(f"robustness: variable {var!r} is not in the archive; allowed: "
                         + ", ".join(map(str, ds.data_vars)))
    da = ds[var].astype(np.float64)
    extra = [d for d in da.dims if d not in _grid_dims(ds)]
    if extra:
        raise ValueError(f"robustness: {var} has non-grid dimensions {extra}; allowed: a "
                         "scalar result per case")
    axes = _axes(ds, var, seed_dim)
    if not axes:
        raise ValueError(f"robustness: {var} varies along no axis but {seed_dim!r}; allowed: "
                         "an archive with at least one varied parameter")
    if seed_dim not in da.dims:
        da = da.expand_dims(seed_dim, axis=-1)
    da = da.transpose(*axes, seed_dim)
    y = np.asarray(da.values)  # (L1, …, Lk, n_seed)
    finite = np.isfinite(y)
    n_cell = finite.sum(axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        cell_mean = np.where(n_cell > 0, np.nansum(y, axis=-1) / np.maximum(n_cell, 1), np.nan)
    yv = y[finite]
    n_finite = int(yv.size)
    grand = float(yv.mean()) if n_finite else math.nan
    ss_total = float(np.sum((yv - grand) ** 2)) if n_finite else math.nan
    resid = np.where(finite, y - cell_mean[..., None], 0.0)
    ss_within = float(np.sum(resid**2))
    df_within = int(np.sum(np.maximum(n_cell - 1, 0) * (n_cell > 0)))
    replicated = df_within > 0
    ms_within = ss_within / df_within if replicated else math.nan
    sigma_seed = math.sqrt(ms_within) if replicated else math.nan
    balanced = bool(np.all(n_cell == y.shape[-1]))
    units = str(ds[var].attrs.get("units_model") or ds[var].attrs.get("units", ""))

    report = RobustnessReport(
        var=var, units=units, seed_dim=seed_dim, n_cases=int(y.size), n_finite=n_finite,
        sigma_seed=sigma_seed,
        seed_fraction=ss_within / ss_total if ss_total > 0 else math.nan,
        interaction_fraction=math.nan, balanced=balanced, rule=RULE.format(alpha=alpha),
        salib="",
    )
    with warnings_off():  # all-NaN slices (no finite case at some level) give NaN, silently
        main_total = _effects(ds, axes, y, cell_mean, grand, ms_within, df_within, sigma_seed,
                              ss_total, replicated, alpha, var, report, stats)
    if ss_total > 0:
        report.interaction_fraction = max(0.0, 1.0 - (main_total + ss_within) / ss_total)
    if salib:
        report.salib = _salib(ds, da, axes, seed_dim, report)
    return report


def _effects(ds: xr.Dataset, axes: Sequence[str], y: np.ndarray, cell_mean: np.ndarray,
             grand: float, ms_within: float, df_within: int, sigma_seed: float, ss_total: float,
             replicated: bool, alpha: float, var: str, report: RobustnessReport,
             stats: Any) -> float:
    """Append one AxisEffect per axis to the report; return the sum of main-effect SS."""
    cell_shape = y.shape[:-1]
    var_cells = float(np.nanvar(cell_mean)) if np.isfinite(cell_mean).sum() > 1 else math.nan
    main_total = 0.0
    for k, axis in enumerate(axes):
        other = tuple(i for i in range(len(cell_shape)) if i != k)
        # main-effect profile: mean of every finite case at each level of this axis
        moved = np.moveaxis(y, k, 0).reshape(cell_shape[k], -1)
        fin = np.isfinite(moved)
        n_level = fin.sum(axis=1)
        with np.errstate(invalid="ignore", divide="ignore"):
            level_mean = np.where(n_level > 0, np.nansum(moved, axis=1) / n_level, np.nan)
        ok = n_level > 0
        ss_axis = float(np.sum(n_level[ok] * (level_mean[ok] - grand) ** 2))
        df_axis = int(ok.sum()) - 1
        main_total += ss_axis
        prof_cells = np.nanmean(cell_mean, axis=other) if other else cell_mean
        rng = float(np.nanmax(prof_cells) - np.nanmin(prof_cells)) if ok.sum() > 1 else 0.0
        cm = np.moveaxis(cell_mean, k, 0).reshape(cell_shape[k], -1)
        with np.errstate(invalid="ignore"), warnings_off():
            worst = float(np.nanmax(np.nanmax(cm, axis=0) - np.nanmin(cm, axis=0))) \
                if cm.shape[0] > 1 else 0.0
        if replicated and df_axis > 0 and ms_within > 0:
            f_stat = (ss_axis / df_axis) / ms_within
            p_val = float(stats.f.sf(f_stat, df_axis, df_within))
        elif replicated and df_axis > 0:
            f_stat = math.inf if ss_axis > 0 else math.nan
            p_val = 0.0 if ss_axis > 0 else 1.0
        else:
            f_stat, p_val = math.nan, math.nan
        # Sobol indices of the seed means over the grid (uniform weight per point)
        with np.errstate(invalid="ignore"), warnings_off():
            cond = np.nanmean(cell_mean, axis=other) if other else cell_mean
            s1 = float(np.nanvar(cond) / var_cells) if var_cells > 0 else math.nan
            st = float(np.nanmean(np.nanvar(cell_mean, axis=k)) / var_cells) \
                if var_cells > 0 else math.nan
        ratio = rng / sigma_seed if replicated and sigma_seed > 0 else math.nan
        if ok.sum() < 2:  # one level with data: no effect can be seen, none is denied
            verdict = f"no verdict ({int(ok.sum())} of {cell_shape[k]} levels with data)"
        elif not replicated:
            verdict = "undetermined (no seed replicates)"
        elif p_val < alpha and rng > sigma_seed:
            verdict = "sensitive"
        else:
            verdict = "not sensitive"
        coord = ds[axis].values.tolist() if axis in ds.coords else list(range(cell_shape[k]))
        report.effects.append(AxisEffect(
            var=var, axis=axis, levels=coord,
            profile=[float(v) for v in np.asarray(prof_cells).ravel()], range=rng,
            worst_range=worst, sigma_seed=sigma_seed, ratio=ratio, F=float(f_stat), p=p_val,
            fraction=ss_axis / ss_total if ss_total > 0 else math.nan, S1=s1, ST=st,
            verdict=verdict,
        ))
    return main_total


@contextlib.contextmanager
def warnings_off(category: type[Warning] = RuntimeWarning) -> Any:
    """Silence warnings of one category (all-NaN slices; SALib's bin-merge notices)."""
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", category)
        yield


def _grid_dims(ds: xr.Dataset) -> list[str]:
    dims = str(ds.attrs.get("dimensions_varied", "")).split()
    return dims or [str(d) for d in ds.dims]


def _salib(ds: xr.Dataset, da: Any, axes: Sequence[str], seed_dim: str,
           report: RobustnessReport) -> str:
    """SALib delta/S1 on the raw cases; returns '' or why it was not computed."""
    levels = [np.asarray(ds[a].values) if a in ds.coords else np.arange(da.sizes[a])
              for a in axes]
    if any(len(v) < 2 for v in levels):
        return "not computed: an axis with a single level"
    grids = np.meshgrid(*[np.arange(len(v)) for v in levels], np.arange(da.sizes[seed_dim]),
                        indexing="ij")
    y = np.asarray(da.values).ravel()
    ok = np.isfinite(y)
    if ok.sum() < SALIB_MIN_CASES:
        return f"not computed: {int(ok.sum())} finite cases (needs >= {SALIB_MIN_CASES})"
    cols = []
    for k, v in enumerate(levels):
        idx = grids[k].ravel()
        if v.dtype.kind in "fiu":
            cols.append(v.astype(np.float64)[idx])
        else:  # categorical axis: its level index
            cols.append(idx.astype(np.float64))
    x = np.stack(cols, axis=1)[ok]
    if np.ptp(y[ok]) == 0:
        return "not computed: the variable is constant"
    from SALib.analyze import delta

    problem = {"num_vars": len(axes), "names": list(axes),
               "bounds": [[float(c.min()), float(c.max()) if c.max() > c.min() else
                           float(c.min()) + 1.0] for c in x.T]}
    import warnings

    buf = io.StringIO()
    try:
        # SALib resets the warning filters itself ("once"), so record its notices instead
        with contextlib.redirect_stdout(buf), contextlib.redirect_stderr(buf), \
                warnings.catch_warnings(record=True) as notes:
            res = delta.analyze(problem, x, y[ok], num_resamples=SALIB_RESAMPLES, seed=1)
    except Exception as e:  # SALib refuses some designs (too few samples per bin)
        return f"not computed: SALib delta failed ({type(e).__name__}: {e})"
    bias = [str(n.message) for n in notes if "Bias" in str(n.message)]
    key = "delta" if "delta" in res else "delta_raw"
    for k, eff in enumerate(report.effects):
        eff.salib_delta = float(res[key][k])
        eff.salib_S1 = float(res["S1"][k])
    text = f"SALib delta.analyze on {int(ok.sum())} cases ({key}, S1)"
    if bias:
        text += f"; SALib warns of dataset bias for {len(bias)} axes (a grid is not a random "
        text += "sample: read delta as indicative)"
    return text


def format_report(reports: Sequence[RobustnessReport]) -> str:
    """Aligned text tables, one per variable, with the rule stated."""
    lines: list[str] = []
    for r in reports:
        u = f" [{r.units}]" if r.units else ""
        lines.append(f"{r.var}{u}: {r.n_finite} of {r.n_cases} cases finite; seed-to-seed "
                     f"scatter sigma_seed = {_f(r.sigma_seed)}{u}"
                     + ("" if r.balanced else " (unbalanced grid: decomposition approximate)"))
        lines.append(f"  variance decomposition: seed {_pct(r.seed_fraction)}, interactions "
                     f"{_pct(r.interaction_fraction)}, main effects below")
        head = ["axis", "levels", "range", "worst", "range/sigma", "F", "p", "share", "S1",
                "ST", "delta", "verdict"]
        rows = [[e.axis, str(len(e.levels)), _f(e.range), _f(e.worst_range), _f(e.ratio),
                 _f(e.F), _f(e.p), _pct(e.fraction), _f(e.S1), _f(e.ST), _f(e.salib_delta),
                 e.verdict] for e in r.effects]
        width = [max(len(h), *(len(x[i]) for x in rows)) for i, h in enumerate(head)]
        lines.append("  " + "  ".join(h.rjust(w) for h, w in zip(head, width, strict=True)))
        for x in rows:
            lines.append("  " + "  ".join(v.rjust(w) for v, w in zip(x, width, strict=True)))
        if r.salib:
            lines.append(f"  {r.salib}")
        lines.append(f"  rule: {r.rule}")
        lines.append("")
    return "\n".join(lines)


def _f(v: float) -> str:
    return "nan" if v is None or not math.isfinite(v) else f"{v:.4g}"


def _pct(v: float) -> str:
    return "nan" if v is None or not math.isfinite(v) else f"{100 * v:.1f}%"
