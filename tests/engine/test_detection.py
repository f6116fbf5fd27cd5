"""The avalanche detectors (engine.detection): the surface detector's length rule, its wall
margin, its independence of the scene size, and the 'fraction' detector it replaces as default.

The piles are monomer crystals made by the lattice preparation: the top row is the free surface,
its elements 2 r_g apart, so k neighbouring surface grains cover exactly 2 k r_g of the surface
(the union of their extents [x - r_g, x + r_g]); moving k of them by more than d*_s r_g fires
the detector exactly when 2 k >= L*.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from engine import (
    Box,
    ContactParams,
    Detectors,
    DetectorSettings,
    Packing,
    ParameterError,
    PrepareSettings,
    State,
    TiltSettings,
    build_state,
    linear_nmer,
    prepare,
    tilt,
)
from engine.detection import SurfaceDetector, union_length
from engine.scene import floor_level, wall_elements

R_G = 0.4
MONOMER = linear_nmer(1, 2 * R_G)


def _crystal(width: float, rows: int) -> State:
    """Whole rows of a monomer crystal (rows sqrt(3) r_g apart, the first at the floor)."""
    top = floor_level(Box(width=width, height=12.0), R_G) + (rows - 0.5) * math.sqrt(3) * R_G
    pk = prepare(Box(width=width, height=12.0), MONOMER,
                 settings=PrepareSettings(method="lattice", fill_height=top), seed=0)
    return pk.state


@pytest.fixture(scope="module")
def crystal() -> State:
    return _crystal(12.8, 4)


def _top_run(det: SurfaceDetector, state: State, k: int) -> np.ndarray:
    """The element indices of k neighbouring watched surface grains in the middle of the top."""
    xs = state.pos[det.grains, 0]
    order = det.grains[np.argsort(xs)]
    mid = len(order) // 2 - k // 2
    return order[mid:mid + k]  # monomers: grain g is element g


def test_union_length_of_intervals():
    lo, hi = np.array([0.0, 0.5, 3.0, 3.2]), np.array([1.0, 2.0, 4.0, 3.5])
    assert union_length(lo, hi) == pytest.approx(3.0)  # [0, 2] and [3, 4]
    assert union_length(np.array([0.0]), np.array([5.0])) == 5.0
    assert union_length(np.zeros(0), np.zeros(0)) == 0.0
    # order does not matter
    assert union_length(lo[::-1], hi[::-1]) == pytest.approx(3.0)


def test_surface_grains_are_the_top_row_away_from_the_walls(crystal):
    det = SurfaceDetector(DetectorSettings(), R_G, crystal)
    top = crystal.pos[: crystal.n_mobile, 1].max()
    y = crystal.pos[det.grains, 1]
    assert np.all(y > top - 0.5 * R_G)  # the top row only
    # a monomer is 2 r_g long: centres within 2 r_g of a wall's inner face are left out
    walls = crystal.pos[crystal.n_mobile:, 0]
    x = crystal.pos[det.grains, 0]
    assert np.all(x - (walls.min() + R_G) >= 2 * R_G) and np.all((walls.max() - R_G) - x >= 2 * R_G)
    row = np.abs(crystal.pos[: crystal.n_mobile, 1] - top) < 0.5 * R_G
    assert len(det.grains) == int(row.sum()) - 2  # every top grain but the two at the walls
    assert det.total == pytest.approx(2 * len(det.grains), rel=0.02)


@pytest.mark.parametrize(("k", "shift", "fires"), [
    (4, 1.5, False),  # 8 r_g < L* = 10 r_g
    (6, 1.5, True),  # 12 r_g (5 grains: 10 r_g less the contacts' compression, on the edge)
    (6, 0.9, False),  # moved less than d*_s = 1 r_g
])
def test_surface_length_rule(crystal, k, shift, fires):
    det = SurfaceDetector(DetectorSettings(), R_G, crystal)
    ref = crystal.pos[: crystal.n_mobile].copy()
    pos = crystal.pos.copy()
    pos[_top_run(det, crystal, k), 0] += shift * R_G
    assert det.displaced(pos, ref) is fires
    # the extents are taken where the grains were, not where they slid to
    assert det.covered == pytest.approx(2 * k if shift > 1 else 0.0, rel=0.02)


def test_bulk_and_wall_column_motion_is_not_surface_motion(crystal):
    det = SurfaceDetector(DetectorSettings(), R_G, crystal)
    ref = crystal.pos[: crystal.n_mobile].copy()
    pos = crystal.pos.copy()
    bulk = np.flatnonzero(crystal.pos[: crystal.n_mobile, 1] < crystal.pos[det.grains, 1].min()
                          - R_G)
    pos[bulk[:40], 0] += 3 * R_G  # 40 elements inside the pile slide far
    walls = crystal.pos[crystal.n_mobile:, 0]
    near_wall = np.flatnonzero(crystal.pos[: crystal.n_mobile, 0] < walls.min() + 3 * R_G)
    pos[near_wall, 1] += 3 * R_G  # the whole column at the left wall
    assert not det.displaced(pos, ref)
    fraction = Detectors(DetectorSettings(), R_G, crystal).fraction
    assert fraction.displaced(pos, ref)  # what the old detector reads as an avalanche


def test_the_same_slip_reads_the_same_in_a_pile_six_times_as_large():
    """Six surface grains slipping: the surface detector fires in both piles; the 'fraction'
    detector (2 % of N, at least 3) fires in the small pile only — its threshold grows with N."""
    read = {}
    for width, rows in ((12.8, 4), (25.6, 12)):
        state = _crystal(width, rows)
        dets = Detectors(DetectorSettings(), R_G, state)
        ref = state.pos[: state.n_mobile].copy()
        pos = state.pos.copy()
        pos[_top_run(dets.surface, state, 6), 0] += 1.5 * R_G
        read[width] = (dets.surface.displaced(pos, ref), dets.fraction.displaced(pos, ref),
                       dets.fraction.need)
    assert read[12.8][0] and read[25.6][0]
    assert read[12.8][1] and not read[25.6][1], read


def test_a_surface_shorter_than_the_length_fires_when_all_of_it_moved():
    box = Box(width=8.0, height=4.0)
    walls, wid = wall_elements(box, R_G)
    state = build_state([MONOMER], np.array([[4.4, floor_level(box, R_G)]]), np.zeros(1), walls,
                        wid, 1.0, R_G)
    det = SurfaceDetector(DetectorSettings(), R_G, state)
    assert det.total == pytest.approx(2.0) and det.need == pytest.approx(2.0)
    ref = state.pos[:1].copy()
    pos = state.pos.copy()
    pos[0, 0] += 0.5 * R_G
    assert not det.displaced(pos, ref)
    pos[0, 0] += 0.6 * R_G
    assert det.displaced(pos, ref)


def test_default_detector_reads_the_pocket_angle():
    """The issue's complaint: a grain rolling out of a floor pocket was read late by the default
    detector. With the defaults (aqs, surface detector) it is read at asin(s / 4 r_g) = 30°
    within the bisection tolerance (the soft-contact shift, 0.005°, test_aqs.py)."""
    box = Box(width=8.0, height=4.0)
    walls, wid = wall_elements(box, R_G)
    state = build_state([MONOMER], np.array([[4.4, floor_level(box, R_G)]]), np.zeros(1), walls,
                        wid, 1.0, R_G)
    res = tilt(Packing(state, box, MONOMER, 0, None, ContactParams()),
               settings=TiltSettings(max_angle=40.0))
    assert res.reason == "displacement" and res.theta_s == res.theta_surface
    assert res.theta_stable <= 30.005 <= res.theta_s
    assert res.theta_s - res.theta_stable <= 0.1
    assert res.n_surface_grains == 1


@pytest.mark.parametrize("mode", ["aqs", "steps"])
def test_one_tilt_records_both_definitions(mode):
    """kind = 'surface' with record_all: theta_s is the surface detector's, the tilt goes on to
    the fraction detector's angle, and the history holds the moved surface length per row."""
    pk = prepare(Box(width=12.8, height=12.0), linear_nmer(2, 2 * R_G),
                 settings=PrepareSettings(method="drop", n_elements=120), seed=3)
    tilt_settings = {"mode": mode, "step": 1.0, "max_angle": 60.0}
    both = tilt(pk, settings=TiltSettings(**tilt_settings,
                                          detector=DetectorSettings(record_all=True)))
    assert both.theta_s == both.theta_surface
    assert math.isfinite(both.theta_surface) and math.isfinite(both.theta_fraction)
    assert both.history_surface_length.shape == both.history_theta.shape
    fired = both.history_theta[both.history_surface_length >= 10.0 - 1e-9]
    assert both.theta_surface in fired
    if mode == "aqs":  # (one 'steps' tilt costs what ten of these do)
        alone = tilt(pk, settings=TiltSettings(**tilt_settings,
                                               detector=DetectorSettings(record_all=False)))
        assert math.isnan(alone.theta_fraction)
        assert alone.history_theta[-1] == alone.theta_s  # it stops at its own answer
    fraction = tilt(pk, settings=TiltSettings(**tilt_settings, detector=DetectorSettings(
        kind="fraction", record_all=True)))
    assert fraction.theta_s == fraction.theta_fraction
    if mode == "steps":  # one path whichever detector decides: the same two angles
        assert (fraction.theta_surface, fraction.theta_fraction) == (
            both.theta_surface, both.theta_fraction)


