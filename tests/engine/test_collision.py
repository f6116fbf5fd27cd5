"""Head-on collisions against the analytic linear contact of SPEC §1 (engine.stability).

Relative coordinate s = |r_ij| − 2 r_g (< 0 in contact), gravity and drag off:
    s'' = −k_eff s − c_eff s'   while s < 0,
with (k_eff, c_eff) = (2 k_g, 2 γ) for two mobile monomers (reduced mass m/2) and (k_g, γ) against
an immobile element or a flat wall (whose spring is the penetration r_g − d). Restitution
e = exp(−πζ/√(1−ζ²)) and contact time t_c = π/(ω_0 √(1−ζ²)), ω_0 = √k_eff, ζ = c_eff/(2ω_0).

Error model of the discrete runs (derived in the docstrings below, checked over the phase of the
contact start, i.e. where the first touching instant falls between two steps):
  * the damping force −c_eff s' jumps at contact onset (by c_eff u) and at separation (by
    c_eff e u); each instant is resolved only to a step, so e_h has a first-order error for both
    integrators, a square wave in the phase whose span is c_eff h e;
  * 'euler' evaluates the damping with the lagged velocity (backward difference), which to first
    order is the modified equation (1 − c h/2) s'' + c s' + k s = 0: ζ grows by ζ c h / 4, so
    e_h/e − 1 gains −κ_e c h, κ_e = πζ/(4(1−ζ²)^{3/2}), and t_c gains −κ_t h,
    κ_t = (t_c c/4)(1 − 2ζ²)/(1 − ζ²);
  * 'verlet' is second order inside the contact; the contact time (taken from the free flights,
    which are exact) has no first-order phase error.
A next-order allowance (ω_0 h relative) covers the O(h²) terms.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from naive import damped_oscillator
from scenes import DIA, MONOMER, R_G, grains

from engine import (
    INTEGRATORS,
    ContactParams,
    RunParams,
    Simulation,
    pair_contact,
    wall_contact,
)

PARTNERS = ("mobile", "immobile", "plane")
# (k_g, gamma): SPEC default, stiffer, weakly damped, soft and strongly damped, stiff and damped
CONTACTS = [(20.0, 2.4), (50.0, 2.4), (20.0, 0.6), (5.0, 1.5), (100.0, 6.0)]


def _closed(k_g: float = 20.0, gamma: float = 2.4, gamma_s: float = 1.2) -> ContactParams:
    """The force law without gravity and plate drag (the two-body problem of SPEC §1)."""
    return ContactParams(k_g=k_g, gamma=gamma, gamma_s=gamma_s, gravity=0.0, eta=0.0)


def _linear(contact: ContactParams, partner: str) -> tuple[float, float]:
    """(k_eff, c_eff) of the relative coordinate [1/time², 1/time]."""
    if partner == "mobile":
        md = 0.5 if contact.damping_mass == "reduced" else 1.0
        return 2.0 * contact.k_g, 2.0 * contact.gamma * md
    return contact.k_g, contact.gamma


def _analytic(contact: ContactParams, partner: str):
    return pair_contact(contact) if partner == "mobile" else wall_contact(contact)


def _approach(partner: str, s0: float, speed: float):
    """A scene where the surfaces are s0 apart (s0 < 0: overlapping) and close at ``speed``.

    Returns (state, gap(state) -> s, closing velocity(state) -> ds/dt).
    """
    if partner == "mobile":
        x = R_G + 0.5 * s0
        st = grains(
            [MONOMER, MONOMER], [[-x, 0.0], [x, 0.0]],
            com_vel=[[0.5 * speed, 0.0], [-0.5 * speed, 0.0]],
        )
        return (
            st,
            lambda s: float(s.pos[1, 0] - s.pos[0, 0]) - DIA,
            lambda s: float(s.vel[1, 0] - s.vel[0, 0]),
        )
    if partner == "immobile":
        st = grains([MONOMER], [[-DIA - s0, 0.0]], walls=[[0.0, 0.0]], com_vel=[[speed, 0.0]])
        return st, lambda s: float(-s.pos[0, 0]) - DIA, lambda s: float(-s.vel[0, 0])
    # flat wall x <= 0, i.e. the row (n_x, n_y, c) = (-1, 0, 0): n.x >= c
    st = grains(
        [MONOMER], [[-R_G - s0, 0.0]], planes=np.array([[-1.0, 0.0, 0.0]]),
        com_vel=[[speed, 0.0]],
    )
    return st, lambda s: float(-s.pos[0, 0]) - R_G, lambda s: float(-s.vel[0, 0])


def _collide(contact, partner, integrator, dt, gap, speed):
    """Run one head-on collision; return (restitution, contact time).

    The contact time is measured between the two free flights, which the integrators
    reproduce exactly: start = gap/speed, end = t − s(t)/s'(t) after separation.
    """
    st, gap_of, rate_of = _approach(partner, gap, speed)
    t_on = gap / speed
    t_c = _analytic(contact, partner).t_c
    sim = Simulation(st, contact, RunParams(dt=dt, integrator=integrator))
    sim.run(math.ceil((t_on + 1.5 * t_c + 0.05) / dt))
    rate = rate_of(st)
    assert gap_of(st) > 0.0 and rate > 0.0, "the pair did not separate"
    t_end = st.time - gap_of(st) / rate
    return rate / speed, t_end - t_on


def _kappas(contact: ContactParams, partner: str, integrator: str) -> tuple[float, float]:
    """First-order coefficients (κ_e, κ_t) of the lagged-velocity damping of 'euler'."""
    if integrator != "euler":
        return 0.0, 0.0
    _k_eff, c_eff = _linear(contact, partner)
    v = _analytic(contact, partner)
    z = v.zeta
    kappa_e = math.pi * z / (4.0 * (1.0 - z * z) ** 1.5)
    kappa_t = v.t_c * c_eff / 4.0 * (1.0 - 2.0 * z * z) / (1.0 - z * z)
    return kappa_e, kappa_t


def _check_restitution_and_contact_time(contact, integrator, partner):
    """The bounds of test_head_on_restitution_and_contact_time, over dt and phases."""
    ref = _analytic(contact, partner)
    k_eff, c_eff = _linear(contact, partner)
    kappa_e, kappa_t = _kappas(contact, partner, integrator)
    speed = 0.1
    worst_e = 0.0
    for dt in (0.01, 0.005, 0.0025):
        w0h = math.sqrt(k_eff) * dt
        tol_e = c_eff * dt * (1.0 + kappa_e + w0h)
        tol_t = dt * (kappa_t + w0h)
        for phase in np.arange(8) / 8.0:
            gap = speed * dt * (2.0 + phase)
            e_h, t_h = _collide(contact, partner, integrator, dt, gap, speed)
            err_e = abs(e_h / ref.restitution - 1.0)
            err_t = abs(t_h - ref.t_c)
            assert err_e <= tol_e, (dt, phase, e_h, ref.restitution, tol_e)
            assert err_t <= tol_t, (dt, phase, t_h, ref.t_c, tol_t)
            worst_e = max(worst_e, err_e / tol_e)
    # the bound is not vacuous: the phase sweep reaches a good part of it (measured 0.5-0.9)
    assert worst_e > 0.3


def test_spec_default_values():
    """SPEC §1: e ≈ 0.276, t_c ≈ 0.537 for a mobile pair at the defaults; the immobile-partner
    values follow from k_eff = k_g, c_eff = γ (ω_0 = √20, ζ = 2.4/(2√20))."""
    c = ContactParams()
    pair = pair_contact(c)
    assert pair.omega0 == pytest.approx(math.sqrt(40.0), rel=1e-14)
    assert pair.zeta == pytest.approx(2.4 / math.sqrt(40.0), rel=1e-14)
    assert pair.restitution == pytest.approx(0.276, abs=5e-4)
    assert pair.t_c == pytest.approx(0.537, abs=5e-4)
    wall = wall_contact(c)
    z = 2.4 / (2.0 * math.sqrt(20.0))
    assert wall.t_c == pytest.approx(math.pi / (math.sqrt(20.0) * math.sqrt(1 - z * z)), rel=1e-14)
    e_wall = math.exp(-math.pi * z / math.sqrt(1 - z * z))
    assert wall.restitution == pytest.approx(e_wall, rel=1e-14)
    # reduced-mass switch of SPEC §1: 0.545 for the pair
    assert pair_contact(ContactParams(damping_mass="reduced")).restitution == pytest.approx(
        0.545, abs=5e-4
    )


@pytest.mark.parametrize("partner", PARTNERS)
@pytest.mark.parametrize("integrator", INTEGRATORS)
@pytest.mark.parametrize(("k_g", "gamma"), CONTACTS)
def test_head_on_restitution_and_contact_time(k_g, gamma, integrator, partner):
    """Restitution and contact time within a bound proportional to dt, over contact phases.

    Bounds, h = dt, for every phase of the contact start (8 phases per step, h = 0.01, 0.005,
    0.0025):
        |e_h/e − 1|  ≤ c_eff h (1 + κ_e + ω_0 h),
        |t_c,h − t_c| ≤ h (κ_t + ω_0 h),
    (κ_e = κ_t = 0 for 'verlet'; module docstring). The 1 is the square-wave span of the
    onset/separation jumps of the damping force, c_eff h e, relative to e.
    """
    _check_restitution_and_contact_time(_closed(k_g, gamma), integrator, partner)


@pytest.mark.parametrize("partner", PARTNERS)
@pytest.mark.parametrize("integrator", INTEGRATORS)
def test_restitution_independent_of_impact_speed(integrator, partner):
    """The contact is linear, so scaling speed and gap together scales the discrete trajectory:
    e_h is the same for impact speeds 0.02, 0.2 and 1 to rounding (SPEC §1: 'independent of
    impact speed'). Rounding: overlaps ~1e-4 of positions ~1 over ~100 steps, ≤ 1e-9."""
    contact = _closed()
    dt = 0.01
    values = [
        _collide(contact, partner, integrator, dt, speed * 0.0237, speed)[0]
        for speed in (0.02, 0.2, 1.0)
    ]
    assert values == pytest.approx([values[0]] * 3, rel=1e-9)


@pytest.mark.parametrize("partner", PARTNERS)
@pytest.mark.parametrize("integrator", INTEGRATORS)
@pytest.mark.parametrize(("k_g", "gamma"), CONTACTS[:4])
def test_order_inside_contact(k_g, gamma, integrator, partner):
    """Integrator order on the smooth part of a contact.

    The pair starts in contact (overlap 1e-9, so the force acts from step 0 — exactly
    touching counts as apart, SPEC: 'interact when |r_ij| < 2 r_g') and closing at u = 0.1;
    s(t) is compared with the exact damped oscillator at the common times t ≤ 0.8 t_c, where
    nothing switches. The error must fall by 2^p per halving of dt, p = 1 (euler) and
    p = 2 (verlet), over three halvings from 0.01: ratio 2^p (1 ± 0.1), the next-order term
    being O(ω_0 h) ≤ 0.1 relative at the coarsest step.
    """
    contact = _closed(k_g, gamma)
    k_eff, c_eff = _linear(contact, partner)
    t_c = _analytic(contact, partner).t_c
    u = 0.1
    dts = [0.01, 0.005, 0.0025, 0.00125]
    n_coarse = math.floor(0.8 * t_c / dts[0])
    t = dts[0] * np.arange(1, n_coarse + 1)
    errors = []
    for dt in dts:
        st, gap_of, _ = _approach(partner, -1e-9, u)
        s0 = gap_of(st)
        sim = Simulation(st, contact, RunParams(dt=dt, integrator=integrator))
        sub = round(dts[0] / dt)
        s = []
        for _ in range(n_coarse):
            sim.run(sub)
            s.append(gap_of(st))
        exact, _ = damped_oscillator(s0, -u, k_eff, c_eff, t)
        assert np.all(exact < 0.0)
        errors.append(float(np.max(np.abs(np.array(s) - exact))))
    ratios = np.array(errors[:-1]) / np.array(errors[1:])
    order = 1 if integrator == "euler" else 2
    assert ratios == pytest.approx(2.0**order, rel=0.1), ratios


@pytest.mark.parametrize("partner", ["mobile", "immobile"])
@pytest.mark.parametrize("integrator", INTEGRATORS)
def test_reduced_mass_damping_switch(integrator, partner):
    """damping_mass = 'reduced' (SPEC §1): a mobile pair damps with m/2, c_eff = γ, e = 0.545;
    against an immobile element (infinitely heavy) nothing changes. Same bounds as above."""
    contact = ContactParams(damping_mass="reduced", gravity=0.0, eta=0.0)
    if partner == "mobile":
        assert pair_contact(contact).restitution == pytest.approx(0.545, abs=5e-4)
    else:
        assert wall_contact(contact) == wall_contact(ContactParams())
    _check_restitution_and_contact_time(contact, integrator, partner)
