"""Slow, obviously-correct NumPy references for the engine tests (stumpy's ``naive.py``).

Nothing here imports the kernels: every function restates the model of SPEC §1 in the most
direct form (all pairs, dense arrays, a general-purpose ODE solver), so a test that compares
the engine with it checks the engine against the SPEC, not against itself.
Units are the paper's dimensionless ones: [length], [time], [mass].
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.integrate import solve_ivp

from engine import ContactParams


def neighbor_rows(
    pos: NDArray[np.float64],
    grain_of: NDArray[np.int64],
    n_mobile: int,
    cutoff: float,
    half: bool,
) -> list[set[int]]:
    """O(N²) neighbour sets: row i (mobile) holds every j of another grain with |r_ij| < cutoff.

    Half list: a mobile pair only in the row of the smaller index; a mobile-immobile pair in
    the mobile element's row. The distance test is written as the kernel's contract states it
    (dx² + dy² < cutoff²), so pairs exactly at the cutoff are decided the same way.
    """
    rows: list[set[int]] = []
    for i in range(n_mobile):
        d = pos - pos[i]
        r2 = d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1]
        ok = (r2 < cutoff * cutoff) & (grain_of != grain_of[i])
        ok[i] = False
        if half:
            ok[:n_mobile] &= np.arange(n_mobile) > i
        rows.append({int(j) for j in np.flatnonzero(ok)})
    return rows


def forces(
    pos: NDArray[np.float64],
    vel: NDArray[np.float64],
    grain_of: NDArray[np.int64],
    n_mobile: int,
    planes: NDArray[np.float64],
    contact: ContactParams,
    gravity_angle: float,
) -> NDArray[np.float64]:
    """(n_mobile, 2) force on every mobile element, all pairs, straight from SPEC §1 [force].

    Pair i, j (different grains, |r_ij| < 2 r_g), r_ij = r_j − r_i, n = r_ij/|r_ij|,
    t = (−n_y, n_x), v_ij = v_i − v_j:
        F_i = k_g m (|r_ij| − 2 r_g) n − γ m_d (v_ij·n) n − γ_s m_d (v_ij·t) t,
    m_d = m, or the reduced mass (m/2 for two mobile elements, m against an immobile one).
    Each mobile element: gravity m g (sin θ, −cos θ), plate drag −η m v (or Coulomb
    −μ_p m g v / max(|v|, v_reg)). Flat wall n·x ≥ c (row (n_x, n_y, c)), d = n·x − c < r_g:
    F = k_g m (r_g − d) n − γ m (v·n) n − γ_s m (v·t) t.
    """
    c = contact
    m, r = c.mass, c.radius
    f = np.zeros((n_mobile, 2))
    for i in range(n_mobile):
        for j in range(pos.shape[0]):
            if j == i or grain_of[j] == grain_of[i]:
                continue
            rij = pos[j] - pos[i]
            dist = float(np.hypot(rij[0], rij[1]))
            if dist >= 2.0 * r:
                continue
            n = rij / dist
            t = np.array([-n[1], n[0]])
            vij = vel[i] - vel[j]
            md = m
            if c.damping_mass == "reduced" and j < n_mobile:
                md = 0.5 * m
            f[i] += c.k_g * m * (dist - 2.0 * r) * n
            f[i] -= c.gamma * md * np.dot(vij, n) * n
            f[i] -= c.gamma_s * md * np.dot(vij, t) * t
        f[i] += m * c.gravity * np.array([np.sin(gravity_angle), -np.cos(gravity_angle)])
        v = vel[i]
        if c.plate_friction == "coulomb":
            f[i] -= c.mu_p * m * c.gravity * v / max(float(np.hypot(v[0], v[1])), c.v_reg)
        else:
            f[i] -= c.eta * m * v
        for nx, ny, off in np.asarray(planes).reshape(-1, 3):
            n = np.array([nx, ny])
            t = np.array([-ny, nx])
            d = float(np.dot(n, pos[i]) - off)
            if d < r:
                f[i] += c.k_g * m * (r - d) * n
                f[i] -= c.gamma * m * np.dot(v, n) * n
                f[i] -= c.gamma_s * m * np.dot(v, t) * t
    return f


def clump_inertia(pos: NDArray[np.float64], mass: float, radius: float) -> tuple[float, float]:
    """Mass and moment of inertia about the centre of mass of rigidly joined solid disks.

    pos: (n, 2) element centres in any frame [length]. I = Σ m (|x − X|² + r²/2) (SPEC §1).
    """
    x = np.asarray(pos, dtype=np.float64)
    com = x.mean(axis=0)
    d2 = np.sum((x - com) ** 2, axis=1)
    return mass * x.shape[0], float(np.sum(mass * (d2 + 0.5 * radius**2)))


def damped_oscillator(
    x0: float, v0: float, k_eff: float, c_eff: float, t: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Exact solution of x'' = −k_eff x − c_eff x' (underdamped), x(0) = x0, x'(0) = v0.

    x(t) = e^{−ζω t} [x0 cos ω_d t + (v0 + ζω x0)/ω_d sin ω_d t], ω = √k_eff, ζ = c_eff/(2ω),
    ω_d = ω √(1 − ζ²). Returns (x(t), x'(t)).
    """
    w = np.sqrt(k_eff)
    zeta = c_eff / (2.0 * w)
    if not zeta < 1.0:
        raise ValueError(f"damped_oscillator: zeta = {zeta} is not underdamped")
    wd = w * np.sqrt(1.0 - zeta * zeta)
    t = np.asarray(t, dtype=np.float64)
    a = x0
    b = (v0 + zeta * w * x0) / wd
    env = np.exp(-zeta * w * t)
    c, s = np.cos(wd * t), np.sin(wd * t)
    x = env * (a * c + b * s)
    v = env * ((b * wd - zeta * w * a) * c - (a * wd + zeta * w * b) * s)
    return x, v