@pytest.mark.parametrize(("key", "value"), [
    ("kind", "top"), ("surface_length", 0.0), ("surface_displacement", -1.0),
    ("wall_margin", -0.5),
])
def test_bad_detector_values_are_refused_by_key(key, value):
    with pytest.raises(ParameterError) as err:
        DetectorSettings(**{key: value})
    assert err.value.name == key


def test_a_pile_with_no_watched_surface_says_so():
    """40 dimers wall to wall in a 6.4-wide box: every surface grain is within 1.7 grain lengths
    of a wall, so the surface detector watches nothing, and the result says why it found none.
    Margins that leave no place for any grain (2 lengths: 2 x 2 x 1.6 > 6.4 - 2 r_g) are refused
    before the tilt (issue 24)."""
    pk = prepare(Box(width=6.4, height=10.0), linear_nmer(2, 2 * R_G),
                 settings=PrepareSettings(method="lattice", n_elements=40), seed=0)
    dets = Detectors(DetectorSettings(wall_margin=2.0), R_G, pk.state)
    assert dets.surface.grains.size == 0 and dets.reason["surface"] == "no_surface_grains"
    res = tilt(pk, settings=TiltSettings(max_angle=20.0, detector=DetectorSettings(
        wall_margin=1.7, record_all=False)))
    assert math.isnan(res.theta_s) and res.reason == "no_surface_grains"
    assert res.n_surface_grains == 0
    with pytest.raises(ParameterError) as err:
        tilt(pk, settings=TiltSettings(max_angle=20.0, detector=DetectorSettings(
            wall_margin=2.0, record_all=False)))
    assert (err.value.owner, err.value.name) == ("DetectorSettings", "wall_margin")
    assert "<= 1.75 here" in str(err.value)


def test_aqs_refuses_coulomb_plates():
    """A Coulomb plate force holds grains at rest (static friction); the minimised energy has no
    such term, so an 'aqs' tilt with it would read the viscous angles: refused, naming the mode."""
    from engine import ContactParams

    pk = prepare(Box(width=8.0, height=6.0), MONOMER,
                 settings=PrepareSettings(method="lattice", n_elements=20), seed=0)
    with pytest.raises(ParameterError) as err:
        tilt(pk, ContactParams(plate_friction="coulomb"), settings=TiltSettings(mode="aqs"))
    assert (err.value.owner, err.value.name) == ("TiltSettings", "mode")
    assert "'steps' or 'ramp'" in str(err.value)
