"""Neighbour list and force sum against the O(N²) references of tests/naive.py.

The list contract (engine/neighbors.py): rows for mobile elements only; row i holds every
element j of another grain with |r_ij| < cutoff; the half list keeps a mobile pair in the row of
the smaller index and a mobile-immobile pair in the mobile row. The forces are SPEC §1; the
naive sum is the same formula over all pairs, so it agrees to rounding: rtol 1e-12 of the
largest force (a handful of terms of similar size per element). The half list with Newton's
third law sums the same terms in another order: equal to the full gather to a few ulps
(1e-14 of the largest force).
"""

from __future__ import annotations

import numpy as np
import pytest
from naive import forces as naive_forces
from naive import neighbor_rows
from scenes import DIA, DIMER, MONOMER, R_G, TRIMER, grains

from engine import ContactParams, RunParams, Simulation
from engine.neighbors import build_neighbors


def _random_scene(seed: int, n_grain: int = 14, width: float = 6.0):
    """Random grains (monomers, dimers, trimers, random angles) in a lined box 0 < x < width,
    overlaps allowed (up to ~0.3 r_g typical), random velocities, a tilted smooth plane."""
    rng = np.random.default_rng(seed)
    shapes = list(rng.choice(np.array([MONOMER, DIMER, TRIMER], dtype=object), n_grain))
    coms = np.column_stack([rng.uniform(0.6, width - 0.6, n_grain), rng.uniform(0.3, 4.0, n_grain)])
    angles = rng.uniform(0, 2 * np.pi, n_grain)
    floor = [[x, -R_G] for x in np.arange(-R_G, width + DIA, DIA)]
    sides = [[-R_G, y] for y in np.arange(R_G, 4.5, DIA)]
    sides += [[width + R_G, y] for y in np.arange(R_G, 4.5, DIA)]
    planes = np.array([[np.sin(0.2), np.cos(0.2), -0.1]])
    st = grains(
        shapes, coms, angles, walls=floor + sides, planes=planes,
        com_vel=rng.normal(0, 0.2, (n_grain, 2)), omega=rng.normal(0, 0.5, n_grain),
    )
    return st


def _rows(start, idx, n):
    return [set(idx[start[i] : start[i + 1]].tolist()) for i in range(n)]


@pytest.mark.parametrize("half", [False, True], ids=["full", "half"])
@pytest.mark.parametrize("seed", range(12))
def test_neighbor_list_matches_naive(seed, half):
    """Every row equals the naive set, for several cutoffs (skins 0.05 .. 1.2), no duplicates;
    the returned count is the number of entries."""
    st = _random_scene(seed)
    n = st.n_mobile
    for cutoff in (DIA + 0.05, DIA + 0.16, DIA + 0.4, DIA + 1.2):
        start = np.zeros(n + 1, dtype=np.int64)
        idx = np.zeros(20 * n + 16, dtype=np.int64)
        need = build_neighbors(st.pos, st.grain_of, n, cutoff, half, start, idx)
        assert need == start[-1] <= idx.shape[0]
        got = _rows(start, idx, n)
        assert all(len(r) == start[i + 1] - start[i] for i, r in enumerate(got))
        assert got == neighbor_rows(st.pos, st.grain_of, n, cutoff, half)


def test_neighbor_list_reports_overflow():
    """A buffer that is too small is not overrun: the call returns the size it needs."""
    st = _random_scene(1)
    n = st.n_mobile
    start = np.zeros(n + 1, dtype=np.int64)
    idx = np.full(4, -7, dtype=np.int64)
    guard = np.full(8, -9, dtype=np.int64)
    buf = np.concatenate([idx, guard])
    need = build_neighbors(st.pos, st.grain_of, n, DIA + 0.16, False, start, buf[:4])
    assert need > 4
    assert np.all(buf[4:] == -9)


@pytest.mark.parametrize(
    "contact",
    [
        ContactParams(),
        ContactParams(damping_mass="reduced", gamma_s=0.7),
        ContactParams(plate_friction="coulomb", k_g=50.0),
    ],
    ids=["default", "reduced-mass", "coulomb"],
)
@pytest.mark.parametrize("mode", ["half", "full", "parallel"])
@pytest.mark.parametrize("seed", range(6))
def test_force_sum_matches_naive(seed, mode, contact):
    """Simulation.forces against naive.forces with walls, a plane and tilted gravity."""
    st = _random_scene(seed)
    st.gravity_angle = 0.3
    run = RunParams(parallel=mode == "parallel", newton3=mode == "half")
    sim = Simulation(st, contact, run)
    f = sim.forces()
    ref = naive_forces(st.pos, st.vel, st.grain_of, st.n_mobile, st.planes, contact, 0.3)
    scale = np.abs(ref).max()
    assert np.count_nonzero(np.abs(ref).sum(axis=1) > 10 * contact.gravity) > 5, "too few contacts"
    np.testing.assert_allclose(f, ref, rtol=0, atol=1e-12 * scale)


@pytest.mark.parametrize("seed", range(6))
def test_half_and_full_lists_agree_to_rounding(seed):
    """Newton-3 half list vs full gather: the same terms, another summation order."""
    st = _random_scene(seed, n_grain=20)
    f_half = Simulation(st.copy(), run=RunParams(newton3=True)).forces()
    f_full = Simulation(st.copy(), run=RunParams(newton3=False)).forces()
    f_par = Simulation(st.copy(), run=RunParams(parallel=True)).forces()
    scale = np.abs(f_full).max()
    np.testing.assert_allclose(f_half, f_full, rtol=0, atol=1e-14 * scale)
    assert np.array_equal(f_par, f_full), "parallel gather must equal the serial gather bitwise"


def test_grid_edge_rounding_keeps_contacts():
    """Floor elements at x = 0, 0.8, …, 7.2 and skin 0.4 (cutoff 1.2000000000000002):
    7.2/cutoff rounds to 5.999999999999999 (nx = 6) but 7.2*(1/cutoff) to 6.0, so the wall
    element at x = 7.2 is binned in column 6 of a 6-column grid. A monomer overlapping it must
    still feel it (naive force), and the list must hold the pair."""
    floor = [[0.8 * k, 0.0] for k in range(10)]
    st = grains([MONOMER, MONOMER], [[6.9, 0.7], [3.0, 2.5]], walls=floor)
    contact = ContactParams(gravity=0.0)
    sim = Simulation(st, contact, RunParams(skin=0.4, newton3=False))
    start, idx = sim.neighbor_list()
    assert 11 in idx[start[0] : start[1]], "the wall element at x = 7.2 is missing from row 0"
    ref = naive_forces(st.pos, st.vel, st.grain_of, st.n_mobile, st.planes, contact, 0.0)
    np.testing.assert_allclose(sim.forces(), ref, rtol=0, atol=1e-12)
