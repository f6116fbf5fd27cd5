"""Body forces on a free element and the force–energy relation (SPEC §1, style §5.4).

* Gravity m g ĝ(θ), ĝ = (sin θ, −cos θ), and viscous plate drag −η m v: a free element obeys
  v' = g ĝ − η v, v(t) = (g ĝ/η)(1 − e^{−η t}) from rest; terminal speed g/η ≈ 8.3e-3 at the
  defaults (SPEC §3). Semi-implicit Euler solves this linear ODE as v_n = (g ĝ/η)(1 − (1 − η h)^n)
  exactly (checked to rounding, and its leading error against the exact solution), velocity
  Verlet with the predicted velocity to O(h²).
* Coulomb plate friction (option): −μ_p m g v/|v| above v_reg, so a sliding element slows at
  the constant rate μ_p g (checked step by step for Euler).
* Elastic forces are −∇U of U = Σ ½ k_g m ov² (pairs, and plane penetrations): checked by
  central differences with γ = γ_s = η = g = 0.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scenes import MONOMER, grains

from engine import INTEGRATORS, ContactParams, RunParams, Simulation


@pytest.mark.parametrize("theta", [0.0, 0.3, -1.0])
@pytest.mark.parametrize("integrator", INTEGRATORS)
def test_free_element_under_gravity_and_drag(integrator, theta):
    contact = ContactParams()
    g, eta, h = contact.gravity, contact.eta, 0.01
    st = grains([MONOMER], [[0.0, 0.0]])
    st.gravity_angle = theta
    sim = Simulation(st, contact, RunParams(dt=h, integrator=integrator))
    n = 2000
    sim.run(n)
    g_hat = np.array([math.sin(theta), -math.cos(theta)])
    exact = g * g_hat / eta * (1.0 - math.exp(-eta * n * h))
    if integrator == "euler":
        discrete = g * g_hat / eta * (1.0 - (1.0 - eta * h) ** n)
        np.testing.assert_allclose(st.com_vel[0], discrete, rtol=1e-12, atol=1e-18)
    err = float(np.linalg.norm(st.com_vel[0] - exact)) / (g / eta)
    if integrator == "euler":
        # (1 − ηh)^n = e^{−ηt} (1 − ηt ηh/2 + …): leading error (ηh/2) ηt e^{−ηt}, next order
        # relative O(ηh) = 3e-3 — so within 5 % of the prediction
        t = n * h
        assert err == pytest.approx(0.5 * eta * h * eta * t * math.exp(-eta * t), rel=0.05)
    else:
        assert err <= (eta * h) ** 2  # second order (measured 6e-8 against 9e-6)
    # terminal speed g/η (SPEC §3: 8.3e-3); after 20 time units 1 − e^{−6} of it
    assert np.linalg.norm(st.com_vel[0]) == pytest.approx(g / eta * (1 - math.exp(-6.0)), rel=0.01)


def test_coulomb_plate_friction_decelerates_at_mu_g():
    """A sliding element under gravity and Coulomb plate friction: every Euler step is
    v_{k+1} = v_k + h (g ĝ − μ_p g v_k/|v_k|) to rounding, so the speed falls at μ_p g per unit
    time against the drive of gravity (|v| > v_reg throughout)."""
    contact = ContactParams(plate_friction="coulomb", mu_p=0.3, gravity=0.0025)
    h = 0.01
    st = grains([MONOMER], [[0.0, 0.0]], com_vel=[[0.03, -0.04]])
    sim = Simulation(st, contact, RunParams(dt=h))
    v0 = np.array([0.03, -0.04])
    n = 100
    speeds = []
    for _ in range(n):
        sim.run(1)
        speeds.append(st.com_vel[0].copy())
    v = np.array(speeds)
    prev = np.vstack([v0, v[:-1]])
    g_vec = np.array([0.0, -contact.gravity])
    mu_g = contact.mu_p * contact.gravity
    rule = prev + h * (g_vec - mu_g * prev / np.linalg.norm(prev, axis=1)[:, None])
    np.testing.assert_allclose(v, rule, rtol=1e-12, atol=1e-18)


@pytest.mark.parametrize("newton3", [True, False], ids=["half", "full"])
def test_elastic_force_is_minus_energy_gradient(newton3):
    """γ = γ_s = η = g = 0, velocities 0: F_i = −∂U/∂x_i for every mobile element, U the
    elastic energy of Simulation.energies (pairs, wall elements, a plane). Central differences
    with δ = 1e-6: truncation O(k δ) ~ 1e-5·δ, rounding ~ eps U/δ ~ 1e-11; tolerance 1e-7 of the
    largest force."""
    contact = ContactParams(gamma=0.0, gamma_s=0.0, eta=0.0, gravity=0.0)
    rng = np.random.default_rng(11)
    centres = np.array([[x, y] for x in (0.0, 0.75, 1.5) for y in (0.45, 1.2)], dtype=float)
    centres += rng.uniform(-0.03, 0.03, centres.shape)
    walls = [[-0.75, 0.3], [2.25, 0.4]]
    planes = np.array([[0.0, 1.0, 0.1]])  # y >= 0.1: the bottom row presses into it
    st = grains([MONOMER] * len(centres), centres, walls=walls, planes=planes)
    sim = Simulation(st, contact, RunParams(newton3=newton3, skin=0.5))
    f = sim.forces()
    assert np.count_nonzero(np.abs(f).sum(axis=1)) == len(centres), "every element in contact"
    delta = 1e-6
    grad = np.zeros_like(f)
    for i in range(len(centres)):
        for d in range(2):
            x0 = st.pos[i, d]
            st.pos[i, d] = x0 + delta
            up = sim.energies().elastic
            st.pos[i, d] = x0 - delta
            down = sim.energies().elastic
            st.pos[i, d] = x0
            grad[i, d] = (up - down) / (2 * delta)
    np.testing.assert_allclose(f, -grad, rtol=0, atol=1e-7 * np.abs(f).max())
