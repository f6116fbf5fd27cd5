"""Analytic contact values and the time-step stability limit (SPEC §1).

Two-element contact (relative coordinate, gravity and drag off): a mobile pair has reduced mass
m/2, so x'' = -(2 k_g) x - (2 gamma m_d/m) x'; against an immobile element the mobile element
alone moves: x'' = -k_g x - (gamma m_d/m) x'. For an underdamped linear contact
omega_0^2 = k_eff, zeta = c_eff/(2 omega_0), t_c = pi/(omega_0 sqrt(1 - zeta^2)) and the
normal restitution e = exp(-pi zeta / sqrt(1 - zeta^2)), independent of impact speed.

Stability of an explicit scheme is set by the stiffest collective mode of a packing, not by a
pair. ``critical_dt`` takes the triangular packing of spacing 2 r_g (coordination 6, the densest
a 2D monodisperse packing gets): at each wave vector q of its Brillouin zone the linearised
equations are x'' = -K(q) x - C(q) x' with
    K(q) = k_g sum_b (1 - cos q.a_b) n_b n_b^T,
    C(q) = sum_b (1 - cos q.a_b) (gamma m_d n_b n_b^T + gamma_s m_d t_b t_b^T)/m + eta,
(max eigenvalue of K is 6 k_g at the zone edge). One step of the integrator is a linear map of
(x, v); the limit is the largest dt at which its spectral radius stays <= 1 for every q.
Rigid clumps have larger effective masses at their elements (1/m_eff = 1/M + d^2/I), so a
monomer packing is the stiffest case.

For 'verlet' the linear analysis is not enough: its predicted velocity (v + dt a, with the
acceleration of the previous step) feeds contacts that open and close, and a gravity-loaded
patch pressed to overlap 0.02 blows up (energy growth) from 0.6 of the linear limit while it
settles at 0.5 (tests/engine/test_stability.py; Euler settles at 0.95 of its limit). Settled
piles measured in benchmarks/stability.md (at a factor of 0.5) also showed a band of bounded
"chatter" — no blow-up, but no rest either — from 0.46 (k_g = 50) and 0.48 (k_g = 20) of the
linear limit. The Verlet limit is therefore the linear one times VERLET_SAFETY = 0.45, a
measured factor below every observed failure.

Overdamped dynamics (RunParams.dynamics = 'overdamped') solves C v = -K x for the velocity and
steps x += dt v: explicit Euler on x' = -C^{-1} K x, stable while dt lambda <= 2 for every
eigenvalue lambda of C^{-1} K (real and >= 0: both symmetric, C positive definite); see
``overdamped_critical_dt`` for the bound used.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from .errors import ParameterError, StepTooLarge
from .params import INTEGRATORS, ContactParams, RunParams, check_dynamics

VERLET_SAFETY = 0.45
OVERDAMPED_SAFETY = 0.5
OVERDAMPED_MOVE = 0.1  # overdamped: largest move per step at the terminal speed, in r_g


@dataclass(frozen=True)
class ContactValues:
    """Analytic linear-contact values.

    Attributes:
        omega0: undamped angular frequency [1/time].
        zeta: damping ratio [1].
        t_c: contact duration (half a damped period) [time]; inf when overdamped.
        restitution: normal coefficient of restitution [1]; 0 when overdamped.
    """

    omega0: float
    zeta: float
    t_c: float
    restitution: float


def _values(k_eff: float, c_eff: float) -> ContactValues:
    w0 = math.sqrt(k_eff)
    zeta = c_eff / (2.0 * w0)
    if zeta >= 1.0:
        return ContactValues(w0, zeta, math.inf, 0.0)
    s = math.sqrt(1.0 - zeta * zeta)
    return ContactValues(w0, zeta, math.pi / (w0 * s), math.exp(-math.pi * zeta / s))


def pair_contact(contact: ContactParams) -> ContactValues:
    """Head-on contact of two mobile elements (SPEC §1: e = 0.276, t_c = 0.537 at defaults)."""
    md = 0.5 if contact.damping_mass == "reduced" else 1.0
    return _values(2.0 * contact.k_g, 2.0 * contact.gamma * md)


def wall_contact(contact: ContactParams) -> ContactValues:
    """Head-on contact of a mobile element with an immobile one (or a flat wall)."""
    return _values(contact.k_g, contact.gamma)


def tangential_decay_rate(contact: ContactParams, against_wall: bool = False) -> float:
    """Decay rate of the tangential relative velocity during a contact [1/time].

    Two mobile monomers: d(v_t)/dt = -2 gamma_s (m_d/m) v_t; against an immobile element:
    -gamma_s v_t (plate drag adds eta to the element's own velocity decay, not to v_t of a pair).
    """
    md = 0.5 if contact.damping_mass == "reduced" else 1.0
    return contact.gamma_s if against_wall else 2.0 * contact.gamma_s * md


def _lattice_matrices(contact: ContactParams, nq: int = 24) -> tuple[np.ndarray, np.ndarray]:
    """K(q) and C(q) per unit mass for the triangular lattice: (n_q, 2, 2) each, or (n_q, 3, 3)
    with rolling disks (the third coordinate the disk's turn, scaled by sqrt(I/m) = r_g/sqrt 2
    so that the mass matrix is the identity).

    Static friction (ContactParams.friction) adds the tangential springs k_t of every bond
    (sticking, the stiffest state), their dashpot gamma_t, and the plate anchors' k_t. A bond's
    contact-point slip under a Bloch wave (u, phi) e^{i q.a} is s_b = (1 - e_b) t_b.u +
    r_g (1 + e_b) phi, e_b = e^{i q.a_b}; summed over the six bonds (each shared by two
    elements) its energy gives K_t(q) = k_t / 2 sum_b conj(c_b) c_b^T with c_b = ((1 - e_b) t_b,
    sqrt 2 (1 + e_b)) in the scaled coordinates, which for translation alone is
    k_t sum_b (1 - cos q.a_b) t_b t_b^T.
    """
    md = 0.5 if contact.damping_mass == "reduced" else 1.0
    angles = np.deg2rad(np.arange(0, 360, 60))
    n = np.stack([np.cos(angles), np.sin(angles)], axis=1)  # bond directions (unit)
    t = np.stack([-n[:, 1], n[:, 0]], axis=1)
    a = n  # lattice vectors in units of the spacing
    b1 = 2 * np.pi * np.array([1.0, -1.0 / math.sqrt(3.0)])
    b2 = 2 * np.pi * np.array([0.0, 2.0 / math.sqrt(3.0)])
    u = np.arange(nq) / nq
    uu, vv = np.meshgrid(u, u, indexing="ij")
    q = uu.reshape(-1, 1) * b1 + vv.reshape(-1, 1) * b2  # (n_q, 2)
    w = 1.0 - np.cos(q @ a.T)  # (n_q, 6)
    nn = np.einsum("bi,bj->bij", n, n)
    tt = np.einsum("bi,bj->bij", t, t)
    k = contact.k_g * np.einsum("qb,bij->qij", w, nn)
    gam = contact.gamma * md
    gs = contact.gamma_s * md
    c = np.einsum("qb,bij->qij", w, gam * nn + gs * tt)
    if contact.plate_friction in ("viscous", "stick"):
        c = c + contact.eta * np.eye(2)
    if not contact.friction:
        return k, c
    k_t = contact.k_t_ratio * contact.k_g
    g_t = contact.gamma_t * md
    anchor = k_t if contact.plate_friction == "stick" and contact.mu_p > 0 else 0.0
    if not contact.rolling:
        k = k + k_t * np.einsum("qb,bij->qij", w, tt) + anchor * np.eye(2)
        c = c + g_t * np.einsum("qb,bij->qij", w, tt)
        return k, c
    e = np.exp(1j * (q @ a.T))  # (n_q, 6)
    cb = np.concatenate([(1.0 - e)[..., None] * t[None], (math.sqrt(2.0) * (1.0 + e))[..., None]],
                        axis=2)  # (n_q, 6, 3)
    outer = 0.5 * np.einsum("qbi,qbj->qij", np.conj(cb), cb)
    k3 = np.zeros((q.shape[0], 3, 3), dtype=complex)
    c3 = np.zeros((q.shape[0], 3, 3), dtype=complex)
    k3[:, :2, :2] = k + anchor * np.eye(2)
    c3[:, :2, :2] = c
    return k3 + k_t * outer, c3 + g_t * outer


def _step_matrix(k: np.ndarray, c: np.ndarray, dt: float, integrator: str) -> np.ndarray:
    """(n_q, 2d, 2d) linear map of one step on (x, v) for x'' = -K x - C v, K and C (n_q, d, d)."""
    nq, d = k.shape[0], k.shape[1]
    eye = np.broadcast_to(np.eye(d), (nq, d, d))
    m = np.zeros((nq, 2 * d, 2 * d), dtype=np.result_type(k, c))
    if integrator == "euler":
        # v' = v + dt(-K x - C v); x' = x + dt v'
        vx = -dt * k
        vv = eye - dt * c
        m[:, d:, :d] = vx
        m[:, d:, d:] = vv
        m[:, :d, :d] = eye + dt * vx
        m[:, :d, d:] = dt * vv
        return m
    # velocity Verlet, predicted velocity v + dt a for the force (kernels._verlet_*)
    h = 0.5 * dt
    # a = -K x - C v  -> A = [-K, -C]
    a_x = -k
    a_v = -c
    # v_half = v + h a
    vh_x = h * a_x
    vh_v = eye + h * a_v
    # x' = x + dt v_half
    x1_x = eye + dt * vh_x
    x1_v = dt * vh_v
    # v_pred = v_half + h a
    vp_x = vh_x + h * a_x
    vp_v = vh_v + h * a_v
    # a' = -K x' - C v_pred
    a1_x = -k @ x1_x - c @ vp_x
    a1_v = -k @ x1_v - c @ vp_v
    # v' = v_half + h a'
    m[:, :d, :d] = x1_x
    m[:, :d, d:] = x1_v
    m[:, d:, :d] = vh_x + h * a1_x
    m[:, d:, d:] = vh_v + h * a1_v
    return m


def _spectral_radius(k: np.ndarray, c: np.ndarray, dt: float, integrator: str) -> float:
    return float(np.max(np.abs(np.linalg.eigvals(_step_matrix(k, c, dt, integrator)))))


@lru_cache(maxsize=256)
def _critical_dt_cached(contact: ContactParams, integrator: str) -> float:
    k, c = _lattice_matrices(contact)
    tol = 1e-9

    def stable(dt: float) -> bool:
        return _spectral_radius(k, c, dt, integrator) <= 1.0 + tol

    lo = 0.0
    hi = 4.0 / math.sqrt(6.0 * contact.k_g)  # twice the frictionless undamped limit 2/omega_max
    while stable(hi):
        lo, hi = hi, 2.0 * hi
        if hi > 1e6:
            return math.inf
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if stable(mid) else (lo, mid)
    return lo


def critical_dt(contact: ContactParams, integrator: str = "euler") -> float:
    """Largest stable step for a triangular packing of these contacts [time]."""
    if integrator not in INTEGRATORS:
        raise ParameterError("RunParams", "integrator", integrator, INTEGRATORS)
    linear = _critical_dt_cached(contact, integrator)
    return VERLET_SAFETY * linear if integrator == "verlet" else linear


def overdamped_linear_bound(contact: ContactParams) -> float:
    """The linear stability bound of the overdamped dynamics over every packing [time].

    Per unit mass the dynamics is x' = -C^{-1} K x, stable while dt lambda <= 2 for every
    eigenvalue of C^{-1} K. Every bond's damping is at least gamma_min times its stiffness over
    k_g (gamma_min = gamma m_d/m of a mobile pair, <= gamma of a wall contact), so
    C >= eta + (gamma_min/k_g) K and lambda <= K_max / (eta + gamma_min K_max / k_g); with at most
    six contacts per element, Gershgorin gives K_max <= 12 k_g. The triangular lattice's own
    limit (C(q)^{-1} K(q) over its zone) is not a bound here: a pressed pair or chain, with fewer
    damped bonds per unit stiffness, blows up first (measured: a lattice pile at 0.9 of the
    lattice value). Rigid clumps only add damping for the same stiffness.
    """
    md = 0.5 if contact.damping_mass == "reduced" else 1.0
    k_max = 12.0 * contact.k_g
    lam = k_max / (contact.eta + contact.gamma * md * k_max / contact.k_g)
    return 2.0 / lam


def overdamped_critical_dt(contact: ContactParams) -> float:
    """Largest step of the overdamped dynamics [time]: the smaller of two limits.

    Stability: the linear bound (``overdamped_linear_bound``) times OVERDAMPED_SAFETY = 0.5. The
    bound is linear: contacts that open and close within a step make a piecewise-linear map it
    does not cover, and flowing piles (tilted 25°, 60 elements) failed from 0.7 of it at
    k_g = 1000, gamma = gamma_s = 100 (0.95 at the defaults), while every scene measured ran at
    0.5. Resolution: for soft, strongly damped contacts the bound grows without limit (k_g = 1,
    gamma = 100: dt = 100), and piles blew up at 0.25 of it because grains crossed their
    contacts in one step (benchmarks/stability.md); a grain at the drag terminal speed g/eta
    must move at most OVERDAMPED_MOVE = 0.1 r_g per step, dt <= 0.1 r_g eta / g.
    """
    limit = OVERDAMPED_SAFETY * overdamped_linear_bound(contact)
    if contact.gravity > 0.0:
        limit = min(limit, OVERDAMPED_MOVE * contact.radius * contact.eta / contact.gravity)
    return limit


def step_limit(contact: ContactParams, run: RunParams) -> tuple[float, str]:
    """(stability limit [time], name of the scheme) for these contacts and run settings."""
    check_dynamics(contact, run)
    if run.dynamics == "overdamped":
        return overdamped_critical_dt(contact), "overdamped"
    return critical_dt(contact, run.integrator), run.integrator


def linear_critical_dt(contact: ContactParams, integrator: str = "euler") -> float:
    """The linear lattice limit without the Verlet safety factor [time] (for benchmarks)."""
    return _critical_dt_cached(contact, integrator)


def check_dt(contact: ContactParams, run: RunParams) -> float:
    """Return the stability limit, or raise StepTooLarge when run.dt is at or beyond it."""
    limit, scheme = step_limit(contact, run)
    if not run.dt < limit:
        raise StepTooLarge(
            run.dt, limit, scheme,
            f"k_g = {contact.k_g:g}, gamma = {contact.gamma:g}, gamma_s = {contact.gamma_s:g}, "
            f"eta = {contact.eta:g}, m = {contact.mass:g}",
        )
    return limit
