"""Slope and height against log t after a collapse (``engine.collapse``'s log-time record).

Contract: ``creep_figure(ds)`` draws, for every case of a collapse archive, its flank slope
(``log_slope``) and its height above the floor (``log_height``) against its own ``log_time`` on
a logarithmic time axis: one column per grain shape (``aspect``), one colour per level of
``hue`` (e.g. ``floor``), one line per seed; a case that ended at rest or by the creep criterion
ends in a dot, one that ran to its duration in a cross. Returns the Figure.
"""

from __future__ import annotations

import itertools
from typing import TYPE_CHECKING, Any

import numpy as np

from .figures import PlotError

if TYPE_CHECKING:
    import xarray as xr


def creep_figure(ds: xr.Dataset, hue: str = "floor", column: str = "aspect",
                 seed_dim: str = "seed") -> Any:
    """The figure (module docstring)."""
    import matplotlib.pyplot as plt

    for v in ("log_time", "log_slope", "log_height"):
        if v not in ds.data_vars:
            raise PlotError(f"variable {v!r} is not in the archive (a collapse archive has it); "
                            "allowed: an archive of the collapse protocol")
    cols = ds[column].values.tolist() if column in ds.dims else [None]
    hues = ds[hue].values.tolist() if hue in ds.dims else [None]
    others = [str(d) for d in ds["log_time"].dims
              if d not in (hue, column, seed_dim, "log_sample")]
    if others:
        raise PlotError("axes " + ", ".join(others) + " are not drawn; select one value of each "
                        "(--where AXIS=VALUE)")
    fig, axes = plt.subplots(2, len(cols), figsize=(3.3 * len(cols), 5.6), sharex=True,
                             squeeze=False)
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for (j, c), (k, h) in itertools.product(enumerate(cols), enumerate(hues)):
        sel = {**({column: c} if c is not None else {}), **({hue: h} if h is not None else {})}
        case = ds.sel(sel)
        seeds = case[seed_dim].values.tolist() if seed_dim in case.dims else [None]
        for n, s in enumerate(seeds):
            one = case.sel({seed_dim: s}) if s is not None else case
            t = np.asarray(one["log_time"].values, dtype=float)
            ok = np.isfinite(t)
            arrested = ("arrested" in one and np.isfinite(float(one["arrested"]))
                        and int(one["arrested"]) == 1)
            for row, var in enumerate(("log_slope", "log_height")):
                y = np.asarray(one[var].values, dtype=float)[ok]
                ax = axes[row, j]
                ax.plot(t[ok], y, color=colours[k % len(colours)], lw=0.8, alpha=0.8,
                        label=f"{hue} = {h}" if n == 0 and row == 0 and j == 0 else None)
                if y.size:
                    ax.plot(t[ok][-1], y[-1], ls="none", color=colours[k % len(colours)],
                            marker="o" if arrested else "x", ms=4)
    for j, c in enumerate(cols):
        axes[0, j].set_title(f"{column} = {c}" if c is not None else "", fontsize=9)
        axes[1, j].set_xscale("log")
        axes[1, j].set_xlabel("time since the wall moved [time]")
    axes[0, 0].set_ylabel("flank slope [degree]")
    axes[1, 0].set_ylabel("height above the floor [length]")
    axes[0, 0].legend(fontsize=7)
    fig.suptitle("slope and height against log t (dot: at rest or creep criterion met; "
                 "cross: ran to its duration)", fontsize=9)
    fig.tight_layout()
    return fig
