"""Conservation laws and the damped energy balance (SPEC §1, style §5.4).

* Pair forces are equal and opposite, so without gravity, drag or walls the total momentum
  Σ M V is conserved — to rounding, for both integrators and every force loop.
* Elastic and normal-damping forces act along the line of element centres; with γ_s = 0 the
  total angular momentum Σ (M X × V + I ω) is then conserved. Both schemes conserve it exactly
  in discrete time for central forces (Euler: L_{n+1} = L_n + h Σ x_n × F_n; velocity Verlet:
  the same for each half kick), so the tolerance is rounding, not O(dt). The shear force acts at
  element centres without element spin and breaks it (SPEC §1) — checked too.
* Mechanical energy of a closed damped system never grows: dE/dt = −Σ (γ m v_n² + γ_s m v_t²)
  − η Σ m v² ≤ 0. In discrete time the energy of a symplectic step wobbles around a conserved
  shadow: for a linear mode of frequency ω one semi-implicit Euler step changes E by
  ½ h² ω² (v_{n+1}² − ω² x_n²) ≤ h² ω² KE_{n+1}, a velocity-Verlet step by
  (h² ω²/8) ω² (x_{n+1}² − x_n²) ≤ ¼ h² ω² U. With ω_max² = 6 k_g (the stiffest mode of a
  triangular packing, the one that sets the stability limit) every step must satisfy
  E_{n+1} ≤ E_n + (h ω_max)² (KE + U_el)_{n+1}, damping only lowering it further.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scenes import DIMER, MONOMER, TRIMER, grains, triangular_patch

from engine import INTEGRATORS, ContactParams, RunParams, Simulation

MODES = {
    "serial-half": {"parallel": False, "newton3": True},
    "serial-full": {"parallel": False, "newton3": False},
    "parallel": {"parallel": True, "newton3": False},
}


class Every:
    """Recorder: call ``fn(sim)`` after every ``every`` steps and keep the results."""

    def __init__(self, fn, every: int = 1) -> None:
        self.every = every
        self.fn = fn
        self.values: list = []

    def record(self, sim: Simulation) -> None:
        self.values.append(self.fn(sim))


def _momentum(sim: Simulation) -> np.ndarray:
    s = sim.state
    return np.sum(s.mass[:, None] * s.com_vel, axis=0)


def _angular_momentum(sim: Simulation) -> float:
    s = sim.state
    orbital = s.mass * (s.com[:, 0] * s.com_vel[:, 1] - s.com[:, 1] * s.com_vel[:, 0])
    spin = np.where(np.diff(s.grain_start) > 1, s.inertia * s.omega, 0.0)
    return float(np.sum(orbital) + np.sum(spin))


def _swarm(seed: int):
    """Nine grains (monomers, dimers, trimers) on a 3 × 3 grid of pitch 2.6 with random
    orientations, moving inwards with random spins: many off-centre collisions, no walls."""
    rng = np.random.default_rng(seed)
    shapes = [MONOMER, DIMER, TRIMER, DIMER, MONOMER, TRIMER, DIMER, TRIMER, MONOMER]
    ij = np.array([(i, j) for i in range(3) for j in range(3)], dtype=float)
    coms = 2.6 * (ij - 1.0)
    angles = rng.uniform(0, np.pi, 9)
    com_vel = -0.12 * coms + rng.normal(0, 0.05, (9, 2))
    omega = np.where([s.n_elements > 1 for s in shapes], rng.normal(0, 0.5, 9), 0.0)
    # centre of mass at rest at the origin: L is then the same about any point
    masses = np.array([s.n_elements for s in shapes], dtype=float)
    com_vel -= np.sum(masses[:, None] * com_vel, axis=0) / masses.sum()
    coms -= np.sum(masses[:, None] * coms, axis=0) / masses.sum()
    return grains(shapes, coms, angles, com_vel=com_vel, omega=omega)


def _scale(sim: Simulation) -> tuple[float, float]:
    """(Σ M |V|, Σ M |X||V| + I |ω|): magnitudes against which rounding is measured."""
    s = sim.state
    p = float(np.sum(s.mass * np.hypot(*s.com_vel.T)))
    ell = float(
        np.sum(s.mass * np.hypot(*s.com.T) * np.hypot(*s.com_vel.T))
        + np.sum(s.inertia * np.abs(s.omega))
    )
    return p, ell


@pytest.mark.parametrize("mode", list(MODES))
@pytest.mark.parametrize("integrator", INTEGRATORS)
def test_momentum_and_angular_momentum_conserved(integrator, mode):
    """γ_s = 0, no gravity, drag or walls: P and L constant at every step to rounding.

    Rounding bound: each step adds ~n·eps of the force impulse; over 600 steps
    |ΔP| ≤ 1e-12 Σ M|V| and |ΔL| ≤ 1e-12 Σ(M|X||V| + I|ω|) (measured ~1e-15).
    """
    contact = ContactParams(gamma_s=0.0, gravity=0.0, eta=0.0)
    st = _swarm(3)
    sim = Simulation(st, contact, RunParams(dt=0.01, integrator=integrator, **MODES[mode]))
    p_scale, l_scale = _scale(sim)
    p0, l0 = _momentum(sim), _angular_momentum(sim)
    rec_p, rec_l = Every(_momentum), Every(_angular_momentum)
    sim.run(600, recorders=[rec_p, rec_l])
    assert sim.max_overlap > 0.01, "the swarm should collide"
    dp = np.max(np.abs(np.array(rec_p.values) - p0))
    dl = np.max(np.abs(np.array(rec_l.values) - l0))
    assert dp <= 1e-12 * p_scale
    assert dl <= 1e-12 * l_scale


@pytest.mark.parametrize("integrator", INTEGRATORS)
def test_shear_friction_breaks_angular_momentum(integrator):
    """Control for the test above (SPEC §1): with γ_s = 1.2 the same swarm loses angular
    momentum through the shear force at element centres, by far more than rounding, while the
    momentum stays conserved."""
    contact = ContactParams(gamma_s=1.2, gravity=0.0, eta=0.0)
    st = _swarm(3)
    sim = Simulation(st, contact, RunParams(dt=0.01, integrator=integrator))
    p_scale, l_scale = _scale(sim)
    p0, l0 = _momentum(sim), _angular_momentum(sim)
    sim.run(600)
    assert np.max(np.abs(_momentum(sim) - p0)) <= 1e-12 * p_scale
    assert abs(_angular_momentum(sim) - l0) > 1e-3 * l_scale


def _dense_cluster(seed: int, gravity: bool):
    """A 4 × 5 triangular patch (one in four grains a dimer along the lattice row) pressed
    2.5 % below contact spacing inside a lined box, with random velocities (speeds ~0.3)."""
    rng = np.random.default_rng(seed)
    centres, walls = triangular_patch(4, 5, 0.78, rng, jitter=0.01)
    shapes, coms, angles = [], [], []
    k = 0
    while k < len(centres):
        if k % 4 == 1 and k + 1 < len(centres) and (k + 1) % 5 != 0:
            shapes.append(DIMER)
            coms.append(0.5 * (centres[k] + centres[k + 1]))
            angles.append(0.0)
            k += 2
        else:
            shapes.append(MONOMER)
            coms.append(centres[k])
            angles.append(0.0)
            k += 1
    n = len(shapes)
    st = grains(shapes, coms, angles, walls=walls, com_vel=rng.normal(0, 0.3, (n, 2)),
                omega=rng.normal(0, 0.3, n))
    contact = ContactParams() if gravity else ContactParams(gravity=0.0, eta=0.0)
    return st, contact


@pytest.mark.parametrize("gravity", [False, True], ids=["closed", "gravity-drag"])
@pytest.mark.parametrize("dt", [0.01, 0.0025])
@pytest.mark.parametrize("integrator", INTEGRATORS)
def test_energy_never_grows(integrator, dt, gravity):
    """Every step of a dense damped cluster: E_{n+1} ≤ E_n + (h ω_max)² (KE + U_el)_{n+1}
    (module docstring; ω_max² = 6 k_g), and E falls overall. 'closed': contact damping only
    (no gravity, no drag); 'gravity-drag': SPEC defaults, gravitational energy included."""
    st, contact = _dense_cluster(5, gravity)
    sim = Simulation(st, contact, RunParams(dt=dt, integrator=integrator))
    rec = Every(lambda s: s.energies())
    rec.record(sim)
    sim.run(round(3.0 / dt), recorders=[rec])
    total = np.array([e.total for e in rec.values])
    soft = np.array([e.kinetic + e.elastic for e in rec.values])
    allowed = (dt * math.sqrt(6.0 * contact.k_g)) ** 2 * soft[1:]
    growth = np.diff(total) - allowed
    assert np.max(growth) <= 0.0, (int(np.argmax(growth)), float(np.max(np.diff(total))))
    assert total[-1] < total[0] - 0.5 * (soft[0] - soft[-1])


def test_energy_bound_is_not_vacuous():
    """Control: without any dissipation (γ = γ_s = η = 0) the discrete energy does rise on
    some steps (the symplectic wobble), by amounts within the same bound."""
    st, _ = _dense_cluster(5, gravity=False)
    contact = ContactParams(gamma=0.0, gamma_s=0.0, eta=0.0, gravity=0.0)
    dt = 0.01
    sim = Simulation(st, contact, RunParams(dt=dt))
    rec = Every(lambda s: s.energies())
    rec.record(sim)
    sim.run(300, recorders=[rec])
    total = np.array([e.total for e in rec.values])
    soft = np.array([e.kinetic + e.elastic for e in rec.values])
    rise = np.diff(total) / soft[1:]
    assert np.max(rise) > 1e-5
    assert np.max(rise) <= (dt * math.sqrt(6.0 * contact.k_g)) ** 2
