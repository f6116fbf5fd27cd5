"""Figures of an archive: Θs phase diagrams and Θs against one axis (matplotlib, lazily).

Contract: each function takes an archive Dataset (or a selection of one), reduces the seed axis
itself (mean, and the standard deviation as the spread, ddof = 1) and draws into ``ax`` (a new
figure when None), returning the Axes (freud style). Every axis other than the ones drawn and
the seed axis must have been reduced or selected first (``query.select``/``query.reduce``), or
the function says which remain. ``save`` writes PNG or PDF by the file's extension.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .. import outputs

if TYPE_CHECKING:
    import xarray as xr

FORMATS = (".png", ".pdf")


class PlotError(ValueError):
    """A figure that does not fit the archive (unknown axis, axes left unreduced)."""


def _pyplot() -> Any:
    import matplotlib

    if matplotlib.get_backend().lower() not in ("agg", "pdf") and not _interactive():
        matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _interactive() -> bool:
    import sys

    return hasattr(sys, "ps1")


def _seed_stats(ds: xr.Dataset, var: str, keep: Sequence[str],
                seed_dim: str) -> tuple[Any, Any, Any]:
    if var not in ds.data_vars:
        raise PlotError(f"variable {var!r} is not in the archive; allowed: "
                        + ", ".join(map(str, ds.data_vars)))
    da = ds[var]
    for d in keep:
        if d not in da.dims:
            raise PlotError(f"axis {d!r} is not a dimension of {var}; allowed: "
                            + ", ".join(str(x) for x in da.dims if x != seed_dim))
    left = [str(d) for d in da.dims if d not in keep and d != seed_dim]
    if left:
        raise PlotError(
            "axes " + ", ".join(left) + " are neither drawn nor averaged; select a value "
            "(--where AXIS=VALUE) or average them (--mean-over AXIS)")
    if seed_dim in da.dims:
        mean = da.mean(seed_dim, skipna=True)
        n = da.notnull().sum(seed_dim)
        std = da.std(seed_dim, skipna=True, ddof=1).where(n > 1)
    else:
        mean, std, n = da, da * np.nan, da.notnull().astype(int)
    return mean.transpose(*keep), std.transpose(*keep), n.transpose(*keep)


# How the main variables are shown: (symbol, factor, unit shown). The factor turns the archive
# value into the one drawn (fractions drawn in percent); a unit of None keeps the archive's.
DISPLAY: dict[str, tuple[str, float, str | None]] = {
    "theta_s": ("Θs", 1.0, None),
    "theta_onset": ("Θonset", 1.0, None),
    "theta_stable": ("Θstable", 1.0, None),
    "theta_fail": ("Θfail", 1.0, None),
    "theta_surface": ("Θs (surface)", 1.0, None),
    "history_surface_length": ("moved surface length [r_g]", 1.0, "1"),
    "theta_fraction": ("Θs (fraction)", 1.0, None),
    "theta_r": ("Θr", 1.0, None),
    "p_d": ("P_d", 100.0, "%"),
    "p_d_bulk": ("P_d (bulk)", 100.0, "%"),
    "psi6": ("|ψ6|", 1.0, None),
    "fraction_moved": ("fraction moved", 100.0, "%"),
    "aspect": ("aspect ratio", 1.0, None),
    "k_g": ("k_g", 1.0, None),
    "seed": ("seed", 1.0, None),
    "time": ("t", 1.0, None),
    "v_x": ("v_x", 1.0, None),
    # tilt histories (workflows.plots.history): one row per angle the detector checked
    "history_theta": ("θ", 1.0, None),
    "history_fraction": ("displaced > d*", 100.0, "%"),
    "history_fraction_small": ("displaced > d*/4", 100.0, "%"),
    "history_moving": ("faster than rest_vmax", 100.0, "%"),
    "history_ke": ("E_k per element", 1.0, None),
    "history_residual": ("residual max|F|/weight", 1.0, None),
}
# Unit spellings of the archive (UDUNITS or the model's words) as a figure shows them.
UNIT_SHOWN = {"degree": "°", "degrees": "°", "percent": "%"}


def display_factor(name: str) -> float:
    """Factor from the archive value of ``name`` to the drawn one (100 for fractions in %)."""
    return DISPLAY.get(name, ("", 1.0, None))[1]


def _label(ds: xr.Dataset, name: str) -> str:
    """Axis label: symbol and unit, e.g. "Θs [°]", "P_d [%]"; a variable without an entry in
    ``DISPLAY`` shows its long name (or its name) and ``units_model`` (or ``units``)."""
    a = ds[name].attrs if (name in ds.coords or name in ds.data_vars) else {}
    units = str(a.get("units_model") or a.get("units", "") or "")
    if name in DISPLAY:
        base, _factor, shown = DISPLAY[name]
        units = shown or units
    else:
        base = str(a.get("long_name") or name)
    units = UNIT_SHOWN.get(units, units)
    return f"{base} [{units}]" if units and units != "1" else base


def case_text(ds: xr.Dataset) -> str:
    """The case a selection is, from its one-value grid axes (a length-1 dimension or a scalar
    coordinate left by a selection): "aspect ratio = 2, seed = 0"."""
    names = [str(c) for c in ds.coords
             if ds[c].ndim == 0 or (c in ds.dims and ds.sizes[c] == 1)]
    parts = []
    for name in names:
        v = np.asarray(ds[name].values).ravel().tolist()[0]
        parts.append(f"{_symbol(name)} = {f'{v:.4g}' if isinstance(v, float) else v}")
    return ", ".join(parts)


def _symbol(name: str) -> str:
    return DISPLAY[name][0] if name in DISPLAY else name


def _integer_axis(values: np.ndarray) -> bool:
    """True when every value on a numeric axis is a whole number (aspect 1, 2, 3)."""
    if values.dtype.kind in "iu":
        return True
    if values.dtype.kind != "f" or values.size == 0:
        return False
    finite = values[np.isfinite(values)]
    return bool(finite.size) and bool(np.all(finite == np.round(finite)))


def _ticks(values: np.ndarray) -> list[str]:
    out = []
    for v in values.tolist():
        out.append(f"{v:.4g}" if isinstance(v, float) else str(v))
    return out


def phase_diagram(
    ds: xr.Dataset, x: str, y: str, var: str = "theta_s", seed_dim: str = "seed", ax: Any = None,
    annotate: bool = True, cmap: str = "viridis",
) -> Any:
    """Heat map of the seed mean of ``var`` over two axes; each cell shows mean ± std.

    Cells are drawn on an index grid labelled with the coordinate values, so categorical and
    logarithmic axes look the same as linear ones; a cell with no finite case is blank.
    Returns the Axes.
    """
    plt = _pyplot()
    mean, std, n = _seed_stats(ds, var, [y, x], seed_dim)
    if ax is None:
        _fig, ax = plt.subplots(figsize=(1.2 + 1.1 * mean.sizes[x], 1.0 + 0.8 * mean.sizes[y]))
    m = np.asarray(mean.values, dtype=float) * display_factor(var)
    img = ax.imshow(np.ma.masked_invalid(m), origin="lower", aspect="auto", cmap=cmap)
    cb = ax.figure.colorbar(img, ax=ax)
    cb.set_label(f"{_label(ds, var)}\n(mean over {seed_dim})")
    ax.set_xticks(range(mean.sizes[x]), _ticks(np.asarray(mean[x].values)))
    ax.set_yticks(range(mean.sizes[y]), _ticks(np.asarray(mean[y].values)))
    ax.set_xlabel(_label(ds, x))
    ax.set_ylabel(_label(ds, y))
    s = np.asarray(std.values, dtype=float) * display_factor(var)
    cnt = np.asarray(n.values)
    if annotate:
        finite = m[np.isfinite(m)]
        mid = float(np.mean([finite.min(), finite.max()])) if finite.size else 0.0
        for i in range(m.shape[0]):
            for j in range(m.shape[1]):
                if not math.isfinite(m[i, j]):
                    ax.text(j, i, f"n={int(cnt[i, j])}", ha="center", va="center",
                            fontsize=7, color="0.4")
                    continue
                spread = f"±{s[i, j]:.2g}" if math.isfinite(s[i, j]) else "±?"
                ax.text(j, i, f"{m[i, j]:.3g}\n{spread}\nn={int(cnt[i, j])}", ha="center",
                        va="center", fontsize=7,
                        color="white" if m[i, j] < mid else "black")
    ax.set_title(f"{_symbol(var)}: mean ± std over {seed_dim}")
    return ax


def against_axis(
    ds: xr.Dataset, x: str, var: str = "theta_s", hue: str | None = None, seed_dim: str = "seed",
    ax: Any = None, reference: dict[Any, float] | None = None, reference_label: str = "paper",
) -> Any:
    """``var`` against one axis: seed mean with ± std error bars, one line per ``hue`` value.

    A categorical ``x`` (strings) is drawn at equally spaced positions. ``reference`` (x value ->
    value, e.g. the paper's Table I) is drawn as black stars; when its keys are ``hue`` values
    instead (the paper's value per aspect, against a friction axis), each as a star-marked
    dashed line across the plot in its line's colour. Piles that held to the tilt's largest
    angle (Θs with ``found = 0``: no avalanche below it) have no Θs to average; where a point
    has some, an open triangle at that angle says how many ("7/10 held"). Returns the Axes.
    """
    plt = _pyplot()
    # a member of a zipped axis (e.g. n_elements of a 'size' axis): drawn along that axis, in
    # its order, labelled with the member's values
    member = x not in ds.dims and x in ds.coords and ds[x].ndim == 1
    if member:
        ds = ds.swap_dims({ds[x].dims[0]: x})
    keep = [x] if hue is None else [hue, x]
    mean, std, _n = _seed_stats(ds, var, keep, seed_dim)
    if ax is None:
        _fig, ax = plt.subplots(figsize=(5, 3.6))
    xv = np.asarray(mean[x].values)
    numeric = xv.dtype.kind in "fiu" and not member
    pos = xv.astype(float) if numeric else np.arange(xv.size, dtype=float)
    groups = [(None, mean, std)] if hue is None else [
        (h, mean.isel({hue: i}), std.isel({hue: i})) for i, h in
        enumerate(np.asarray(mean[hue].values).tolist())]
    f = display_factor(var)
    held = _held(ds, var, keep, seed_dim)
    for gi, (h, m, s) in enumerate(groups):
        line = ax.errorbar(pos, f * np.asarray(m.values, float),
                           yerr=f * np.asarray(s.values, float), marker="o", capsize=3,
                           label=None if h is None else f"{hue} = {h}")
        if held is not None:
            count, total, angle = (a if h is None else a.sel({hue: h}) for a in held)
            for p_, c_, t_, y_ in zip(pos, np.asarray(count.values).tolist(),
                                      np.asarray(total.values).tolist(),
                                      np.asarray(angle.values, float).tolist(), strict=True):
                if c_:
                    ax.plot([p_], [f * y_], "^", mfc="none", color=line[0].get_color(),
                            markersize=9)
                    # stacked by line, so the lines' counts at one point stay readable
                    ax.annotate(f"{c_}/{t_} held", (p_, f * y_), textcoords="offset points",
                                xytext=(4, -12 - 8 * gi), fontsize=7,
                                color=line[0].get_color())
        if reference and h is not None and h in reference and not any(
                v in reference for v in xv.tolist()):
            ax.plot([pos.min(), pos.max()], [f * reference[h]] * 2, "--", marker="*",
                    markersize=10, color=line[0].get_color(), alpha=0.8,
                    label=f"{reference_label}, {hue} = {h}")
    if reference:
        ref = [(p, reference[v]) for p, v in zip(pos, xv.tolist(), strict=True)
               if v in reference]
        if ref:
            ax.plot([p for p, _ in ref], [f * r for _, r in ref], "k*", markersize=12,
                    label=reference_label, zorder=5)
    if not numeric:
        ax.set_xticks(pos, _ticks(xv))
    elif _integer_axis(xv):  # ticks at the whole values only (aspect 1, 2, 3, never 1.25)
        from matplotlib.ticker import MaxNLocator

        if xv.size <= 12:
            ax.set_xticks(pos, [str(int(v)) for v in xv.tolist()])
        else:
            ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_xlabel(_label(ds, x))
    ax.set_ylabel(_label(ds, var))
    ax.set_title(f"{_symbol(var)}: mean ± std over {seed_dim}")
    if hue is not None or reference:
        ax.legend(fontsize=8)
    return ax


def _held(ds: xr.Dataset, var: str, keep: Sequence[str],
          seed_dim: str) -> tuple[Any, Any, Any] | None:
    """(piles that held, piles, the angle they held to) per drawn point, for Θs of a tilt
    archive (``found``, ``status``, ``theta_stable``); None for other variables."""
    if var != "theta_s" or not {"found", "status", "theta_stable"} <= set(ds.data_vars):
        return None
    ok = ds["status"] == "ok"
    held = (ds["found"] == 0) & ok
    if not bool(held.any()):
        return None
    over = [seed_dim] if seed_dim in held.dims else []
    angle = ds["theta_stable"].where(held).max(over) if over else ds["theta_stable"]
    return (held.sum(over).transpose(*keep), ok.sum(over).transpose(*keep),
            angle.transpose(*keep))


def save(ax: Any, path: str | Path | outputs.Target) -> Path:
    """Save the Axes' figure as PNG or PDF (by extension) through the guarded writer
    (``outputs``: a checked ``Target``, or a path checked now) and close it.

    Raises:
        PlotError: another extension.
        OutputRefused: a file there that is not a repose figure (without ``--force``).
    """
    target = outputs.as_target(path, "figure")
    if target.path.suffix.lower() not in FORMATS:
        raise PlotError(f"-o {target.path}: allowed extensions: {', '.join(FORMATS)}")
    fig = ax.figure
    fig.tight_layout()
    try:
        return outputs.save_figure(fig, target)
    finally:
        _pyplot().close(fig)


def series(
    ds: xr.Dataset, var: str = "v_x", axis: str = "aspect", offset: float = 0.2,
    time_dim: str = "time", ax: Any = None, tmax: float | None = None,
) -> Any:
    """A time series per level of ``axis``, offset vertically for clarity (paper Fig. 4).

    Every other axis must have been selected first (e.g. one seed). The largest level is drawn
    lowest, so with aspect 1, 2, 3 monomers are on top (offset 2 x ``offset``) as in the paper.
    ``tmax`` cuts the time axis [time]. Returns the Axes.
    """
    plt = _pyplot()
    if var not in ds.data_vars:
        raise PlotError(f"variable {var!r} is not in the archive; allowed: "
                        + ", ".join(map(str, ds.data_vars)))
    da = ds[var].squeeze(drop=True)
    for d in (axis, time_dim):
        if d not in da.dims:
            raise PlotError(f"axis {d!r} is not a dimension of {var}; allowed: "
                            + ", ".join(map(str, da.dims)))
    left = [str(d) for d in da.dims if d not in (axis, time_dim)]
    if left:
        raise PlotError("axes " + ", ".join(left) + " are not drawn; select one value of each "
                        "(--where AXIS=VALUE)")
    if ax is None:
        _fig, ax = plt.subplots(figsize=(6, 4))
    levels = np.asarray(da[axis].values).tolist()
    t = np.asarray(da[time_dim].values, dtype=float)
    for k, lv in enumerate(levels):
        y = np.asarray(da.sel({axis: lv}).values, dtype=float) * display_factor(var)
        shift = offset * (len(levels) - 1 - k)
        ax.plot(t, y + shift, lw=1.2 if k == 0 else 0.8,
                label=f"{_symbol(axis)} = {lv}" + (f" (+{shift:g})" if shift else ""))
    if tmax is not None:
        if not (np.isfinite(tmax) and tmax > t[0]):
            raise PlotError(f"--tmax {tmax!r}; allowed: a time after the first sample {t[0]:g}")
        ax.set_xlim(t[0], tmax)
    ax.set_xlabel(_label(ds, time_dim))
    ax.set_ylabel(_label(ds, var))
    ax.legend(fontsize=8)
    return ax
