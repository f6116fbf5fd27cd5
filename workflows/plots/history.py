"""Tilt histories: what the detector saw at each angle of one case, against θ.

Contract: ``one_case(archive, where)`` selects exactly one case of an archive (or says which
axes still have several values); ``history_figure(case)`` draws its ``history_*`` variables
against ``history_theta`` (the rows with a finite angle: the archive pads shorter histories with
NaN) in stacked panels sharing θ: the fractions of elements displaced and moving [%], the kinetic
energy per element and, when the case has one (aqs), the minimiser's residual, each on a log
scale when it spans decades; Θs is marked in every panel. Variables are found by name: one that
is absent is left out, and further ``history_*fraction*`` columns are drawn in the fraction
panel. ``save_figure`` writes PNG/PDF with the partial-archive note in the title.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .. import outputs
from ..archive.dataset import base_parameter
from ..archive.query import QueryError, missing_note, select
from .figures import FORMATS, PlotError, _label, case_text

if TYPE_CHECKING:
    import xarray as xr
    from matplotlib.figure import Figure

THETA = "history_theta"
FRACTIONS = ("history_fraction", "history_fraction_small", "history_moving")
# (variables, y label) of the panels after the fractions; a panel with no finite value is left out
PANELS = (("history_surface_length",), ("history_ke",), ("history_residual",))
# one marker shape per curve of a panel, so that coinciding values stay visible
MARKERS = ("o", "s", "^", "v", "D")


def one_case(ds: xr.Dataset, where: dict[str, str]) -> xr.Dataset:
    """The one case of ``ds`` that ``where`` selects, grid axes squeezed to scalars.

    Raises:
        QueryError: an axis still has several values (names it and its values).
    """
    sel = select(ds, where)
    dims = [str(d) for d in ds["case_id"].dims] if "case_id" in ds.variables else [
        str(d) for d in ds.dims if d != "history"]
    several = [d for d in dims if sel.sizes.get(d, 1) > 1]
    if several:
        d = several[0]
        raise QueryError(f"--where selects {sel.sizes[d]} values of '{d}'; allowed: exactly one "
                         f"case (give --where {d}=VALUE; values: "
                         + ", ".join(str(v) for v in np.asarray(sel[d].values).tolist()) + ")")
    return sel.squeeze([d for d in dims if d in sel.dims])


def _rows(case: Any) -> np.ndarray:
    if THETA not in case.data_vars:
        raise PlotError(f"the archive has no {THETA}; allowed: archives of tilt studies "
                        "(their history variables)")
    theta = np.asarray(case[THETA].values, dtype=np.float64).reshape(-1)
    return np.flatnonzero(np.isfinite(theta))


def _values(case: Any, name: str, rows: np.ndarray) -> np.ndarray:
    return np.asarray(case[name].values, dtype=np.float64).reshape(-1)[rows]


def _surface_need(case: Any) -> float:
    """The surface length the surface detector needed [r_g]: min(L*, the watched length), L*
    from the case's coordinate or the archive's base parameters (nan when unknown)."""
    if "surface_length" in case.coords:
        length = float(case["surface_length"].values)
    else:
        base = base_parameter(case, "protocol.detector.surface_length")
        if base is None:
            return math.nan
        length = float(base)
    total = float(case["surface_length_total"].values) if (
        "surface_length_total" in case.data_vars) else math.inf
    return min(length, total)


def _spans_decades(y: np.ndarray) -> bool:
    pos = y[np.isfinite(y) & (y > 0)]
    return pos.size > 1 and float(pos.max()) > 100.0 * float(pos.min())


def history_figure(case: Any, title: str | None = None) -> Figure:
    """The tilt history of one case (module docstring).

    Args:
        case: one case of an archive (``one_case``).
        title: the figure title; "tilt history: <case>" when None.

    Returns:
        The figure; each curve is a Line2D labelled with its symbol, the Θs marks are labelled
        "theta_s".
    """
    from matplotlib.figure import Figure

    from .figures import DISPLAY

    rows = _rows(case)
    theta = _values(case, THETA, rows)
    fractions = [v for v in FRACTIONS if v in case.data_vars]
    fractions += sorted(str(v) for v in case.data_vars if str(v).startswith("history_")
                        and "fraction" in str(v) and v not in fractions)
    panels = [tuple(fractions)] if fractions else []
    # a variable with no non-zero finite value says nothing (aqs: every row is a minimum, so
    # the kinetic energy is 0): its panel is left out
    panels += [tuple(v for v in p if v in case.data_vars
                     and np.any(np.isfinite(y := _values(case, v, rows)) & (y != 0)))
               for p in PANELS]
    panels = [p for p in panels if p]
    if not panels:
        raise PlotError("the case has no history variables to draw; allowed: "
                        + ", ".join((*FRACTIONS, *(v for p in PANELS for v in p))))
    fig = Figure(figsize=(6.4, 1.2 + 2.0 * len(panels)), layout="constrained")
    axes = fig.subplots(len(panels), 1, sharex=True, squeeze=False)[:, 0]
    theta_s = float(case["theta_s"].values) if "theta_s" in case.data_vars else math.nan
    # rows in the order they were taken: a ramp or steps history goes up in θ and is drawn as
    # a line; aqs trials go back and forth (a failed increment is halved), drawn as points
    ordered = bool(np.all(np.diff(theta) >= 0))
    style: dict[str, Any] = {"markersize": 2.5, "lw": 1.0} if ordered else {
        "markersize": 4.5, "ls": "none", "markerfacecolor": "none", "markeredgewidth": 1.0}
    for ax, names in zip(axes, panels, strict=True):
        for name, marker in zip(names, MARKERS * len(names), strict=False):
            factor = DISPLAY.get(name, ("", 1.0, None))[1]
            y = _values(case, name, rows) * factor
            ax.plot(theta, y, label=DISPLAY[name][0] if name in DISPLAY else name,
                    marker=marker, **style)
            if _spans_decades(y):
                ax.set_yscale("log")
        if len(names) > 1:
            ax.set_ylabel("fraction of elements [%]")
            ax.legend(fontsize=7, loc="upper left")
        else:
            label = _label(case, names[0])
            ax.set_ylabel(label.replace(" [", "\n[", 1) if len(label) > 24 else label)
        if names == ("history_surface_length",):  # the surface detector's threshold L*
            need = _surface_need(case)
            if math.isfinite(need):
                ax.axhline(need, color="0.4", ls=":", lw=0.9, label="L*")
        if math.isfinite(theta_s):
            ax.axvline(theta_s, color="k", ls="--", lw=0.9, label="theta_s")
        ax.grid(alpha=0.3)
    if math.isfinite(theta_s):
        axes[0].text(theta_s, 1.02, f"Θs = {theta_s:.4g}°", ha="right", va="bottom",
                     transform=axes[0].get_xaxis_transform(), fontsize=8)
    axes[-1].set_xlabel(_label(case, THETA))
    rows_text = f"{rows.size} rows" if ordered else f"{rows.size} trials, not in θ order"
    fig.suptitle(title if title is not None else f"tilt history: {case_text(case)} "
                 f"({rows_text})", fontsize=10)
    return fig


def save_figure(fig: Figure, path: str | Path | outputs.Target,
                archive: xr.Dataset | None = None) -> Path:
    """Save ``fig`` as PNG or PDF (by the suffix); the partial-archive note of ``archive``
    (``query.missing_note``), when it has one, becomes the last line of the title.

    Raises:
        PlotError: another suffix.
    """
    target = outputs.as_target(path, "figure")
    if target.path.suffix.lower() not in FORMATS:
        raise PlotError(f"-o {target.path}: allowed extensions: {', '.join(FORMATS)}")
    note = missing_note(archive) if archive is not None else None
    if note:
        sup = fig.get_suptitle()
        fig.suptitle(f"{sup}\n{note}" if sup else note, fontsize=9)
    return outputs.save_figure(fig, target)
