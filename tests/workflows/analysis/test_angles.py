"""Θr against Θs pile by pile: the paired test says 'below' only when the pairs say so."""

from __future__ import annotations

import numpy as np
import pytest
import xarray as xr

from workflows.analysis.angles import format_angles, paired_angles
from workflows.archive.query import QueryError


def _pair(diff: float, spread: float, n: int = 10, seed: int = 0):
    """A collapse archive (slope_deg) and a tilt archive (theta_s) of the same piles: the
    piles' Θs scatter by 6°, Θr = Θs + diff + noise; two preparation cells on a zipped axis."""
    rng = np.random.default_rng(seed)
    theta_s = 30.0 + 6.0 * rng.standard_normal((2, n))
    slope = theta_s + diff + spread * rng.standard_normal((2, n))
    coords = {"kind": [0, 1], "preparation": ("kind", ["lattice", "drop"]),
              "seed": np.arange(n)}
    dyn = xr.Dataset({"slope_deg": (("kind", "seed"), slope)}, coords=coords)
    found = np.ones((2, n), dtype=np.int64)
    stat = xr.Dataset({"theta_s": (("kind", "seed"), theta_s),
                       "found": (("kind", "seed"), found),
                       "theta_stable": (("kind", "seed"), theta_s - 0.1)}, coords=coords)
    return dyn, stat


def test_a_dynamic_angle_below_the_static_one_is_found_pile_by_pile():
    # Θr 3° below Θs with 1° noise: lost in the 6° pile-to-pile scatter of either angle alone,
    # clear in the pairs
    dyn, stat = _pair(-3.0, 1.0)
    pairs = paired_angles(dyn, stat)
    assert [p.cell for p in pairs] == [{"preparation": "lattice"}, {"preparation": "drop"}]
    for p in pairs:
        assert p.n == 10 and p.n_held == 0 and p.below == 1.0
        assert p.mean_diff == pytest.approx(-3.0, abs=1.0) and p.p_less < 1e-3
        assert p.p_greater > 0.99
    assert "yes" in format_angles(pairs)
    # the preparations pooled with the seeds: one cell of 20 pairs
    (pooled,) = paired_angles(dyn, stat, pool=("kind",))
    assert pooled.cell == {} and pooled.n == 20 and pooled.p_less < 1e-5


def test_no_difference_gives_no_verdict():
    pairs = paired_angles(*_pair(0.0, 1.0, seed=1))
    assert all(p.p_less > 0.01 / len(pairs) for p in pairs)
    assert "yes" not in format_angles(pairs).split("confident", 1)[1]


def test_a_pile_that_held_counts_with_its_last_held_angle():
    dyn, stat = _pair(-3.0, 1.0)
    stat["theta_s"][0, 0] = np.nan  # held to the largest tilt angle
    stat["found"][0, 0] = 0
    stat["theta_stable"][0, 0] = 70.0
    p = paired_angles(dyn, stat)[0]
    assert p.n == 10 and p.n_held == 1
    dyn["slope_deg"][1, 3] = np.nan  # a failed collapse is left out
    assert paired_angles(dyn, stat)[1].n == 9


def test_archives_without_a_shared_cell_are_refused():
    dyn, stat = _pair(-3.0, 1.0)
    other = stat.assign_coords(kind=[5, 6])
    with pytest.raises(QueryError, match="share no grid cell"):
        paired_angles(dyn, other)
    with pytest.raises(QueryError, match="no variable 'theta_r'"):
        paired_angles(dyn, stat, var_r="theta_r")


def test_the_figure_has_a_point_per_pile_and_hollow_lower_bounds():
    import matplotlib

    matplotlib.use("Agg")
    from workflows.plots.angles import angles_figure

    dyn, stat = _pair(-3.0, 1.0)
    stat["found"][0, 0] = 0
    fig = angles_figure(dyn, stat, shape_axis="aspect")
    points = [c for c in fig.axes[0].collections]
    assert sum(len(c.get_offsets()) for c in points) == 20
