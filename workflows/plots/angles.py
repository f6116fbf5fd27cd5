"""Θr against Θs, pile by pile (``analysis.angles``): one point per pile, the identity line.

Contract: ``angles_figure(dynamic, static)`` draws the collapse archive's final slope against
the tilt archive's Θs on the cells they share, a marker per grain shape and a colour per
preparation (the other axes); piles that held to the tilt's largest angle are drawn at that
angle, hollow (a lower bound of Θs). Returns the Figure.
"""

from __future__ import annotations

import itertools
from typing import Any

import numpy as np

from ..analysis.angles import static_angles
from ..archive.query import variable

MARKERS = ("o", "s", "^", "D", "v", "P")


def angles_figure(dynamic: Any, static: Any, var_r: str = "slope_deg", var_s: str = "theta_s",
                  shape_axis: str = "aspect", seed_dim: str = "seed") -> Any:
    """The figure (module docstring)."""
    import matplotlib.pyplot as plt
    import xarray as xr

    r = variable(dynamic, var_r, (seed_dim,), "plot angles")
    s, held = static_angles(static, var_s)
    r, s, held = xr.align(r, s, held, join="inner")
    others = [str(d) for d in r.dims if d not in (seed_dim, shape_axis)]
    shapes = r[shape_axis].values.tolist() if shape_axis in r.dims else [None]
    fig, ax = plt.subplots(figsize=(6, 5.5))
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for k, idx in enumerate(itertools.product(*[range(r.sizes[d]) for d in others])):
        sel = dict(zip(others, idx, strict=True))
        label = ", ".join(
            str(c.values[i].item()) for d, i in sel.items() for name, c in r.coords.items()
            if c.dims == (d,) and name != d) or ", ".join(
            f"{d}={r[d].values[i].item()}" for d, i in sel.items())
        for j, shape in enumerate(shapes):
            cut = {**sel, **({shape_axis: j} if shape is not None else {})}
            a = np.asarray(r.isel(cut).values, dtype=float).ravel()
            b = np.asarray(s.isel(cut).values, dtype=float).ravel()
            h = np.asarray(held.isel(cut).values, dtype=bool).ravel()
            colour = colours[k % len(colours)]
            marker = MARKERS[j % len(MARKERS)]
            name = f"{label}, {shape_axis} {shape}" if shape is not None else label
            ax.scatter(b[~h], a[~h], marker=marker, color=colour, s=28, label=name)
            if h.any():
                ax.scatter(b[h], a[h], marker=marker, facecolors="none", edgecolors=colour,
                           s=28)
    lim = [0.0, max(70.0, float(np.nanmax(s.values)) + 2.0)]
    ax.plot(lim, lim, color="grey", lw=0.8, ls="--", label="Theta_r = Theta_s")
    ax.set_xlim(lim[0], lim[1])
    ax.set_ylim(0.0, max(50.0, float(np.nanmax(r.values)) + 2.0))
    ax.set_xlabel("Theta_s, tilt (first motion of the surface) [degree]")
    ax.set_ylabel("Theta_r, collapse (final flank slope) [degree]")
    ax.set_title("dynamic against static angle of repose, pile by pile\n"
                 "(hollow: held to the largest tilt angle, Theta_s a lower bound)", fontsize=9)
    ax.legend(fontsize=6, ncol=2, loc="upper left")
    fig.tight_layout()
    return fig
