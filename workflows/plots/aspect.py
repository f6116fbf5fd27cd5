"""A result against the grain aspect ratio (length over width), 1 + (n - 1) s / 2 r_g.

A study's ``aspect`` axis counts the elements of a grain (n) and ``spacing`` is their centre
distance s (2 r_g, touching, by default); the aspect ratio combines both, so dimers of spacing
0.4 and trimers of spacing 0.2 (both 1.5) fall on one axis. ``repose plot line ARCHIVE --x
aspect_ratio`` draws one line per n (the study's spacing axis along it), and ``--with OTHER``
adds the lines of other archives (e.g. Table I's ordered and dropped piles at s = 2 r_g) on the
same axis, one per value of their remaining axis.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from engine.params import ContactParams

from ..archive.dataset import base_parameter
from .figures import PlotError, _label, _pyplot, _seed_stats, _symbol, display_factor

if TYPE_CHECKING:
    import xarray as xr


def aspect_ratio(ds: xr.Dataset) -> Any:
    """(aspect[, spacing]) aspect ratio of each grain of the archive's grid [1]."""
    if "aspect" not in ds.dims:
        raise PlotError("--x aspect_ratio needs an 'aspect' axis (elements per grain); "
                        "allowed: an archive whose grid varies scene.aspect")
    if "radius" in ds.dims:
        raise PlotError("--x aspect_ratio with a radius axis: select one (--where radius=…)")
    radius = float(base_parameter(ds, "model.radius", ContactParams().radius))
    spacing = ds["spacing"] if "spacing" in ds.dims else float(
        base_parameter(ds, "scene.spacing", None) or 2 * radius)
    return 1.0 + (ds["aspect"] - 1) * spacing / (2.0 * radius)


def _lines(ds: xr.Dataset, var: str, seed_dim: str, label: str) -> list[tuple[str, Any, Any, Any]]:
    """(label, aspect ratio, mean, std) per line: one per n, or per value of one other axis."""
    ratio = aspect_ratio(ds)
    other = [str(d) for d in ds[var].dims if d not in ("aspect", "spacing", seed_dim)]
    if len(other) > 1:
        raise PlotError(f"{label}: axes {', '.join(other)} are neither drawn nor averaged; "
                        "select a value (--where AXIS=VALUE)")
    keep = ["aspect", *(["spacing"] if "spacing" in ds[var].dims else []), *other]
    mean, std, _n = _seed_stats(ds, var, keep, seed_dim)
    out = []
    if "spacing" in mean.dims:  # a line per n along its spacings
        prep = "" if "preparation" in ds.dims else base_parameter(ds, "scene.preparation", "")
        for n in np.asarray(mean["aspect"].values).tolist():
            sel = {"aspect": n}
            name = f"{label}n = {n}" + (f", preparation = {prep}" if prep else "")
            out.append((name, np.asarray(ratio.sel(sel).values, float),
                        np.asarray(mean.sel(sel).values, float),
                        np.asarray(std.sel(sel).values, float)))
        return out
    groups = [(None, mean, std)] if not other else [
        (v, mean.sel({other[0]: v}), std.sel({other[0]: v}))
        for v in np.asarray(mean[other[0]].values).tolist()]
    x = np.asarray(ratio.values, float)
    for v, m, s in groups:
        name = label.rstrip(": ") if v is None else f"{label}{other[0]} = {v}"
        out.append((name, x, np.asarray(m.values, float), np.asarray(s.values, float)))
    return out


def against_aspect_ratio(
    ds: xr.Dataset, var: str = "theta_s", seed_dim: str = "seed", ax: Any = None,
    others: list[tuple[str, Any]] | None = None, reference: dict[Any, float] | None = None,
    reference_label: str = "paper",
) -> Any:
    """``var`` (seed mean ± std) against the aspect ratio: the archive's lines, then those of
    ``others`` ((label, dataset) pairs), and ``reference`` (aspect ratio -> value) as stars.
    Returns the Axes."""
    plt = _pyplot()
    if ax is None:
        _fig, ax = plt.subplots(figsize=(6, 4))
    f = display_factor(var)
    lines = _lines(ds, var, seed_dim, "")
    for label, other in others or []:
        lines += _lines(other, var, seed_dim, f"{label}: ")
    for name, x, m, s in lines:
        order = np.argsort(x)
        ax.errorbar(x[order], f * m[order], yerr=f * s[order], marker="o", capsize=3,
                    label=name)
    if reference:
        ax.plot(list(reference), [f * v for v in reference.values()], "k*", markersize=12,
                label=reference_label, zorder=5)
    ax.set_xlabel("aspect ratio 1 + (n − 1) s / 2 r_g")
    ax.set_ylabel(_label(ds, var))
    ax.set_title(f"{_symbol(var)} against the grain aspect ratio: mean ± std over {seed_dim}")
    ax.legend(fontsize=7)
    return ax


def open_others(paths: list[str]) -> list[tuple[str, Any]]:
    """The ``--with`` archives, labelled by their file stem."""
    from ..archive.dataset import open_archive

    return [(Path(p).stem, open_archive(p)) for p in paths]
