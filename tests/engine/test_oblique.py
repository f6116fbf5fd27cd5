"""Oblique collisions: the shear term against its analytic effect (SPEC §1).

During a contact the elastic and normal-damping forces are central (along r_ij), so the
relative angular momentum per unit reduced mass, ℓ = r × u (r = r_j − r_i, u = dr/dt), changes
only through the shear force: since elements do not rotate, r × r'' = −c_t |r| (u·t) = −c_t ℓ,
i.e. ℓ' = −c_t ℓ exactly, with c_t = 2 γ_s for a mobile pair and γ_s against an immobile element
(engine.stability.tangential_decay_rate). ℓ = |r| v_t, and |r| = 2 r_g at both ends of the
contact, so the tangential relative velocity in the contact frame decays by exp(−c_t τ) over a
contact of duration τ — with no small-angle assumption: the rotation of the normal during the
contact drops out. ℓ is constant in free flight, so it can be read at any time before and after.
τ = t_c of the head-on contact up to the centrifugal coupling, O((v_t/v_n)²); we use
v_t/v_n = 0.05.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from naive import two_body_contact
from scenes import DIA, MONOMER, R_G, grains

from engine import (
    INTEGRATORS,
    ContactParams,
    RunParams,
    Simulation,
    pair_contact,
    tangential_decay_rate,
    wall_contact,
)

PARTNERS = ("mobile", "immobile", "plane")


def _cross(a, b) -> float:
    return float(a[0] * b[1] - a[1] * b[0])


def _closed(gamma_s: float) -> ContactParams:
    return ContactParams(gamma_s=gamma_s, gravity=0.0, eta=0.0)


def _oblique(partner: str, u_in, t_pre: float):
    """Scene whose contact starts after t_pre at r = (2 r_g, 0) with relative velocity u_in.

    Returns (state, relative (r, u) of the state). For the plane (x <= 0 is the solid, the disk
    touches when its centre is r_g from it) r is the centre-to-wall vector and u = −v.
    """
    u_in = np.asarray(u_in, dtype=np.float64)
    if partner == "plane":
        x0 = np.array([-R_G, 0.0]) + u_in * t_pre
        st = grains(
            [MONOMER], [x0], planes=np.array([[-1.0, 0.0, 0.0]]), com_vel=[-u_in]
        )

        def rel(s):
            return -s.pos[0].copy(), -s.vel[0].copy()

        return st, rel
    r0 = np.array([DIA, 0.0]) - u_in * t_pre
    if partner == "mobile":
        st = grains([MONOMER, MONOMER], [-0.5 * r0, 0.5 * r0], com_vel=[-0.5 * u_in, 0.5 * u_in])
        return st, lambda s: (s.pos[1] - s.pos[0], s.vel[1] - s.vel[0])
    st = grains([MONOMER], [-r0], walls=[[0.0, 0.0]], com_vel=[-u_in])
    return st, lambda s: (s.pos[1] - s.pos[0], -s.vel[0].copy())


def _values(contact: ContactParams, partner: str) -> tuple[float, float, float]:
    """(t_c, c_t, ω_0) of the contact [time, 1/time, 1/time]."""
    wall = partner != "mobile"
    v = wall_contact(contact) if wall else pair_contact(contact)
    return v.t_c, tangential_decay_rate(contact, against_wall=wall), v.omega0


def _tangential(partner: str, r, u) -> float:
    """ℓ = r × u for a pair or an element; the tangential velocity for the plane (fixed t)."""
    if partner == "plane":
        return float(u[1])
    return _cross(r, u)


def _run_contact(contact, partner, integrator, dt, u_in, t_pre, count_steps=False):
    """Run through one contact; return (ℓ_in, ℓ_out, number of force evaluations in contact)."""
    st, rel = _oblique(partner, u_in, t_pre)
    l_in = _tangential(partner, *rel(st))
    t_c = _values(contact, partner)[0]
    n_steps = math.ceil((t_pre + 1.3 * t_c + 0.05) / dt)
    sim = Simulation(st, contact, RunParams(dt=dt, integrator=integrator))
    n_contact = 0
    if count_steps:
        for _ in range(n_steps):
            # 'euler' evaluates the forces at the positions before the step
            n_contact += int(np.any(_overlaps(st, partner)))
            sim.run(1)
    else:
        sim.run(n_steps)
    assert not np.any(_overlaps(st, partner)), "still in contact"
    return l_in, _tangential(partner, *rel(st)), n_contact


def _overlaps(st, partner):
    if partner == "plane":
        return np.array([-st.pos[0, 0] < R_G])
    d = st.pos[1] - st.pos[0]
    return np.array([d @ d < DIA * DIA])


@pytest.mark.parametrize("partner", PARTNERS)
@pytest.mark.parametrize("gamma_s", [0.5, 1.2, 3.0])
def test_euler_shear_decay_is_exact_per_step(gamma_s, partner):
    """Semi-implicit Euler: ℓ_{n+1} = r_n × (u_n + h a_n) = ℓ_n (1 − c_t h) exactly in contact
    (r_{n+1} × u_{n+1} = r_n × u_{n+1}; the normal forces have no moment). So
    ℓ_out/ℓ_in = (1 − c_t h)^N, N the number of steps whose force saw the overlap: to rounding,
    rtol 1e-12, for a 45° collision (the normal turns by 7–11°)."""
    contact = _closed(gamma_s)
    c_t = _values(contact, partner)[1]
    dt = 0.01
    u_in = np.array([-0.3, 0.3])
    l_in, l_out, n = _run_contact(contact, partner, "euler", dt, u_in, 0.0237, count_steps=True)
    assert n > 20
    assert l_out / l_in == pytest.approx((1.0 - c_t * dt) ** n, rel=1e-12)


@pytest.mark.parametrize("partner", PARTNERS)
@pytest.mark.parametrize("integrator", INTEGRATORS)
@pytest.mark.parametrize("gamma_s", [0.5, 1.2, 3.0])
def test_shear_decay_over_contact_matches_analytic(gamma_s, integrator, partner):
    """ℓ_out/ℓ_in = D = exp(−c_t t_c) (module docstring) within a bound ∝ dt, over 8 phases of
    the contact start and h = 0.01, 0.005, 0.0025:
        |ratio/D − 1| ≤ c_t h (1 + K + ω_0 h),
    1 = span of the onset/separation jumps of the shear force resolved to a step (as for the
    normal restitution); K = 0 for 'verlet'; for 'euler' the exact per-step factor (1 − c_t h)
    adds c_t t_c/2 (ln(1 − x) = −x − x²/2) and its contact-time shift κ_t h adds κ_t
    (test_collision); ω_0 h allows the next order.
    """
    contact = _closed(gamma_s)
    t_c, c_t, w0 = _values(contact, partner)
    zeta = (wall_contact(contact) if partner != "mobile" else pair_contact(contact)).zeta
    c_n = contact.gamma if partner != "mobile" else 2.0 * contact.gamma
    kappa_t = t_c * c_n / 4.0 * (1.0 - 2.0 * zeta**2) / (1.0 - zeta**2)
    k_extra = kappa_t + c_t * t_c / 2.0 if integrator == "euler" else 0.0
    target = math.exp(-c_t * t_c)
    u_in = np.array([-0.1, 0.005])
    for dt in (0.01, 0.005, 0.0025):
        tol = c_t * dt * (1.0 + k_extra + w0 * dt)
        for phase in np.arange(8) / 8.0:
            l_in, l_out, _ = _run_contact(
                contact, partner, integrator, dt, u_in, dt * (2.0 + phase)
            )
            err = abs(l_out / l_in / target - 1.0)
            assert err <= tol, (dt, phase, l_out / l_in, target, tol)


@pytest.mark.parametrize("partner", ["mobile", "immobile"])
def test_reference_obeys_exact_shear_law(partner):
    """The independent DOP853 solution of naive.two_body_contact satisfies ℓ_out = ℓ_in
    exp(−c_t τ) for a 45° collision (the solver tolerance, 1e-12, is the only error)."""
    contact = _closed(1.2)
    c_t = _values(contact, partner)[1]
    r_in = np.array([DIA, 0.0])
    u_in = np.array([-0.3, 0.3])
    res = two_body_contact(contact, r_in, u_in, wall=partner != "mobile")
    r_out = DIA * res.n_out
    ratio = _cross(r_out, res.u_out) / _cross(r_in, u_in)
    assert ratio == pytest.approx(math.exp(-c_t * res.duration), rel=1e-8)


@pytest.mark.parametrize("partner", ["mobile", "immobile"])
@pytest.mark.parametrize("integrator", INTEGRATORS)
def test_oblique_collision_against_reference(integrator, partner):
    """45° impact (the normal turns by 7° for a pair, 11° against an immobile element during
    the contact): the outgoing relative velocity against an independent DOP853 solution of the
    same two-body equations (tests/naive.py).

    Bound: each damping force (c_n u_n normal, c_t u_t shear, |·| ≤ (c_n + c_t)|u_in|) switches
    on and off at an instant resolved only to a step, so |u_h − u_ref| ≤ (c_n + c_t) h |u_in|
    to first order (measured 0.1–0.35 of it); checked for h = 0.01, 0.005, 0.0025, 4 phases.
    """
    contact = _closed(1.2)
    wall = partner != "mobile"
    c_n = contact.gamma if wall else 2.0 * contact.gamma
    c_t = _values(contact, partner)[1]
    u_in = np.array([-0.3, 0.3])
    ref = two_body_contact(contact, np.array([DIA, 0.0]), u_in, wall=wall)
    for dt in (0.01, 0.005, 0.0025):
        for phase in np.arange(4) / 4.0:
            st, rel = _oblique(partner, u_in, dt * (2.0 + phase))
            t_c = _values(contact, partner)[0]
            sim = Simulation(st, contact, RunParams(dt=dt, integrator=integrator))
            sim.run(math.ceil((dt * (3.0 + phase) + 1.3 * t_c) / dt))
            _, u = rel(st)
            err = float(np.linalg.norm(u - ref.u_out))
            assert err <= (c_n + c_t) * dt * float(np.linalg.norm(u_in)), (dt, phase, u, ref)
