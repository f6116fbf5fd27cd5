"""Tilt and collapse protocols (SPEC §3) on small scenes."""

from __future__ import annotations

import math

import numpy as np
import pytest

from engine import (
    AvalancheDetector,
    Box,
    CollapseSettings,
    ContactParams,
    DetectorSettings,
    Packing,
    PrepareSettings,
    Simulation,
    TiltSettings,
    build_state,
    collapse,
    linear_nmer,
    prepare,
    tilt,
)
from engine.scene import floor_level, wall_elements

MONOMER = linear_nmer(1, 0.8)
# the detector of these tests: f* of all elements displaced by d* (engine.detection)
FRACTION = DetectorSettings(kind="fraction", record_all=False)


def _pocket_packing() -> Packing:
    """One monomer resting in the pocket between two touching floor elements."""
    box = Box(width=8.0, height=4.0)
    walls, wid = wall_elements(box, 0.4)
    state = build_state([MONOMER], np.array([[4.4, floor_level(box, 0.4)]]), np.zeros(1), walls,
                        wid, 1.0, 0.4)
    Simulation(state).run(3000)
    return Packing(state, box, MONOMER, 0, None, ContactParams())


def test_single_monomer_escapes_its_pocket_at_the_geometric_angle():
    """Touching floor elements make a 30° pocket; without static friction nothing holds beyond.

    Quasi-static steps of 0.25°: the step to 30.0° may still hold (marginal), the next one must
    fail; "escape" is the grain not coming back to rest within relax_max (moving_at_cap), since
    just above the pocket angle it hops on slowly. The elastic overlap under the grain's weight
    (~1e-4) shifts the angle by << 0.25°.
    """
    det = DetectorSettings(min_elements=1, min_fraction=1e-9, moving_at_cap=True)
    res = tilt(_pocket_packing(), settings=TiltSettings(mode="steps", step=0.25, max_angle=35.0,
                                                       detector=det))
    assert res.found == 1
    assert res.theta_stable >= 29.75
    assert 30.0 <= res.theta_s <= 30.25


def test_tilt_does_not_change_the_packing():
    pk = _pocket_packing()
    before = pk.state.pos.copy()
    tilt(pk, settings=TiltSettings(mode="steps", step=5.0, max_angle=10.0))
    assert np.array_equal(pk.state.pos, before)


@pytest.fixture(scope="module")
def small_pile() -> Packing:
    box = Box(width=6.4, height=10.0)
    return prepare(box, MONOMER, settings=PrepareSettings(method="lattice", n_elements=40), seed=0)


def test_armed_detector_at_zero_tilt_reports_nothing(small_pile):
    """A pile at rest held at theta = 0 for 2000 time units never triggers the detector."""
    state = small_pile.state.copy()
    sim = Simulation(state)
    det = AvalancheDetector(DetectorSettings(), 0.4, state.n_mobile)
    det.reset(state.pos)
    fired = False
    for _ in range(400):
        sim.run(500)
        fired |= det.update(state.pos)
        fired |= det.cumulative(state.pos)
    assert not fired


def test_detector_fires_on_a_forced_displacement(small_pile):
    settings = DetectorSettings(displacement=0.25, min_fraction=0.1, min_elements=3)
    pos = small_pile.state.pos.copy()
    n = small_pile.state.n_mobile
    det = AvalancheDetector(settings, 0.4, n)
    det.reset(pos)
    moved = pos.copy()
    k = math.ceil(0.1 * n)
    moved[: k - 1, 0] += 0.11  # one element short of the fraction: no avalanche
    assert not det.update(moved)
    moved = pos.copy()
    moved[:k, 0] += 0.11  # 0.11 > 0.25 r_g = 0.1 for 10 % of the elements
    assert det.update(moved)
    assert int(det.moved.sum()) == k


def test_crystal_starts_slipping_near_the_pocket_angle(small_pile):
    """A monomer crystal on a rough floor starts to slip near the 30° pocket angle (SPEC §1, §7).

    In a box filled wall to wall the walls arrest the slipping block, so the displacement
    criterion fires later; the slip itself shows as a macroscopic number of elements still moving
    when a step's relaxation runs out (theta_moving).
    """
    res = tilt(small_pile, settings=TiltSettings(mode="steps", step=1.0, max_angle=60.0,
                                                 detector=FRACTION))
    assert res.found == 1
    assert 26.0 <= res.theta_moving <= 32.0
    assert res.theta_moving < res.theta_s <= 60.0
    assert res.history_theta.shape == res.history_fraction.shape
    assert res.history_theta[-1] == res.theta_s
    assert res.tilt_element_steps == res.tilt_steps * small_pile.state.n_mobile


