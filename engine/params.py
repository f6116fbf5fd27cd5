"""Model and run parameters (SPEC §1), as frozen, range-checked dataclasses.

All quantities are in the paper's dimensionless units: [length] in units where r_g = 0.4 by
default, [mass] in element masses, [time] as in the paper. ``as_kernel()`` turns them into the
flat float64 NamedTuple that the Numba kernels take (style §4.2).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Literal, NamedTuple

Integrator = Literal["euler", "verlet"]
INTEGRATORS: tuple[str, ...] = ("euler", "verlet")
DYNAMICS: tuple[str, ...] = ("inertial", "overdamped")
DAMPING_MASSES: tuple[str, ...] = ("element", "reduced")
PLATE_FRICTIONS: tuple[str, ...] = ("viscous", "coulomb")


class KernelParams(NamedTuple):
    """Flat float64 parameters for the kernels (one tuple, no objects; style §4.2)."""

    k_g: float
    gamma: float
    gamma_s: float
    eta: float
    gravity: float
    radius: float
    mass: float
    reduced_mass: float  # 1.0: damping with the pair's reduced mass; 0.0: with the element mass
    coulomb: float  # 1.0: Coulomb plate friction mu_p m g; 0.0: viscous drag -eta m v
    mu_p: float
    v_reg: float
    dt: float
    overlap_max: float  # absolute overlap that counts as a blow-up [length]


def field_meta(units: str, long_name: str) -> dict[str, str]:
    """Metadata of a result field: CF ``units`` and ``long_name`` (archives copy them)."""
    return {"units": units, "long_name": long_name}


def _check(
    name: str, value: float, low: float, high: float = math.inf, *, open_low: bool = False
) -> None:
    ok = (value > low if open_low else value >= low) and value <= high and math.isfinite(value)
    if not ok:
        lo = "(" if open_low else "["
        hi = "]" if math.isfinite(high) else ")"
        raise ValueError(f"{name} = {value!r} is out of range; allowed: {lo}{low:g}, {high:g}{hi}")


@dataclass(frozen=True)
class ContactParams:
    """The force law of SPEC §1.

    Attributes:
        k_g: spring constant; elastic force k_g m (|r_ij| - 2 r_g) n [1/time^2].
        gamma: normal dissipation; force -gamma m_d (v_ij . n) n [1/time].
        gamma_s: shear friction; force -gamma_s m_d (v_ij . t) t [1/time].
        eta: viscous plate drag -eta m v [1/time] (plate_friction = 'viscous').
        gravity: g [length/time^2]; gravity force m g (sin theta, -cos theta).
        radius: element radius r_g [length].
        mass: element mass m [mass].
        damping_mass: 'element' (m_d = m, the paper as printed) or 'reduced'
            (m_d = m_i m_j / (m_i + m_j), the Gallas-type codes; immobile elements count as
            infinitely heavy).
        plate_friction: 'viscous' (-eta m v, default) or 'coulomb' (-mu_p m g v/|v|,
            regularised as -mu_p m g v / max(|v|, v_reg) below v_reg).
        mu_p: Coulomb plate friction coefficient (used only when plate_friction = 'coulomb').
        v_reg: regularisation speed of the Coulomb plate friction [length/time].
    """

    k_g: float = 20.0
    gamma: float = 2.4
    gamma_s: float = 1.2
    eta: float = 0.3
    gravity: float = 0.0025
    radius: float = 0.4
    mass: float = 1.0
    damping_mass: str = "element"
    plate_friction: str = "viscous"
    mu_p: float = 0.3
    v_reg: float = 1e-4

    def __post_init__(self) -> None:
        _check("k_g", self.k_g, 0.0, open_low=True)
        _check("gamma", self.gamma, 0.0)
        _check("gamma_s", self.gamma_s, 0.0)
        _check("eta", self.eta, 0.0)
        _check("gravity", self.gravity, 0.0)
        _check("radius", self.radius, 0.0, open_low=True)
        _check("mass", self.mass, 0.0, open_low=True)
        _check("mu_p", self.mu_p, 0.0)
        _check("v_reg", self.v_reg, 0.0, open_low=True)
        if self.damping_mass not in DAMPING_MASSES:
            raise ValueError(f"damping_mass = {self.damping_mass!r}; allowed: {DAMPING_MASSES}")
        if self.plate_friction not in PLATE_FRICTIONS:
            raise ValueError(
                f"plate_friction = {self.plate_friction!r}; allowed: {PLATE_FRICTIONS}"
            )

    def as_dict(self) -> dict[str, float | str]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


@dataclass(frozen=True)
class RunParams:
    """How the equations are integrated.

    Attributes:
        dt: time step [time]; checked against stability.critical_dt.
        integrator: 'euler' (semi-implicit Euler, forces from the lagged velocity) or 'verlet'
            (velocity Verlet with a predicted velocity for the velocity-dependent forces).
        skin: Verlet-list skin [length]; the list is rebuilt when an element moved skin/2.
        overlap_max_fraction: an overlap beyond this fraction of r_g stops the run as unstable.
        parallel: use the prange force loop (full list, gather) instead of the serial one.
        newton3: serial path only: half neighbour list and Newton's third law.
        energy_check_every: steps between the energy-growth checks (also the chunk length).
        dynamics: 'inertial' (Newton's m dv/dt = sum F, SPEC §1's default reading) or
            'overdamped' (inertia dropped: each grain's velocity solves the force balance
            F(x, v) = 0, see kernels "overdamped dynamics"; positions by explicit Euler,
            ``integrator`` unused). Overdamped needs viscous plate friction with eta > 0.
    """

    dt: float = 0.01
    integrator: str = "euler"
    skin: float = 0.06
    overlap_max_fraction: float = 0.5
    parallel: bool = False
    newton3: bool = True
    energy_check_every: int = 2000
    dynamics: str = "inertial"

    def __post_init__(self) -> None:
        _check("dt", self.dt, 0.0, open_low=True)
        _check("skin", self.skin, 0.0, open_low=True)
        _check("overlap_max_fraction", self.overlap_max_fraction, 0.0, 2.0, open_low=True)
        if self.integrator not in INTEGRATORS:
            raise ValueError(f"integrator = {self.integrator!r}; allowed: {INTEGRATORS}")
        if self.dynamics not in DYNAMICS:
            raise ValueError(f"dynamics = {self.dynamics!r}; allowed: {DYNAMICS}")
        if self.energy_check_every < 1:
            raise ValueError(
                f"energy_check_every = {self.energy_check_every}; allowed: an integer >= 1"
            )

    @property
    def integrator_code(self) -> int:
        return INTEGRATORS.index(self.integrator)


def check_dynamics(contact: ContactParams, run: RunParams) -> None:
    """Refuse contact parameters the chosen dynamics cannot use (ValueError naming both)."""
    if run.dynamics != "overdamped":
        return
    if contact.plate_friction != "viscous":
        raise ValueError(
            f"plate_friction = {contact.plate_friction!r} with dynamics = 'overdamped'; allowed: "
            "'viscous' (the overdamped velocity solve needs forces linear in the velocity)"
        )
    if not contact.eta > 0.0:
        raise ValueError(
            f"eta = {contact.eta!r} with dynamics = 'overdamped'; allowed: eta > 0 (a grain "
            "without contacts has no defined velocity without plate drag)"
        )


def as_kernel(contact: ContactParams, run: RunParams) -> KernelParams:
    """Flatten the parameters into the float64 tuple the kernels take."""
    return KernelParams(
        k_g=float(contact.k_g),
        gamma=float(contact.gamma),
        gamma_s=float(contact.gamma_s),
        eta=float(contact.eta),
        gravity=float(contact.gravity),
        radius=float(contact.radius),
        mass=float(contact.mass),
        reduced_mass=1.0 if contact.damping_mass == "reduced" else 0.0,
        coulomb=1.0 if contact.plate_friction == "coulomb" else 0.0,
        mu_p=float(contact.mu_p),
        v_reg=float(contact.v_reg),
        dt=float(run.dt),
        overlap_max=float(run.overlap_max_fraction * contact.radius),
    )
