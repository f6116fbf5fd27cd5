"""Θs against the grain aspect ratio 1 + (n - 1) s / 2 r_g (workflows.plots.aspect)."""

from __future__ import annotations

import json

import matplotlib
import numpy as np
import pytest
import xarray as xr

from workflows.plots.aspect import against_aspect_ratio, aspect_ratio
from workflows.plots.figures import PlotError

matplotlib.use("Agg")


def _study(radius: float) -> xr.Dataset:
    """Dimers and trimers at two spacings, 3 seeds: theta = 10 n + 100 s + seed."""
    n, s, seed = np.array([2, 3]), np.array([0.2, 0.8]), np.arange(3)
    y = 10.0 * n[:, None, None] + 100.0 * s[None, :, None] + seed[None, None, :]
    return xr.Dataset({"theta_s": (("aspect", "spacing", "seed"), y, {"units": "degree"})},
                      coords={"aspect": n, "spacing": s, "seed": seed},
                      attrs={"base_parameters": json.dumps({"model.radius": radius})})


def test_aspect_ratio_from_elements_and_spacing():
    r = aspect_ratio(_study(0.4))
    # dimer at s = 0.2: 1.25; at 0.8 (touching): 2; trimer: 1.5 and 3
    np.testing.assert_allclose(r.transpose("aspect", "spacing").values, [[1.25, 2.0], [1.5, 3.0]])
    # another radius, another ratio: s / 2 r_g
    np.testing.assert_allclose(aspect_ratio(_study(0.2)).sel(aspect=2).values, [1.5, 3.0])


def test_one_line_per_n_and_the_others_on_the_same_axis():
    table = xr.Dataset(  # Table I-like: n = 1, 2, 3 touching, two preparations
        {"theta_s": (("aspect", "preparation", "seed"), np.full((3, 2, 2), 30.0),
                     {"units": "degree"})},
        coords={"aspect": [1, 2, 3], "preparation": ["drop", "lattice"], "seed": [0, 1]},
        attrs={"base_parameters": json.dumps({"model.radius": 0.4})})
    ax = against_aspect_ratio(_study(0.4), others=[("table1", table)], reference={2.0: 40.0})
    lines = {c.get_label(): c.lines[0] for c in ax.containers}
    assert set(lines) == {"n = 2", "n = 3", "table1: preparation = drop",
                          "table1: preparation = lattice"}
    np.testing.assert_allclose(lines["n = 3"].get_xdata(), [1.5, 3.0])
    np.testing.assert_allclose(lines["n = 3"].get_ydata(), [30 + 20 + 1, 30 + 80 + 1])
    np.testing.assert_allclose(lines["table1: preparation = lattice"].get_xdata(), [1, 2, 3])
    assert "aspect ratio" in ax.get_xlabel() and ax.get_ylabel() == "Θs [°]"


def test_an_archive_without_an_aspect_axis_is_refused():
    with pytest.raises(PlotError, match="needs an 'aspect' axis"):
        aspect_ratio(_study(0.4).isel(aspect=0, drop=True))
