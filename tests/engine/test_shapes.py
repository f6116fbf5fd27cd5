"""Rigid clumps: mass, centre, inertia, rigid motion, torques, no self-interaction (SPEC §1).

Moment of inertia of n solid disks (mass m, radius r_g) about the clump's centre of mass:
I = Σ m (|d_i|² + r_g²/2). Dimer at spacing 2 r_g: 2 m (r_g² + r_g²/2) = 3 m r_g² = 0.48;
linear trimer: m (2 (2 r_g)² + 3 r_g²/2) = 9.5 m r_g² = 1.52 (r_g = 0.4, m = 1).
"""

from __future__ import annotations

import numpy as np
import pytest
from naive import clump_inertia
from naive import forces as naive_forces
from scenes import DIA, DIMER, MONOMER, R_G, TRIMER, grains

from engine import INTEGRATORS, ContactParams, RunParams, Shape, Simulation, bent_trimer

CLOSED = ContactParams(gravity=0.0, eta=0.0)


@pytest.mark.parametrize(
    ("shape", "inertia"),
    [(MONOMER, 0.5 * R_G**2), (DIMER, 3.0 * R_G**2), (TRIMER, 9.5 * R_G**2)],
    ids=["monomer", "dimer", "trimer"],
)
def test_mass_centre_and_inertia(shape, inertia):
    """Shape and State agree with the closed forms above (0.48, 1.52) and with the naive sum
    over world positions at a random placement, to rounding (1e-14)."""
    assert shape.mass(1.0) == shape.n_elements
    assert shape.inertia(1.0, R_G) == pytest.approx(inertia, rel=1e-14)
    np.testing.assert_allclose(shape.offsets.mean(axis=0), 0.0, atol=1e-16)
    rng = np.random.default_rng(7)
    com = rng.uniform(-3, 3, 2)
    angle = rng.uniform(0, 2 * np.pi)
    st = grains([shape], [com], [angle])
    assert st.mass[0] == shape.n_elements
    assert st.inertia[0] == pytest.approx(inertia, rel=1e-14)
    np.testing.assert_allclose(st.pos[: st.n_mobile].mean(axis=0), com, rtol=0, atol=1e-14)
    mass, i_naive = clump_inertia(st.pos[: st.n_mobile], 1.0, R_G)
    assert mass == st.mass[0]
    assert i_naive == pytest.approx(st.inertia[0], rel=1e-13)
    # neighbouring elements of a linear clump touch: spacing 2 r_g
    gaps = np.linalg.norm(np.diff(st.pos[: st.n_mobile], axis=0), axis=1)
    np.testing.assert_allclose(gaps, DIA, rtol=1e-14)


def test_spec_inertia_values():
    """SPEC §1 quotes dimer 0.48 and trimer 1.52 at r_g = 0.4."""
    assert DIMER.inertia(1.0, 0.4) == pytest.approx(0.48, rel=1e-14)
    assert TRIMER.inertia(1.0, 0.4) == pytest.approx(1.52, rel=1e-14)
    bent = bent_trimer(DIA, 120.0)
    assert bent.inertia(1.0, R_G) == pytest.approx(clump_inertia(bent.offsets, 1.0, R_G)[1])


@pytest.mark.parametrize("shape", [DIMER, TRIMER], ids=["dimer", "trimer"])
@pytest.mark.parametrize("integrator", INTEGRATORS)
def test_free_clump_moves_rigidly(shape, integrator):
    """No forces: V and ω constant, X = X0 + V t and θ = θ0 + ω t (both schemes are exact for
    constant velocities), the elements keep their body offsets (distances 2 r_g) and move at
    V + ω × d. Rounding only (1e-12 over 1000 steps)."""
    v = np.array([0.05, -0.02])
    w = 0.7
    st = grains([shape], [[1.0, 2.0]], [0.3], com_vel=[v], omega=[w])
    sim = Simulation(st, CLOSED, RunParams(integrator=integrator))
    sim.run(1000)
    t = st.time
    np.testing.assert_allclose(st.com[0], [1.0, 2.0] + v * t, rtol=0, atol=1e-12)
    assert st.angle[0] == pytest.approx(0.3 + w * t, abs=1e-12)
    n = st.n_mobile
    gaps = np.linalg.norm(np.diff(st.pos[:n], axis=0), axis=1)
    np.testing.assert_allclose(gaps, DIA, rtol=1e-12)
    d = st.pos[:n] - st.com[0]
    np.testing.assert_allclose(st.vel[:n, 0], v[0] - w * d[:, 1], atol=1e-14)
    np.testing.assert_allclose(st.vel[:n, 1], v[1] + w * d[:, 0], atol=1e-14)