@dataclass(frozen=True)
class ContactResult:
    """Outcome of one two-body contact (relative coordinate r = r_j − r_i, u = dr/dt).

    Attributes:
        u_out: (2,) relative velocity when the contact ends [length/time].
        duration: contact duration [time].
        n_in, n_out: (2,) unit normals (from i to j) at the start and at the end.
    """

    u_out: NDArray[np.float64]
    duration: float
    n_in: NDArray[np.float64]
    n_out: NDArray[np.float64]


def two_body_contact(
    contact: ContactParams, r_in: NDArray[np.float64], u_in: NDArray[np.float64], wall: bool
) -> ContactResult:
    """Integrate one contact of two monomers (or a monomer and an immobile element) by DOP853.

    The relative coordinate obeys, while |r| < 2 r_g (gravity and drag off; SPEC §1 with
    v_ij = −u and F_j = −F_i):
        r'' = k_eff ov n − c_n (u·n) n − c_t (u·t) t,  ov = 2 r_g − |r|, n = r/|r|,
    with (k_eff, c_n, c_t) = (2 k_g, 2 γ μ, 2 γ_s μ) for two mobile elements (μ = m_d/m) and
    (k_g, γ, γ_s) against an immobile one. ``r_in`` must be a touching configuration
    (|r_in| = 2 r_g) with u_in·r_in < 0 (approach); the solver stops at separation.
    """
    c = contact
    dia = 2.0 * c.radius
    mu = 0.5 if (c.damping_mass == "reduced" and not wall) else 1.0
    if wall:
        k_eff, c_n, c_t = c.k_g, c.gamma, c.gamma_s
    else:
        k_eff, c_n, c_t = 2.0 * c.k_g, 2.0 * c.gamma * mu, 2.0 * c.gamma_s * mu

    def rhs(_t: float, y: NDArray[np.float64]) -> NDArray[np.float64]:
        r, u = y[:2], y[2:]
        dist = np.hypot(r[0], r[1])
        n = r / dist
        t = np.array([-n[1], n[0]])
        a = k_eff * (dia - dist) * n - c_n * np.dot(u, n) * n - c_t * np.dot(u, t) * t
        return np.concatenate([u, a])

    def separated(_t: float, y: NDArray[np.float64]) -> float:
        return float(np.hypot(y[0], y[1]) - dia)

    separated.terminal = True  # type: ignore[attr-defined]
    separated.direction = 1.0  # type: ignore[attr-defined]
    r_in = np.asarray(r_in, dtype=np.float64)
    u_in = np.asarray(u_in, dtype=np.float64)
    # start a hair inside so the event does not fire at t = 0
    t_skip = 1e-9
    y0 = np.concatenate([r_in + t_skip * u_in, u_in])
    sol = solve_ivp(
        rhs, (0.0, 100.0), y0, method="DOP853", rtol=1e-12, atol=1e-14, events=separated
    )
    if sol.status != 1:
        raise RuntimeError(f"two_body_contact: no separation found ({sol.message})")
    y_end = sol.y_events[0][0]
    return ContactResult(
        u_out=y_end[2:].copy(),
        duration=float(sol.t_events[0][0]) + t_skip,
        n_in=r_in / np.hypot(*r_in),
        n_out=y_end[:2] / np.hypot(*y_end[:2]),
    )
