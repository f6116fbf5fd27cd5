"""Measures of flow style (engine.flow) on constructed motions whose answer is known.

A crystal with a flat top (every row's depth is its row number from the top), a block of its top
rows translated along a lattice vector, one surface grain moved, a dimer turned, random
displacements, and V_x pulse trains periodic and at random times.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from engine import (
    Box,
    ContactParams,
    MinimizeSettings,
    Simulation,
    TiltStates,
    build_state,
    failure_measures,
    flow,
    linear_nmer,
    minimize,
)
from engine.preparation import lattice_sites
from engine.scene import floor_level, wall_elements, wall_planes
from engine.surface import delaunay_neighbors

R_G = 0.4
BOX = Box(20.0, 36.0)
ROWS = 12  # rows of the test crystal


def crystal(box: Box = BOX, rows: int = ROWS, shape_n: int = 1):
    """Monomers on every lattice site of ``rows`` rows, with the box's lining (a State)."""
    h = math.sqrt(3.0) * R_G
    sites, _ = lattice_sites(box, R_G, floor_level(box, R_G) + (rows - 1) * h + 1e-6)
    walls, wall_id = wall_elements(box, R_G)
    shapes = [linear_nmer(shape_n, 2 * R_G)] * sites.shape[0]
    return build_state(shapes, sites, np.zeros(sites.shape[0]), walls, wall_id, 1.0, R_G,
                       wall_planes(box))


def row_of(state) -> np.ndarray:
    """Row number of each mobile element counted from the top (0: the top row)."""
    y = state.pos[: state.n_mobile, 1]
    h = math.sqrt(3.0) * R_G
    return np.rint((y.max() - y) / h).astype(np.int64)


def depth_of(state) -> np.ndarray:
    graph = delaunay_neighbors(state.pos, R_G)
    return flow.surface_depth(state.pos, graph, state.n_mobile, R_G, state.planes)


# ----------------------------------------------------------------------------- depth
def test_depth_below_a_flat_crystal_top_is_the_row_number():
    s = crystal()
    depth = depth_of(s)
    rows = row_of(s)
    # the side columns touch the walls: the surface rule sees no void there, so away from the
    # top every element's nearest surface element is straight above
    inner = (s.pos[: s.n_mobile, 0] > 4.0) & (s.pos[: s.n_mobile, 0] < 16.0)
    assert np.array_equal(depth[inner], rows[inner])
    assert depth.max() == ROWS - 1 and depth.min() == 0


# ------------------------------------------------------------- a block along a lattice vector
@pytest.mark.parametrize("direction_deg", [0.0, 60.0, 120.0, 180.0])
@pytest.mark.parametrize("k", [1, 3, 5])
def test_rigid_block_translating_along_a_lattice_vector(k, direction_deg):
    before = crystal()
    after = before.copy()
    block = row_of(before) < k
    step = 2 * R_G * np.array([math.cos(math.radians(direction_deg)),
                               math.sin(math.radians(direction_deg))])
    after.pos[: before.n_mobile][block] += step
    m = failure_measures(TiltStates(before, after), R_G, 0.25 * R_G)
    assert m["fail_alignment"] == pytest.approx(1.0, abs=1e-9)
    assert m["fail_coherence"] == pytest.approx(1.0, abs=1e-9)
    assert m["fail_correlation"] == pytest.approx(1.0, abs=1e-9)
    assert m["fail_thickness"] == k
    assert m["fail_moved_fraction"] == pytest.approx(block.mean())
    shares = np.asarray(m["fail_depth_share"])
    assert np.allclose(shares[:k], 1.0 / k, atol=0.03) and shares[k:].sum() == 0
    assert m["fail_style"] == ("surface" if k <= flow.SURFACE_LAYERS else "block")


def test_block_of_a_rotated_lattice_is_aligned_with_its_own_directions():
    # a crystal turned by 15°: the lattice orientation comes from its bonds, and a slip along
    # its rotated lattice vector is aligned, one along the box's x axis is not
    phi0 = math.radians(15.0)
    c, s = math.cos(phi0), math.sin(phi0)
    rot = np.array([[c, -s], [s, c]])
    pts = np.array([(2 * R_G * (i + 0.5 * (j % 2)), math.sqrt(3) * R_G * j)
                    for i in range(20) for j in range(12)]) @ rot.T
    graph = delaunay_neighbors(pts, R_G)
    angle, order = flow.bond_orientation(pts, graph, pts.shape[0])
    assert angle == pytest.approx(phi0, abs=1e-9) and order == pytest.approx(1.0, abs=1e-9)
    along = np.tile(rot @ np.array([1.0, 0.0]), (50, 1))
    assert flow.lattice_alignment(along, angle) == pytest.approx(1.0, abs=1e-9)
    assert flow.lattice_alignment(np.tile([1.0, 0.0], (50, 1)), angle) == pytest.approx(
        math.cos(6 * phi0), abs=1e-9)