def test_off_centre_contact_torque_statics():
    """A horizontal dimer at the origin pressed from below at its right element (overlap δ):
    force k_g m δ upwards on the dimer, torque d × F = r_g k_g m δ (counter-clockwise),
    exactly as the naive sum gives; the monomer gets −k_g m δ and no torque."""
    delta = 0.01
    st = grains([DIMER, MONOMER], [[0.0, 0.0], [R_G, -DIA + delta]])
    sim = Simulation(st, CLOSED, RunParams())
    loads = sim.grain_loads()
    k = CLOSED.k_g
    np.testing.assert_allclose(loads[0], [0.0, k * delta, R_G * k * delta], rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(loads[1, :2], [0.0, -k * delta], rtol=1e-12, atol=1e-15)
    f = naive_forces(st.pos, st.vel, st.grain_of, st.n_mobile, st.planes, CLOSED, 0.0)
    np.testing.assert_allclose(sim.forces(), f, rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("integrator", INTEGRATORS)
def test_off_centre_impact_spins_clump_the_right_way(integrator):
    """A monomer moving up hits the right end of a horizontal dimer from below (γ_s = 0):
    afterwards the dimer moves up and spins counter-clockwise, and its spin angular momentum
    is the lever arm times its momentum, I ω = r_g M V_y. The dimer turns by at most
    Δθ = ω t_c (t_c ≤ 0.6) during the contact; the lever arm r_g cos θ and the tilt of the
    normal change the ratio only at second order, so |ratio − 1| ≤ Δθ² (≈ 5e-3; measured 2e-5).
    """
    contact = ContactParams(gamma_s=0.0, gravity=0.0, eta=0.0)
    st = grains([DIMER, MONOMER], [[0.0, 0.0], [R_G, -DIA - 0.02]], com_vel=[[0, 0], [0, 0.2]])
    sim = Simulation(st, contact, RunParams(dt=0.001, integrator=integrator))
    sim.run(2000)
    vy, w = st.com_vel[0, 1], st.omega[0]
    assert vy > 0.0 and w > 0.0
    dtheta = w * 0.6
    ratio = st.inertia[0] * w / (R_G * st.mass[0] * vy)
    assert abs(ratio - 1.0) <= dtheta**2


def test_elements_of_one_grain_never_interact():
    """A clump whose elements overlap (spacing 0.5 < 2 r_g) feels no force from itself: no
    same-grain neighbour entries, zero force without gravity, and it does not move; against
    another grain only the inter-grain contact acts (naive sum)."""
    squashed = Shape("squashed-trimer", np.array([[-0.5, 0.0], [0.0, 0.0], [0.5, 0.0]]))
    st = grains([squashed, DIMER, TRIMER], [[0.0, 0.0], [0.0, 1.5], [0.2, -1.3]], [0.0, 0.4, 0.1])
    sim = Simulation(st, CLOSED, RunParams(newton3=False))
    start, idx = sim.neighbor_list()
    for i in range(st.n_mobile):
        row = idx[start[i] : start[i + 1]]
        assert np.all(st.grain_of[row] != st.grain_of[i])
    alone = grains([squashed], [[0.0, 0.0]])
    sim_alone = Simulation(alone, CLOSED, RunParams())
    assert np.all(sim_alone.forces() == 0.0)
    before = alone.pos.copy()
    sim_alone.run(100)
    assert np.array_equal(alone.pos, before)
    pressed = grains([squashed, MONOMER], [[0.0, 0.0], [0.5, DIA - 0.01]])
    sim_p = Simulation(pressed, CLOSED, RunParams())
    f = naive_forces(pressed.pos, pressed.vel, pressed.grain_of, 4, pressed.planes, CLOSED, 0.0)
    np.testing.assert_allclose(sim_p.forces(), f, rtol=1e-12, atol=1e-15)
    assert np.all(f[:2] == 0.0)
    assert f[2, 1] < 0.0 < f[3, 1]
