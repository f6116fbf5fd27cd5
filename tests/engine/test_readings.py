"""Alternative readings of the paper (issue: readings as options): Coulomb plate friction,
reduced-mass damping, shaking before the tilt."""

from __future__ import annotations

import math

import numpy as np
import pytest

from engine import (
    Box,
    ContactParams,
    PrepareSettings,
    Simulation,
    build_state,
    linear_nmer,
    pair_contact,
    prepare,
)


def _lone_grain_on_flat_floor(contact: ContactParams, theta_deg: float, time: float) -> float:
    """Distance a monomer resting on a flat floor (plane y >= 0) travels in ``time`` at tilt."""
    state = build_state([linear_nmer(1, 0.8)], np.array([[5.0, 0.4]]), np.zeros(1),
                        np.zeros((0, 2)), np.zeros(0, np.int64), 1.0, 0.4,
                        planes=np.array([[0.0, 1.0, 0.0]]))
    sim = Simulation(state, contact)
    sim.run(2000)  # settle onto the plane at theta = 0
    x0 = state.pos[0, 0]
    state.gravity_angle = math.radians(theta_deg)
    sim.run(round(time / sim.run_params.dt))
    return float(state.pos[0, 0] - x0)


@pytest.mark.parametrize("mu_p", [0.2, 0.3])
def test_coulomb_plate_friction_holds_a_grain_up_to_its_angle(mu_p):
    """Plate friction of magnitude mu_p m g against a tangential pull m g sin(theta).

    Below asin(mu_p) the regularised friction (linear below v_reg) lets the grain creep at
    v = g sin(theta) / (mu_p g / v_reg + gamma_s) < v_reg, so in T = 200 it moves < v_reg T.
    Above it the net force m g (sin(theta) - mu_p) accelerates it: it moves >= half of
    g (sin theta - mu_p) T^2 / 2 minus what the floor's shear damping takes (here gamma_s 0).
    The issue text says atan(mu_p); with a magnitude mu_p m g that does not scale with the
    normal load the threshold is asin(mu_p) (atan would need mu_p m g cos(theta)).
    """
    contact = ContactParams(plate_friction="coulomb", mu_p=mu_p, gamma_s=0.0)
    crit = math.degrees(math.asin(mu_p))
    t = 200.0
    below = _lone_grain_on_flat_floor(contact, crit - 1.0, t)
    above = _lone_grain_on_flat_floor(contact, crit + 1.0, t)
    assert 0 < below < contact.v_reg * t
    g = contact.gravity
    expected = 0.5 * g * (math.sin(math.radians(crit + 1.0)) - mu_p) * t**2
    assert above > 0.5 * expected


def test_reduced_mass_damping_halves_the_pair_damping():
    """SPEC §1: the reduced-mass reading lifts the pair restitution from 0.276 to 0.545."""
    assert pair_contact(ContactParams()).restitution == pytest.approx(0.2757, abs=1e-4)
    assert pair_contact(ContactParams(damping_mass="reduced")).restitution == pytest.approx(
        0.545, abs=1e-3)


def test_reduced_mass_head_on_collision_matches_its_restitution():
    c = ContactParams(damping_mass="reduced", gravity=0.0, eta=0.0)
    m = linear_nmer(1, 0.8)
    st = build_state([m, m], np.array([[0.0, 0.0], [0.81, 0.0]]), np.zeros(2),
                     np.zeros((0, 2)), np.zeros(0, np.int64), 1.0, 0.4)
    for k, v in enumerate((0.01, -0.01)):
        st.com_vel[k] = [v, 0.0]
        st.vel[k] = [v, 0.0]
    from engine import RunParams

    dt = 0.001
    Simulation(st, c, RunParams(dt=dt)).run(3000)
    e = (st.com_vel[1, 0] - st.com_vel[0, 0]) / 0.02
    # first-order error from the damping jump at contact start and end: c_eff dt (1 + e)
    bound = 2 * c.gamma * 0.5 * dt * (1 + 0.545)
    assert e == pytest.approx(pair_contact(c).restitution, abs=bound)


def test_shaking_returns_the_walls_and_leaves_the_pile_at_rest():
    box = Box(width=6.4, height=10.0)
    base = dict(method="lattice", n_elements=30, max_time=4000.0)
    calm = prepare(box, linear_nmer(2, 0.8), settings=PrepareSettings(**base), seed=2)
    shaken = prepare(box, linear_nmer(2, 0.8),
                     settings=PrepareSettings(**base, shake_cycles=3, shake_amplitude=0.4,
                                              shake_frequency=0.02), seed=2)
    n = calm.state.n_mobile
    walls_calm = calm.state.pos[n:]
    walls_shaken = shaken.state.pos[n:]
    # x never moves; y is back to within rounding of the start (whole periods)
    assert np.array_equal(walls_calm[:, 0], walls_shaken[:, 0])
    assert np.max(np.abs(walls_calm[:, 1] - walls_shaken[:, 1])) < 1e-9
    assert shaken.info.settled == 1
    assert shaken.info.prep_time > calm.info.prep_time + 3 / 0.02
    assert not np.array_equal(calm.state.pos[:n], shaken.state.pos[:n])