def test_onset_of_a_row_climbing_at_30_degrees_reads_minus_one():
    # a row starting to slide over the next climbs at 30° to the lattice direction
    # (engine.flow.lattice_alignment): the onset scores -1, and is still a coherent block
    u = np.tile([math.cos(math.radians(30)), math.sin(math.radians(30))], (40, 1))
    assert flow.lattice_alignment(u) == pytest.approx(-1.0, abs=1e-9)
    assert flow.coherence(u) == pytest.approx(1.0)


# --------------------------------------------------------------- one surface grain rolling
def test_single_surface_grain_moving_is_surface_limited():
    before = crystal()
    top = np.flatnonzero(row_of(before) == 0)
    grain = top[top.shape[0] // 2]
    after = before.copy()
    # it rolls over its neighbour: up and along at 60°, a lattice direction
    after.pos[grain] += 2 * R_G * np.array([0.5, math.sqrt(3) / 2])
    m = failure_measures(TiltStates(before, after), R_G, 0.25 * R_G)
    assert m["fail_thickness"] == 1
    assert m["fail_surface_share"] == 1.0
    assert m["fail_moved_fraction"] == pytest.approx(1 / before.n_mobile)
    assert m["fail_style"] == "surface"
    assert m["fail_alignment"] == pytest.approx(1.0)


def test_tumbling_dimer_turned_and_rotational_share():
    # one dimer of four turned by half a turn (tumbling) and one by 10°: a quarter tumbled
    a0 = np.zeros(4)
    a1 = np.array([math.pi, math.radians(10.0), 0.0, 0.0])
    assert flow.turned_fraction(a0, a1, np.full(4, 2)) == 0.25
    assert flow.turned_fraction(a0, a1, np.full(4, 2), threshold_deg=5.0) == 0.5
    assert flow.turned_fraction(a0, a1, np.ones(4, dtype=np.int64)) == 0.0  # monomers
    # a dimer (I = 3 m r_g^2 = 0.48) spinning at omega = 0.1 and sliding at 0.1
    trans, rot = flow.kinetic_split([2.0], [0.48], [[0.1, 0.0]], [0.1])
    assert trans == pytest.approx(0.5 * 2.0 * 0.01)
    assert rot == pytest.approx(0.5 * 0.48 * 0.01)


# -------------------------------------------------------------------------- random motion
def test_random_displacements_score_low():
    rng = np.random.default_rng(7)
    n = 4000
    phi = rng.uniform(0, 2 * math.pi, n)
    u = 0.3 * np.stack([np.cos(phi), np.sin(phi)], axis=1)
    # mean of cos(6 phi) over uniform phi: 0 with std 1/sqrt(2 n) = 0.011; 4 sigma
    assert abs(flow.lattice_alignment(u)) < 4 / math.sqrt(2 * n)
    assert flow.coherence(u) < 4 / math.sqrt(n)
    # neighbours in a crystal moving at random: no correlation (a rigid one gives 1 above)
    s = crystal()
    graph = delaunay_neighbors(s.pos, R_G)
    nm = s.n_mobile
    phi = rng.uniform(0, 2 * math.pi, nm)
    u = np.stack([np.cos(phi), np.sin(phi)], axis=1)
    dot, norm = flow.displacement_correlation(u, graph, np.ones(nm, dtype=bool))
    n_bonds = norm  # |u| = 1: one per bond
    assert abs(dot / norm) < 4 / math.sqrt(n_bonds)


def test_random_block_failure_is_bulk():
    before = crystal()
    after = before.copy()
    rng = np.random.default_rng(3)
    deep = row_of(before) < 8
    phi = rng.uniform(0, 2 * math.pi, int(deep.sum()))
    after.pos[: before.n_mobile][deep] += 0.5 * np.stack([np.cos(phi), np.sin(phi)], axis=1)
    m = failure_measures(TiltStates(before, after), R_G, 0.25 * R_G)
    assert m["fail_thickness"] == 8
    assert m["fail_coherence"] < 0.2
    assert m["fail_style"] == "bulk"


def test_nothing_moved():
    s = crystal()
    m = failure_measures(TiltStates(s, s.copy()), R_G, 0.25 * R_G)
    assert m["fail_style"] == "none" and math.isnan(m["fail_thickness"])
    assert m["fail_moved_fraction"] == 0.0


# ------------------------------------------------------------------------------ pulses
def pulse_train(times, n=3000, width=8.0, height=1.0, trend=0.5):
    """V_x: a slowly decaying baseline plus Gaussian pulses at ``times`` (sampled at 1)."""
    t = np.arange(n, dtype=np.float64)
    v = trend * np.exp(-t / 2000.0)
    for t0 in times:
        v += height * np.exp(-0.5 * ((t - t0) / width) ** 2)
    return t, v


def test_periodic_pulse_train_has_the_known_count_and_no_interval_spread():
    period = 150.0
    times = 100.0 + period * np.arange(18)
    t, v = pulse_train(times)
    p = flow.find_pulses(v, 0.2)
    assert p.count == 18
    assert np.array_equal(p.peaks, times.astype(np.int64))
    assert flow.interval_spread(t, p.peaks) == pytest.approx(0.0, abs=1e-12)
    # the spans split at the troughs between pulses, where no pulse is left (on a falling
    # baseline: just before the next pulse rises)
    cuts = p.bounds[1:-1]
    assert np.all((cuts > p.peaks[:-1]) & (cuts < p.peaks[1:]))
    assert np.allclose(v[cuts], 0.5 * np.exp(-t[cuts] / 2000.0), atol=1e-3)
    # equal pulses on a baseline: each span carries about 1/18 of the energy (v^2), the first
    # and last a little more (they reach to the ends of the series)
    share = flow.largest_share(v * v, p)
    assert 1 / 18 < share < 2.5 / 18
    fluct = v - np.convolve(v, np.ones(101) / 101, mode="same")
    peak, lag = flow.autocorrelation_peak(fluct[200:2800])
    assert lag == period and peak > 0.7


def test_pulses_at_random_times_spread_like_poisson():
    rng = np.random.default_rng(11)
    gaps = rng.exponential(120.0, 200) + 40.0  # at least 40 apart: peaks stay separate
    times = 50.0 + np.cumsum(gaps)
    t, v = pulse_train(times, n=int(times[-1]) + 100, width=5.0, trend=0.0)
    p = flow.find_pulses(v, 0.2)
    assert p.count == times.shape[0]
    # std / mean of (40 + Exp(120)): 120 / 160 = 0.75; 200 intervals: about 0.06 scatter
    assert flow.interval_spread(t, p.peaks) == pytest.approx(0.75, abs=0.15)
    # noise has no autocorrelation peak to speak of
    noise = np.random.default_rng(5).normal(size=4000)
    peak, _lag = flow.autocorrelation_peak(noise)
    assert abs(peak) < 0.1


def test_small_wiggles_are_not_pulses():
    t, v = pulse_train([500.0, 1500.0])
    v = v + 0.05 * np.sin(2 * math.pi * t / 20.0)
    assert flow.find_pulses(v, 0.2).count == 2
    p = flow.find_pulses(np.full(100, 0.3), 0.2)
    assert p.count == 0 and math.isnan(flow.largest_share(np.ones(100), p))


# ------------------------------------------------------------------------ moving fraction
def test_moving_fraction_and_thickness_of_counts():
    vel = np.array([[1e-2, 0.0], [0.0, 2e-3], [5e-4, 0.0], [0.0, 0.0]])
    assert flow.moving_fraction(vel, 1e-3) == 0.5
    sums = flow.depth_sums(np.array([0, 0, 1, 5, 40, -1]))
    assert sums[0] == 2 and sums[1] == 1 and sums[5] == 1 and sums[-1] == 2
    assert flow.motion_thickness(sums) == flow.N_LAYERS  # the deep ones count
    assert flow.surface_share(sums) == pytest.approx(0.5)
    assert flow.motion_thickness(flow.depth_sums(np.zeros(10, dtype=np.int64))) == 1


# --------------------------------------------------------------- the paper's floor claim
@pytest.mark.parametrize("floor", ["rough", "smooth"])
def test_monomer_heap_flattens_on_a_smooth_floor_and_holds_on_a_rough_one(floor):
    # a triangular heap of monomers (rows of 6, 5, ..., 1) on the floor: on the lining's 30°
    # pockets it is a static pile; on a flat floor the contact forces are normal (no friction
    # at rest), so across any vertical cut the disks can only push outward — there is no
    # static pile with a slope, and the minimiser spreads it to one layer (the paper: "the
    # monomers continue to slump until their height is reduced to a single grain")
    box = Box(30.0, 20.0, floor=floor)
    y0 = floor_level(box, R_G)
    h = math.sqrt(3.0) * R_G
    coms = np.array([(10.0 + 2 * R_G * c + R_G * r + (R_G if floor == "rough" else 0.0),
                      y0 + h * r) for r in range(6) for c in range(6 - r)])
    walls, wall_id = wall_elements(box, R_G)
    s = build_state([linear_nmer(1, 2 * R_G)] * coms.shape[0], coms, np.zeros(coms.shape[0]),
                    walls, wall_id, 1.0, R_G, wall_planes(box))
    sim = Simulation(s, ContactParams())
    res = minimize(sim, MinimizeSettings(max_iterations=200_000))
    top = float(s.pos[: s.n_mobile, 1].max())
    if floor == "rough":  # a static pile with a slope (FIRE's inertia may drop the apex)
        assert res.converged and top > y0 + 3.5 * h
    else:
        assert top < y0 + 0.05  # one layer on the floor (centres at r_g)
