"""Energy minimisation (engine.minimization: FIRE, and L-BFGS over the same coordinates)
against static equilibria of SPEC §1.

At a minimum of U = elastic + gravitational energy every grain is in force balance. The
minimiser stops when every grain's |F| <= tol M g (torque: tol M g r_g), so its answer differs
from the exact equilibrium by at most the position error a residual force of tol M g can leave:
    a column of elements on one vertical line: contact k carries the weight of the n_above(k)
    elements above it; a residual <= tol m g on each of them changes that load by at most
    n_above tol m g, so |delta_k - n_above g/k_g| <= n_above tol g/k_g (1e-4 of the overlap);
    a monomer in a floor pocket: the two contacts' stiffness k_g m n n^T, whose smallest
    eigenvalue is 2 k_g m min(sin^2 b, cos^2 b) (b the contact angle from the vertical); the
    geometric stiffness of the loaded contacts, ~ m g/(2 r_g), is < 0.1 % of it, so the position
    error is <= tol m g / (k_g m min(sin^2 b, cos^2 b)) (a factor 2 spare).
Each test also checks that its bound is not vacuous: the starting configuration misses it by
far more.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scenes import DIA, DIMER, MONOMER, R_G, TRIMER, grains, upright_column
from scipy.optimize import fsolve

from engine import (
    Box,
    ContactParams,
    MinimizeSettings,
    ParameterError,
    PrepareSettings,
    RunParams,
    Simulation,
    linear_nmer,
    minimize,
    prepare,
)

CONTACT = ContactParams()
UNIT = CONTACT.gravity / CONTACT.k_g  # overlap under one element's weight [length]
TOL = MinimizeSettings().tolerance


METHODS = ["fire", "lbfgs"]


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("newton3", [True, False], ids=["half", "full"])
@pytest.mark.parametrize("floor", ["plane", "element"])
def test_minimised_monomer_column_has_the_static_overlaps(floor, newton3, method):
    n = 8
    st = upright_column([MONOMER] * n, floor)
    sim = Simulation(st, CONTACT, RunParams(newton3=newton3))
    res = minimize(sim, MinimizeSettings(method=method))
    assert res.converged and res.status == "converged"
    assert res.residual_force <= TOL
    y = st.pos[:n, 1]
    assert np.all(st.pos[:n, 0] == 0.0)
    bottom = (R_G - y[0]) if floor == "plane" else (DIA - (y[0] + R_G))
    overlaps = np.concatenate([[bottom], DIA - np.diff(y)])
    n_above = n - np.arange(n)  # the bottom contact carries all n elements
    error = np.abs(overlaps - n_above * UNIT)
    bound = n_above * TOL * UNIT
    assert np.all(error <= bound + 1e-15)
    # not vacuous: the touching start has no overlap at all
    assert np.all(n_above * UNIT > 1e3 * bound)
    assert np.all(st.vel == 0.0) and np.all(st.com_vel == 0.0)


def test_minimised_column_of_clumps_stays_rigid_and_upright():
    """Monomer, dimer, trimer, monomer upright on a flat floor (the dynamic column test's
    scene): each inter-grain contact holds the elements above it, nothing turns."""
    shapes = [MONOMER, DIMER, TRIMER, MONOMER]
    st = upright_column(shapes, "plane")
    res = minimize(Simulation(st, CONTACT))
    assert res.converged
    y = st.pos[: st.n_mobile, 1]
    n_elem = st.n_mobile
    assert R_G - y[0] == pytest.approx(n_elem * UNIT, abs=n_elem * TOL * UNIT)
    for k in (0, 2, 5):
        n_above = n_elem - 1 - k
        assert DIA - (y[k + 1] - y[k]) == pytest.approx(n_above * UNIT,
                                                        abs=n_above * TOL * UNIT + 1e-15)
    for k in (1, 3, 4):
        assert y[k + 1] - y[k] == pytest.approx(DIA, abs=1e-12)
    np.testing.assert_allclose(st.angle, np.pi / 2, atol=1e-12)


def _pocket_equilibrium(s: float, theta: float) -> np.ndarray:
    """Exact force balance of a monomer on floor elements at (-s/2, 0), (s/2, 0) at tilt theta:
    sum_i k_g m (2 r_g - |x - c_i|) n_i + m g (sin theta, -cos theta) = 0."""
    centres = np.array([[-0.5 * s, 0.0], [0.5 * s, 0.0]])

    def balance(x):
        f = CONTACT.gravity * np.array([math.sin(theta), -math.cos(theta)])
        for c in centres:
            d = x - c
            r = math.hypot(*d)
            f = f + CONTACT.k_g * max(DIA - r, 0.0) * d / r
        return f

    # start inside both contacts (at the touching point the force has a kink)
    start = np.array([0.0, math.sqrt(DIA**2 - 0.25 * s * s) - 2.0 * UNIT])
    x, _info, _ok, msg = fsolve(balance, start, xtol=1e-13, full_output=True)
    # the reference is judged by its force balance, not by fsolve's step-size message
    assert float(np.max(np.abs(balance(x)))) < 1e-10 * CONTACT.gravity, msg
    return x


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("s", [0.48, 0.64, 0.8])
@pytest.mark.parametrize("tilt_fraction", [0.0, 0.8])
def test_minimised_floor_pocket_equilibrium(s, tilt_fraction, method):
    """A monomer in the pocket of two immobile elements s apart, at tilt 0 and 0.8 of the
    escape angle b = asin(s / 4 r_g): the minimum is the exact force balance."""
    b = math.asin(s / (4.0 * R_G))
    theta = tilt_fraction * b
    start = [0.0, math.sqrt(DIA**2 - 0.25 * s * s)]  # touching both, no overlap
    st = grains([MONOMER], [start], walls=[[-0.5 * s, 0.0], [0.5 * s, 0.0]])
    st.gravity_angle = theta
    res = minimize(Simulation(st, CONTACT), MinimizeSettings(method=method))
    assert res.converged
    exact = _pocket_equilibrium(s, theta)
    bound = TOL * CONTACT.gravity / (CONTACT.k_g * min(math.sin(b) ** 2, math.cos(b) ** 2))
    assert float(np.hypot(*(st.pos[0] - exact))) <= bound
    assert float(np.hypot(*(np.array(start) - exact))) > 100 * bound  # not vacuous


@pytest.mark.parametrize("n", [1, 2, 3])
def test_lbfgs_and_fire_find_the_same_minimum_of_a_tilted_pile(n):
    """A lattice pile (60 elements) tilted 10°: both minimisers stop within the tolerance of
    the same minimum. Each is within tol x r_g of it along the softest modes a stable pile has
    (held by gravity alone, stiffness ~ M g / r_g; minimization module docstring), so they
    differ by at most 2 tol r_g; L-BFGS takes fewer force evaluations (not vacuous: the start
    misses the minimum by far more)."""
    pk = prepare(Box(8.0, 12.0), linear_nmer(n, DIA), settings=PrepareSettings(
        method="lattice", n_elements=60), seed=2)
    out = {}
    for method in METHODS:
        st = pk.state.copy()
        st.gravity_angle = math.radians(10.0)
        res = minimize(Simulation(st, CONTACT), MinimizeSettings(method=method))
        assert res.converged
        out[method] = (st, res)
    a, b = out["fire"][0], out["lbfgs"][0]
    bound = 2.0 * TOL * R_G
    assert float(np.max(np.hypot(*(a.pos - b.pos).T))) <= bound
    assert float(np.max(np.hypot(*(a.pos - pk.state.pos).T))) > 10 * bound
    assert out["lbfgs"][1].force_evaluations < out["fire"][1].force_evaluations


@pytest.mark.parametrize("kw", [{"mu": 0.3}, {"plate_friction": "stick", "mu_p": 0.2}])
def test_lbfgs_refuses_static_friction_naming_the_method(kw):
    """Its line search evaluates trial points it does not keep; every frictional evaluation
    commits the springs' slips (kernels section 8)."""
    st = upright_column([MONOMER] * 3, "plane")
    with pytest.raises(ParameterError) as e:
        minimize(Simulation(st, ContactParams(**kw)), MinimizeSettings(method="lbfgs"))
    assert (e.value.owner, e.value.name, e.value.value) == ("MinimizeSettings", "method",
                                                            "lbfgs")


