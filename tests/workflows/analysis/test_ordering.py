"""The ordering test: a level is 'largest with confidence' only when the seeds say so."""

from __future__ import annotations

import numpy as np
import pytest
import xarray as xr

from workflows.analysis.ordering import format_ordering, ordering


def _ds(means: dict[int, float], spread: float, n: int = 10, seed: int = 0) -> xr.Dataset:
    rng = np.random.default_rng(seed)
    aspects = sorted(means)
    vals = np.stack([means[a] + spread * rng.standard_normal(n) for a in aspects])
    return xr.Dataset({"theta_s": (("aspect", "seed"), vals)},
                      coords={"aspect": aspects, "seed": np.arange(n)})


def test_clear_maximum_is_found():
    comps, largest = ordering(_ds({1: 27.0, 2: 40.0, 3: 16.0}, spread=2.0))
    assert largest == {"all": 2}
    pair = next(c for c in comps if c.a == 2 and c.b == 1)
    assert pair.confident and pair.p_greater < 1e-3 and pair.n_a == 10
    assert "largest with confidence: all: 2" in format_ordering(comps, largest, "theta_s", "aspect")


def test_overlapping_samples_give_no_verdict():
    _, largest = ordering(_ds({1: 30.0, 2: 31.0, 3: 16.0}, spread=5.0))
    assert largest == {"all": None}


def test_failed_cases_are_left_out_and_other_axes_are_cells():
    ds = _ds({1: 27.0, 2: 40.0, 3: 16.0}, spread=1.0)
    ds = xr.concat([ds, ds - 30.0], dim=xr.DataArray(["lattice", "drop"], dims="preparation"))
    ds["theta_s"][0, 1, 0] = np.nan
    comps, largest = ordering(ds)
    assert set(largest) == {"preparation=lattice", "preparation=drop"}
    assert next(c for c in comps if c.a == 2 and c.cell["preparation"] == "lattice").n_a == 9


def test_unknown_names_are_refused():
    with pytest.raises(ValueError, match="allowed"):
        ordering(_ds({1: 1.0, 2: 2.0}, 1.0), var="p_x")


def test_piles_that_held_to_max_angle_rank_above_every_found_value():
    """Monomers that never failed (found = 0, theta_s NaN) are above dimers that failed near
    max_angle: counted, not left out (right censoring; module docstring)."""
    ds = _ds({1: 0.0, 2: 55.0, 3: 16.0}, spread=3.0)
    ds["theta_s"][0, :] = np.nan
    found = np.ones((3, 10), dtype=np.int64)
    found[0, :] = 0
    status = np.full((3, 10), "ok", dtype=object)
    ds["found"] = (("aspect", "seed"), found)
    ds["status"] = (("aspect", "seed"), status)
    comps, largest = ordering(ds)
    pair = next(c for c in comps if c.a == 1 and c.b == 2)
    assert pair.confident and pair.held_a == 10 and pair.n_a == 10
    assert largest == {"all": 1}
    assert "+10 held" in format_ordering(comps, largest, "theta_s", "aspect")
    # a failed case (status not ok) stays left out, and without 'found' nothing is censored
    ds["status"][0, :3] = "failed"
    assert next(c for c in ordering(ds)[0] if c.a == 1 and c.b == 2).n_a == 7
    with pytest.raises(Exception, match="level"):
        ordering(ds.drop_vars(["found", "status"]).isel(aspect=[0, 1]))


def test_small_values_are_printed_with_their_digits():
    # flow measures per element are ~1e-4 [length/time]: a fixed two decimals printed 0.00±0.00
    comps, largest = ordering(_ds({1: 2.25e-4, 2: 1.71e-4, 3: 1.56e-4}, spread=1e-5))
    text = format_ordering(comps, largest, "theta_s", "aspect")
    assert "0.00±" not in text
    top = next(c for c in comps if c.a == 1 and c.b == 3)
    assert f"{top.mean_a:.4g}±{top.std_a:.3g}" in text