@pytest.mark.parametrize(
    ("aspect", "method", "n", "seed"),
    [(1, "lattice", 40, 0), (2, "lattice", 60, 0), (1, "drop", 60, 1), (3, "drop", 60, 0)],
)
def test_quasi_static_slip_onset_is_the_same_for_two_step_sizes(aspect, method, n, seed):
    """Quasi-static steps of 0.5° and 0.25°, each relaxed to rest: the slip onset (elements
    still moving when a step's relaxation runs out, theta_moving) is the first step angle at or
    above a threshold that does not depend on the path, so both runs land in
    [theta*, theta* + 0.5°]: they agree within the coarser step. (The displacement detector's
    theta_s does not: a block arrested by the walls reaches the threshold displacement at angles
    that depend on the steps taken, by up to 2° here; see studies/convergence.toml.)"""
    pk = prepare(Box(width=6.4, height=12.0), linear_nmer(aspect, 0.8),
                 settings=PrepareSettings(method=method, n_elements=n), seed=seed)
    coarse = tilt(pk, settings=TiltSettings(mode="steps", step=0.5, max_angle=60.0))
    fine = tilt(pk, settings=TiltSettings(mode="steps", step=0.25, max_angle=60.0))
    assert math.isfinite(coarse.theta_moving) and math.isfinite(fine.theta_moving)
    assert abs(coarse.theta_moving - fine.theta_moving) <= 0.5


def test_collapse_keeps_every_element_inside_the_box():
    box = Box(width=19.2, height=10.0, inner_width=4.8)
    settings = PrepareSettings(method="lattice", n_elements=40)
    pk = prepare(box, linear_nmer(2, 0.8), settings=settings, seed=1)
    cs = CollapseSettings(duration=400.0, windows=(10.0,), window_length=5.0)
    res = collapse(pk, settings=cs)
    assert res.final_pos.shape == (pk.state.n_mobile, 2)
    assert np.all(np.isfinite(res.final_pos))
    inside = (res.final_pos[:, 0] > 0.0) & (res.final_pos[:, 0] < box.width)
    assert np.all(inside) and np.all(res.final_pos[:, 1] > 0.0)
    assert np.max(res.final_pos[:, 0]) > box.inner_width  # it spread beyond the old wall
    assert res.time.shape == res.v_x.shape
    assert res.time[0] == 0.0 and np.all(np.diff(res.time) > 0)
    assert res.windows[0].shape == (6, pk.state.n_mobile, 2)
    assert np.nanmax(res.v_x) > 0.0  # the pile flows to the right once the wall is gone
    assert res.collapse_element_steps == res.collapse_steps * pk.state.n_mobile


def test_collapse_runs_to_rest_and_its_final_pile_is_a_static_equilibrium():
    # a small ordered monomer pile (5 rows) on the lined floor: it slumps and comes to rest by
    # the preparation's rest criterion, long before the cap; the rest state is a minimum of
    # the energy (the minimiser leaves it where it is); and it flowed like a crystal, along its
    # lattice rows near the top (no rotation: monomers)
    box = Box(width=24.0, height=10.0, inner_width=6.4)
    pk = prepare(box, MONOMER, settings=PrepareSettings(method="lattice", n_elements=36), seed=0)
    res = collapse(pk, settings=CollapseSettings(duration=20000.0, windows=()))
    assert res.end_reason == "rest" and res.at_rest == 1 and res.arrested == 1
    assert res.collapse_time < 20000.0
    assert res.qs_converged == 1 and res.qs_moved_fraction == 0.0
    assert abs(res.qs_slope_deg - res.slope_deg) < 0.1 and abs(res.qs_shift) < 1e-3
    assert 0.0 < res.slope_deg < 60.0 and res.height > 0.0
    assert res.rotational_share == 0.0 and res.turned_fraction == 0.0
    assert res.lattice_order > 0.9 and abs(res.lattice_angle) < 1.0
    # the log-time record: doubling times from log_start, and the end
    lt = res.log_time
    assert lt[0] == 10.0 and lt[-1] == res.collapse_time and np.all(np.diff(lt) > 0)
    assert res.log_slope.shape == lt.shape == res.log_height.shape
    assert res.ke.shape == res.moving_fraction.shape == res.time.shape
    assert res.moving_fraction_max > 0.0 and res.motion_time <= res.collapse_time
    assert np.nansum(res.depth_share) == pytest.approx(1.0)


def test_creep_criterion_stops_a_pile_that_no_longer_changes():
    from engine.collapsing import _crept, log_steps

    s = CollapseSettings()
    assert log_steps(10.0, 4, 80.0, 0.01) == [1000, 1189, 1414, 1682, 2000, 2378, 2828, 3364,
                                              4000, 4757, 5657, 6727, 8000]
    # (t, slope, height, com_x): a doubling apart
    assert _crept((2000.0, 30.3, 20.0, 11.0), (1000.0, 30.0, 20.1, 10.99), s)
    assert not _crept((2000.0, 31.0, 20.0, 11.0), (1000.0, 30.0, 20.0, 11.0), s)  # slope
    assert not _crept((2000.0, 30.0, 19.0, 11.0), (1000.0, 30.0, 20.0, 11.0), s)  # height
    assert not _crept((2000.0, 30.0, 20.0, 11.1), (1000.0, 30.0, 20.0, 11.0), s)  # sliding
    assert _crept((2000.0, math.nan, 20.0, 11.0), (1000.0, math.nan, 20.0, 11.0), s)
    assert not _crept((2000.0, 30.0, 20.0, 11.0), (1000.0, math.nan, 20.0, 11.0), s)
