"""Time-step stability limit and blow-up handling (SPEC §1 'Time step', §5 stress tests).

engine.stability.critical_dt takes the triangular packing of spacing 2 r_g. Its stiffest mode is
at the zone-edge point M (q = b_1/2): two bond pairs (0° and 120°) stretch in antiphase and
  mode 1: ω² = 6 k_g, c = 6γ + 2γ_s + η;  mode 2: ω² = 2 k_g, c = 2γ + 6γ_s + η
(per unit mass, damping with the element mass). For one mode x'' = −ω² x − c x':
  * undamped, both symplectic schemes are stable iff ω h < 2: h_max = 2/√(6 k_g);
  * semi-implicit Euler (lagged velocity) has the characteristic polynomial
    z² − (2 − c h − ω² h²) z + (1 − c h); by the Jury criterion it is stable iff
    ω² h² + 2 c h < 4, i.e. h < (√(c² + 4ω²) − c)/ω².
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from scenes import MONOMER, grains, triangular_patch

from engine import (
    INTEGRATORS,
    ContactParams,
    RunParams,
    Simulation,
    StepTooLarge,
    Unstable,
    check_dt,
    critical_dt,
)
from engine.stability import VERLET_SAFETY, linear_critical_dt


def _euler_mode_limit(w2: float, c: float) -> float:
    return (math.sqrt(c * c + 4.0 * w2) - c) / w2


def _zone_edge_limit(contact: ContactParams) -> float:
    """Euler limit of the two M-point modes (module docstring)."""
    k, g, gs, eta = contact.k_g, contact.gamma, contact.gamma_s, contact.eta
    return min(
        _euler_mode_limit(6.0 * k, 6.0 * g + 2.0 * gs + eta),
        _euler_mode_limit(2.0 * k, 2.0 * g + 6.0 * gs + eta),
    )


@pytest.mark.parametrize("integrator", INTEGRATORS)
@pytest.mark.parametrize("k_g", [5.0, 20.0, 100.0])
def test_undamped_limit_is_two_over_omega_max(k_g, integrator):
    """γ = γ_s = η = 0: h_max = 2/ω_max, ω_max = √(6 k_g); rtol 1e-8 (bisection to 2^-60 and a
    1e-9 tolerance on the spectral radius, which at a double eigenvalue −1 moves the edge by
    ~1e-9 relative at most)."""
    contact = ContactParams(k_g=k_g, gamma=0.0, gamma_s=0.0, eta=0.0)
    linear = linear_critical_dt(contact, integrator)
    assert linear == pytest.approx(2.0 / math.sqrt(6.0 * k_g), rel=1e-8)
    # the refused limit: the linear one, times the measured safety factor for verlet
    factor = VERLET_SAFETY if integrator == "verlet" else 1.0
    assert critical_dt(contact, integrator) == factor * linear


@pytest.mark.parametrize(
    ("k_g", "gamma", "gamma_s", "eta", "m_sets_it"),
    [
        (20.0, 2.4, 1.2, 0.3, True),  # SPEC defaults: 0.0891, 'near 0.1' as SPEC §1 says
        (50.0, 2.4, 1.2, 0.3, True),
        (100.0, 0.5, 0.1, 0.3, True),
        (20.0, 2.4, 1.2, 5.0, True),
        (20.0, 0.1, 3.0, 0.0, True),  # shear-dominated: mode 2 sets it
        (20.0, 6.0, 3.0, 0.3, False),  # another q is slightly worse than M
    ],
)
def test_damped_euler_limit_against_zone_edge_modes(k_g, gamma, gamma_s, eta, m_sets_it):
    """The Euler limit is never above the analytic M-point limit (M is one of the wave vectors
    scanned), and equals it (rtol 1e-8) where the M modes are the worst."""
    contact = ContactParams(k_g=k_g, gamma=gamma, gamma_s=gamma_s, eta=eta)
    h_m = _zone_edge_limit(contact)
    h = critical_dt(contact, "euler")
    assert h <= h_m * (1.0 + 1e-8)
    if m_sets_it:
        assert h == pytest.approx(h_m, rel=1e-8)
    else:
        assert h < h_m * (1.0 - 1e-4)


def test_damping_lowers_the_euler_limit():
    """Lagged-velocity damping costs stability: the limit falls as γ grows (SPEC §1)."""
    limits = [critical_dt(ContactParams(gamma=g), "euler") for g in (0.0, 1.0, 2.4, 5.0)]
    assert all(a > b for a, b in itertools.pairwise(limits))


@pytest.mark.parametrize("integrator", INTEGRATORS)
def test_step_beyond_limit_is_refused_naming_the_limit(integrator):
    contact = ContactParams()
    limit = critical_dt(contact, integrator)
    st = grains([MONOMER], [[0.0, 0.0]])
    for dt in (limit * (1 + 1e-6), limit, 10.0 * limit):
        with pytest.raises(StepTooLarge) as err:
            Simulation(st.copy(), contact, RunParams(dt=dt, integrator=integrator))
        assert err.value.limit == limit
        assert err.value.dt == dt
        assert f"{limit:.4g}" in str(err.value)
        assert integrator in str(err.value)
    ok = Simulation(st.copy(), contact, RunParams(dt=limit * (1 - 1e-6), integrator=integrator))
    assert ok.dt_limit == limit
    assert check_dt(contact, RunParams(integrator=integrator)) == limit


def _loaded_patch(seed: int = 0, spacing: float = 0.78):
    """30 monomers on a triangular lattice pressed to ``spacing`` (0.78: overlap 0.02) in a
    lined box, jittered by 0.005 to seed every mode; gravity on."""
    rng = np.random.default_rng(seed)
    centres, walls = triangular_patch(5, 6, spacing, rng, jitter=0.005)
    return grains([MONOMER] * len(centres), centres, walls=walls)


class _Finite:
    """Recorder: every completed chunk must leave finite positions and velocities."""

    every = 1

    def __init__(self) -> None:
        self.checked = 0

    def record(self, sim: Simulation) -> None:
        s = sim.state
        assert np.all(np.isfinite(s.pos)) and np.all(np.isfinite(s.vel)), s.step
        self.checked += 1


@pytest.mark.parametrize("factor", [1.5, 3.0])
@pytest.mark.parametrize("integrator", INTEGRATORS)
def test_blow_up_is_stopped_and_diagnosed(integrator, factor):
    """check_step=False lets a step beyond the limit run: it must end in Unstable with a
    reason and a diagnosis naming dt, and no step may return non-finite values silently."""
    contact = ContactParams()
    limit = critical_dt(contact, integrator)
    dt = factor * limit
    st = _loaded_patch()
    sim = Simulation(st, contact, RunParams(dt=dt, integrator=integrator), check_step=False)
    finite = _Finite()
    with pytest.raises(Unstable) as err:
        sim.run(20_000, recorders=[finite])
    assert err.value.reason in ("nonfinite", "overlap", "energy_growth")
    assert 1 <= err.value.step <= 20_000
    assert f"dt = {dt:g}" in err.value.diagnosis
    assert finite.checked == st.step or finite.checked == st.step - 1


def test_below_the_euler_limit_a_loaded_patch_comes_to_rest():
    """At 0.9 of the Euler limit the same patch settles (fastest element < 1e-10) without any
    Unstable; the finite patch's modes lie inside the lattice's."""
    contact = ContactParams()
    dt = 0.9 * critical_dt(contact, "euler")
    st = _loaded_patch()
    sim = Simulation(st, contact, RunParams(dt=dt, integrator="euler"))
    sim.run(20_000, until=lambda s: s.max_speed() < 1e-10, until_every=500)
    assert sim.max_speed() < 1e-10


@pytest.mark.parametrize(
    ("k_g", "spacing", "fraction"),
    [
        (20.0, 0.78, 0.9),
        (50.0, 0.795, 0.95),
    ],
)
def test_below_the_verlet_limit_a_loaded_patch_comes_to_rest(k_g, spacing, fraction):
    """As above for 'verlet' at a fraction of its refused limit (0.45 of the linear one: the
    linear lattice analysis alone allowed steps at which this patch blew up or chattered,
    stability.VERLET_SAFETY; at 0.5 the k_g = 50 case chattered forever). Semi-implicit Euler
    at the same step settles in both cases."""
    contact = ContactParams(k_g=k_g)
    dt = fraction * critical_dt(contact, "verlet")
    for integrator in ("euler", "verlet"):
        st = _loaded_patch(0, spacing)
        sim = Simulation(st, contact, RunParams(dt=dt, integrator=integrator))
        sim.run(20_000, until=lambda s: s.max_speed() < 1e-10, until_every=500)
        assert sim.max_speed() < 1e-10, integrator