def test_a_minimisation_that_cannot_converge_says_so():
    st = upright_column([MONOMER] * 8, "plane")
    res = minimize(Simulation(st, CONTACT), MinimizeSettings(max_iterations=5))
    assert not res.converged
    assert res.status == "max_iterations"
    assert res.iterations == 5
    assert res.residual > TOL


def test_until_stops_a_minimisation_early():
    st = upright_column([MONOMER] * 8, "plane")
    calls = []

    def stop(sim):
        calls.append(sim.state.pos[0, 1])
        return True

    res = minimize(Simulation(st, CONTACT), MinimizeSettings(check_every=10), until=stop)
    assert res.status == "stopped" and not res.converged
    assert res.iterations == 10 and len(calls) == 1


def test_minimisation_needs_gravity():
    st = upright_column([MONOMER] * 2, "plane")
    with pytest.raises(ValueError, match=r"ContactParams.gravity = 0.0"):
        minimize(Simulation(st, ContactParams(gravity=0.0)))


@pytest.mark.parametrize(
    ("kw", "key"),
    [
        ({"tolerance": 0.0}, "tolerance"),
        ({"tolerance": -1e-4}, "tolerance"),
        ({"tolerance": float("nan")}, "tolerance"),
        ({"max_iterations": 0}, "max_iterations"),
        ({"max_iterations": 2.5}, "max_iterations"),
        ({"dt_max": 1.5}, "dt_max"),
        ({"dt_start": 0.6}, "dt_start"),
        ({"dt_min": 0.2}, "dt_min"),
        ({"f_inc": 1.0}, "f_inc"),
        ({"f_dec": 1.0}, "f_dec"),
        ({"alpha_start": 0.0}, "alpha_start"),
        ({"max_move": 0.0}, "max_move"),
        ({"check_every": 0}, "check_every"),
    ],
)
def test_bad_minimize_settings_name_the_key(kw, key):
    with pytest.raises(ParameterError, match=rf"^MinimizeSettings\.{key} = .*; allowed: ") as e:
        MinimizeSettings(**kw)
    assert (e.value.owner, e.value.name) == ("MinimizeSettings", key)
