"""Overdamped dynamics (RunParams.dynamics = 'overdamped'): inertia dropped, every grain in
force balance F(x, v) = 0 each step (kernels, "overdamped dynamics").

Analytic values, gravity off, two elements pressed to overlap delta along x:
    two mobile monomers: eta v_1 + gamma_d (v_1 - v_2) = -k_g delta and v_2 = -v_1, so
        d delta/dt = -lambda delta, lambda = 2 k_g / (eta + 2 gamma_d),
    a monomer against an immobile element: lambda = k_g / (eta + gamma),
with gamma_d = gamma (element mass) or gamma/2 (reduced mass). The contact law is linear in
delta while the pair touches, so explicit Euler in the positions gives exactly
delta_n = delta_0 (1 - lambda dt)^n (to rounding, 1e-12 relative), and against the continuous
exp(-lambda t) the log error is first order: |ln(delta_n/delta_0) + lambda t| <= lambda^2 dt t.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scenes import DIA, DIMER, MONOMER, R_G, grains, upright_column
from test_protocols import _pocket_packing

from engine import (
    Box,
    ContactParams,
    DetectorSettings,
    ParameterError,
    PrepareSettings,
    RunParams,
    Simulation,
    StepTooLarge,
    TiltSettings,
    check_dt,
    linear_nmer,
    prepare,
    tilt,
)
from engine.stability import (
    OVERDAMPED_MOVE,
    OVERDAMPED_SAFETY,
    overdamped_critical_dt,
    overdamped_linear_bound,
)

DELTA0 = 0.05


def _relax(state, contact, dt, steps, newton3=True):
    sim = Simulation(state, contact, RunParams(dt=dt, dynamics="overdamped", newton3=newton3))
    sim.run(steps)
    return sim


@pytest.mark.parametrize("newton3", [True, False])
@pytest.mark.parametrize(
    ("k_g", "gamma", "damping_mass"),
    [(20.0, 2.4, "element"), (20.0, 2.4, "reduced"), (100.0, 0.5, "element"), (5.0, 10.0,
                                                                                 "element")],
)
def test_two_element_overlap_relaxes_at_the_analytic_rate(k_g, gamma, damping_mass, newton3):
    contact = ContactParams(k_g=k_g, gamma=gamma, gravity=0.0, damping_mass=damping_mass)
    gamma_d = gamma * (0.5 if damping_mass == "reduced" else 1.0)
    lam = 2.0 * k_g / (contact.eta + 2.0 * gamma_d)
    dt = 0.02 / lam  # 2 % of the relaxation time
    steps = 100  # t = 2 / lambda: overlap falls to ~e^-2, still in contact
    st = grains([MONOMER, MONOMER], [[0.0, 0.0], [DIA - DELTA0, 0.0]])
    _relax(st, contact, dt, steps, newton3)
    delta = DIA - (st.pos[1, 0] - st.pos[0, 0])
    assert delta == pytest.approx(DELTA0 * (1.0 - lam * dt) ** steps, rel=1e-12)
    t = steps * dt
    assert abs(math.log(delta / DELTA0) + lam * t) <= lam**2 * dt * t
    # force balance: equal and opposite velocities, the centre does not move
    assert st.vel[0, 0] == pytest.approx(-st.vel[1, 0], rel=1e-12)
    assert st.pos[0, 0] + st.pos[1, 0] == pytest.approx(DIA - DELTA0, abs=1e-14)
    np.testing.assert_array_equal(st.pos[:, 1], 0.0)


def test_overlap_with_an_immobile_element_relaxes_at_its_rate():
    contact = ContactParams(gravity=0.0)
    lam = contact.k_g / (contact.eta + contact.gamma)
    dt, steps = 0.02 / lam, 100
    st = grains([MONOMER], [[DIA - DELTA0, 0.0]], walls=[[0.0, 0.0]])
    _relax(st, contact, dt, steps)
    delta = DIA - st.pos[0, 0]
    assert delta == pytest.approx(DELTA0 * (1.0 - lam * dt) ** steps, rel=1e-12)


@pytest.mark.parametrize("shapes", [[MONOMER] * 8, [MONOMER, DIMER, MONOMER]])
def test_column_settles_to_the_same_static_overlaps(shapes):
    """Statics do not depend on the dynamics: the overdamped column ends at k_g m delta =
    weight above, as the inertial one does (tests/engine/test_static_column.py)."""
    contact = ContactParams()
    st = upright_column(shapes, "plane")
    sim = Simulation(st, contact, RunParams(dynamics="overdamped", dt=0.05))
    sim.run(100_000, until=lambda s: s.max_speed() < 1e-13, until_every=200)
    assert sim.max_speed() < 1e-13
    n = st.n_mobile
    y = st.pos[:n, 1]
    unit = contact.gravity / contact.k_g
    assert R_G - y[0] == pytest.approx(n * unit, abs=1e-10)
    gaps = np.diff(y)
    touching = np.abs(gaps - DIA) > 1e-9  # inter-grain contacts (inside a clump: exactly DIA)
    expected = (n - 1 - np.arange(n - 1)) * unit
    np.testing.assert_allclose((DIA - gaps)[touching], expected[touching], atol=1e-10)
    np.testing.assert_allclose(st.angle, np.pi / 2, atol=1e-12)


def test_dimer_pushed_off_centre_turns_the_right_way():
    """A horizontal dimer whose right element is pressed from below by an immobile element
    turns counter-clockwise (positive omega) and drifts up, with no gravity."""
    contact = ContactParams(gravity=0.0)
    st = grains([DIMER], [[0.0, 0.0]], walls=[[R_G, -(DIA - DELTA0)]])
    _relax(st, contact, 0.01, 1)
    assert st.omega[0] > 0.0
    assert st.com_vel[0, 1] > 0.0


def test_limit_without_contact_damping():
    """gamma = gamma_s = 0: C = eta, K_max <= 12 k_g (six contacts, Gershgorin), so the bound
    is 2 eta / (12 k_g), times OVERDAMPED_SAFETY."""
    c = ContactParams(gamma=0.0, gamma_s=0.0)
    assert overdamped_critical_dt(c) == pytest.approx(
        OVERDAMPED_SAFETY * c.eta / (6.0 * c.k_g), rel=1e-12)


def test_soft_strongly_damped_contacts_are_limited_by_the_move_per_step():
    """k_g = 1, gamma = 100: the linear bound allows dt = 100, where a grain at the terminal
    speed g/eta would cross 1.9 diameters per step; the limit is 0.1 r_g eta / g instead, and a
    lattice pile tilted to 25° runs stably at 0.9 of it."""
    c = ContactParams(k_g=1.0, gamma=100.0, gamma_s=100.0)
    move = OVERDAMPED_MOVE * c.radius * c.eta / c.gravity
    assert overdamped_critical_dt(c) == pytest.approx(move, rel=1e-12)
    assert OVERDAMPED_SAFETY * overdamped_linear_bound(c) > 20 * move
    pk = prepare(Box(width=6.4, height=10.0), linear_nmer(1, DIA),
                 settings=PrepareSettings(method="lattice", n_elements=60), seed=0)
    st = pk.state.copy()
    st.gravity_angle = math.radians(25.0)
    dt = 0.9 * overdamped_critical_dt(c)
    # energy checks every 50 steps: the potential energy must not grow (it did not misfire)
    sim = Simulation(st, c, RunParams(dt=dt, dynamics="overdamped", energy_check_every=50))
    sim.run(round(2000.0 / dt))
    assert sim.max_overlap < 0.5 * R_G
    assert np.all(np.isfinite(st.pos))


def test_step_beyond_the_overdamped_limit_is_refused_and_names_it():
    c = ContactParams()
    limit = overdamped_critical_dt(c)
    assert check_dt(c, RunParams(dt=0.5 * limit, dynamics="overdamped")) == limit
    with pytest.raises(StepTooLarge, match="of the overdamped dynamics"):
        check_dt(c, RunParams(dt=1.01 * limit, dynamics="overdamped"))


@pytest.mark.parametrize("aspect", [1, 2])
def test_flowing_pile_just_below_the_limit_stays_stable(aspect):
    """A 60-element lattice pile tilted to 25° (the top flows) at 0.95 of the refused step:
    runs 300 time units without a blow-up and ends with every element inside the box."""
    c = ContactParams()
    box = Box(width=6.4, height=10.0)
    pk = prepare(box, linear_nmer(aspect, DIA),
                 settings=PrepareSettings(method="lattice", n_elements=60), seed=0)
    st = pk.state.copy()
    st.gravity_angle = math.radians(25.0)
    dt = 0.95 * overdamped_critical_dt(c)
    sim = Simulation(st, c, RunParams(dt=dt, dynamics="overdamped"))
    sim.run(round(300.0 / dt))
    assert sim.max_overlap < 0.1 * R_G
    assert np.all(np.isfinite(st.pos))
    x = st.pos[: st.n_mobile, 0]
    assert x.min() > 0.0 and x.max() < box.width


@pytest.mark.parametrize(
    ("kw", "key"), [({"plate_friction": "coulomb"}, "plate_friction"), ({"eta": 0.0}, "eta")]
)
def test_contact_laws_the_overdamped_solve_cannot_use_are_refused(kw, key):
    st = grains([MONOMER], [[0.0, 0.0]])
    with pytest.raises(ParameterError, match=rf"RunParams.dynamics = 'overdamped'; allowed: "
                                             rf"'inertial' with {key} = "):
        Simulation(st, ContactParams(**kw), RunParams(dynamics="overdamped"))


def test_unknown_dynamics_names_the_allowed_values():
    with pytest.raises(ValueError, match="allowed: \\('inertial', 'overdamped'\\)"):
        RunParams(dynamics="brownian")


def test_single_monomer_escapes_its_pocket_at_the_geometric_angle():
    """Static angles are geometric, whatever the dynamics: the overdamped grain in the 30°
    floor pocket fails at the same step as the inertial one (tests/engine/test_protocols.py)."""
    det = DetectorSettings(min_elements=1, min_fraction=1e-9, moving_at_cap=True)
    res = tilt(_pocket_packing(), run=RunParams(dynamics="overdamped", dt=0.05),
               settings=TiltSettings(mode="steps", step=0.25, max_angle=35.0, detector=det))
    assert res.found == 1
    assert 30.0 <= res.theta_s <= 30.25
