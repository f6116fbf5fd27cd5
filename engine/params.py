"""Model and run parameters (SPEC §1), as frozen, range-checked dataclasses.

All quantities are in the paper's dimensionless units: [length] in units where r_g = 0.4 by
default, [mass] in element masses, [time] as in the paper. ``as_kernel()`` turns them into the
flat float64 NamedTuple that the Numba kernels take (style §4.2).
"""

from __future__ import annotations

import math
import types
import typing
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from functools import cache
from typing import Any, Literal, NamedTuple, TypeVar

from numpy import bool_ as np_bool

from .errors import ParameterError

Integrator = Literal["euler", "verlet"]
Dynamics = Literal["inertial", "overdamped"]
DampingMass = Literal["element", "reduced"]
PlateFriction = Literal["viscous", "coulomb", "stick"]
# the allowed values, derived from the types (exported: callers and tests use them)
INTEGRATORS: tuple[str, ...] = typing.get_args(Integrator)
DYNAMICS: tuple[str, ...] = typing.get_args(Dynamics)

T = TypeVar("T")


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
    # static friction (kernels section 8); read only by the frictional entry points
    mu: float  # interparticle friction coefficient
    k_t: float  # tangential spring constant k_t = k_t_ratio k_g [1/time^2]
    gamma_t: float  # tangential dashpot at the contact point [1/time]
    stick: float  # 1.0: stick-slip plate anchors of capacity mu_p m g; 0.0: none
    rolling: float  # 1.0: single elements rotate (disks of inertia m r_g^2/2)


# the paper's dimensionless base units; UDUNITS knows none of them (they are not SI units)
MODEL_UNITS = ("length", "time", "mass")


def udunits(model: str) -> str:
    """The UDUNITS expression of a model unit: model base units are dimensionless, so they
    drop out ('length/time' → '1', 'degree/time' → 'degree'); physical units stay ('s', 'rad',
    'degree', '1')."""
    num, _, den = model.partition("/")

    def physical(part: str) -> list[str]:
        return [t for t in part.split() if t.split("^")[0] not in MODEL_UNITS and t != "1"]

    top, bottom = physical(num), physical(den)
    out = " ".join(top) or "1"
    return out + ("/" + " ".join(bottom) if bottom else "")


def field_meta(units: str, long_name: str, dims: tuple[str, ...] = (),
               archived: bool = True) -> dict[str, str | bool | tuple[str, ...]]:
    """Metadata of a result or parameter field.

    Args:
        units: the unit in the paper's model units ('length/time', 'degree', 's', '1').
        long_name: what it is.
        dims: names of the dimensions of an array result, one per axis (its archive variable
            gets them after the grid's; a tuple of arrays, one per window, names the tuple's
            axis first). Every array result declares them: the archive infers none.
        archived: False for an array result the archive leaves out (the collapse's final
            positions: the pictures compute them again).

    Returns:
        ``units``: a valid UDUNITS expression (``udunits``: model units are '1'); ``units_model``:
        the model unit when it differs; ``long_name``; ``dims`` when given; ``archived`` when
        False.
    """
    meta: dict[str, str | bool | tuple[str, ...]] = {"units": udunits(units),
                                                     "long_name": long_name}
    if meta["units"] != units:
        meta["units_model"] = units
    if dims:
        meta["dims"] = dims
    if not archived:
        meta["archived"] = False
    return meta


def declared_dims(owner: str, name: str, meta: Mapping[str, Any]) -> tuple[str, ...] | None:
    """The dimensions an array result's metadata declares (``field_meta(dims=…)``), or None
    when it is not archived (``archived=False``).

    Raises:
        TypeError: it declares none (a programming error: the archive infers no dimension).
    """
    if meta.get("archived", True) is False:
        return None
    dims = meta.get("dims")
    if not dims:
        raise TypeError(f"{owner}.{name}: an array result without declared dims; declare "
                        "them in its metadata: field_meta(units, long_name, dims=(...)), or "
                        "archived=False")
    return tuple(str(d) for d in dims)


def param(default: T, units: str, long_name: str) -> T:
    """A parameter field with its default, ``units`` and ``long_name`` (``field_meta``).

    The study layer reads these (schema listing, archive coordinate attributes); the class
    docstring says the same for a reader of the code.
    """
    return field(default=default, metadata=field_meta(units, long_name))


@cache
def choices(cls: type, name: str) -> tuple[str, ...]:
    """The allowed values of a choice field (typed ``Literal[...]`` or ``Literal | None``); ()
    when the field is not a choice."""
    hint = typing.get_type_hints(cls)[name]
    if typing.get_origin(hint) in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(hint) if a is not type(None)]
        hint = args[0] if len(args) == 1 else Any
    if typing.get_origin(hint) is Literal:
        return tuple(str(a) for a in typing.get_args(hint))
    return ()


def check_choices(obj: Any) -> None:
    """Refuse a choice field of a dataclass whose value its ``Literal`` type does not allow.

    Raises:
        ParameterError: naming the class, the field, the value and the allowed values.
    """
    cls: type = type(obj)
    for f in fields(obj):
        allowed = choices(cls, f.name)
        value = getattr(obj, f.name)
        if allowed and value is not None and value not in allowed:
            raise ParameterError(cls.__name__, f.name, value, allowed)


MAGNITUDE = 1e12
"""Largest magnitude of a checked number, and 1/MAGNITUDE the smallest positive one: the
products and quotients of a few of them (an area over r_g^2, k_g dt^2, a capacity) stay within
1e±60, far inside the float range (1e±308), so no check or estimate overflows (width = 1e308
gave an OverflowError) and no r_g^2 underflows to 0. Twelve decades hold every scale of a pile
this code can simulate."""


def check_range(
    owner: str, name: str, value: float, low: float, high: float = MAGNITUDE, *,
    open_low: bool = False,
) -> None:
    """Refuse a number outside [low, high] (or (low, high]); ParameterError like the rest.

    ``high`` is at most ``MAGNITUDE``; an open bound at 0 means ``>= 1/MAGNITUDE``.
    """
    high = min(high, MAGNITUDE)
    tiny = open_low and low == 0.0
    ok = math.isfinite(value) and value <= high and (
        value >= 1.0 / MAGNITUDE if tiny else value > low if open_low else value >= low)
    if not ok:
        allowed = (f"[{1.0 / MAGNITUDE:g}, {high:g}]" if tiny
                   else f"{'(' if open_low else '['}{low:g}, {high:g}]")
        raise ParameterError(owner, name, value, allowed)


def check_positive(obj: Any, *names: str) -> None:
    """Refuse a field among ``names`` outside [1/MAGNITUDE, MAGNITUDE] (see ``MAGNITUDE``)."""
    for name in names:
        check_range(type(obj).__name__, name, getattr(obj, name), 0.0, open_low=True)


@dataclass(frozen=True)
class ContactParams:
    """The force law of SPEC §1.

    Attributes:
        k_g: spring constant; elastic force ``k_g m (|r_ij| - 2 r_g) n`` [1/time^2].
        gamma: normal dissipation; force -gamma m_d (v_ij . n) n [1/time].
        gamma_s: shear friction; force -gamma_s m_d (v_ij . t) t [1/time].
        eta: viscous plate drag -eta m v [1/time] (plate_friction = 'viscous').
        gravity: g [length/time^2]; gravity force m g (sin theta, -cos theta).
        radius: element radius r_g [length].
        mass: element mass m [mass].
        damping_mass: 'element' (m_d = m, the paper as printed) or 'reduced'
            (m_d = m_i m_j / (m_i + m_j), the Gallas-type codes; immobile elements count as
            infinitely heavy).
        plate_friction: 'viscous' (-eta m v, default), 'coulomb' (``-mu_p m g v/|v|``,
            regularised as ``-mu_p m g v / max(|v|, v_reg)`` below v_reg: no static regime) or
            'stick' (the viscous drag plus a stick-slip anchor per element: a spring k_t m xi_p
            on the element's displacement xi_p since it last slipped, capped at mu_p m g, so
            a loaded element sticks exactly until the load exceeds mu_p m g; kernels section 8).
        mu_p: plate friction coefficient ('coulomb' and 'stick'; unused by 'viscous').
        v_reg: regularisation speed of the Coulomb plate friction [length/time].
        mu: interparticle friction coefficient: a tangential spring per contact
            (Cundall-Strack), k_t m xi on the tangential slip xi of the contact points,
            capped at ``mu |F_n|`` by sliding, besides the viscous shear gamma_s; also against
            flat walls. 0 (the default) is the paper's model, computed by the frictionless
            kernels bit for bit.
        k_t_ratio: tangential spring constant over k_g (k_t = k_t_ratio k_g) [1]; 2/7, the
            usual ratio of the DEM codes (Silbert et al. 2001; LAMMPS gran/hooke/history's
            suggestion), also the anchors' stiffness.
        gamma_t: damping of the tangential spring, at the contact point and inside the cap
            (-gamma_t m_d v_t of the contact points, with grain and disk rotation) [1/time];
            0: the viscous shear gamma_s at the element centres is the only tangential
            damping (the paper's). Rolling disks need it: gamma_s does not reach their spin.
        rolling: single elements rotate as disks of inertia m r_g^2/2 (tangential forces at
            the contact point turn them); False: they carry no rotation (the paper's model).
    """

    k_g: float = param(20.0, "1/time^2", "spring constant")
    gamma: float = param(2.4, "1/time", "normal dissipation")
    gamma_s: float = param(1.2, "1/time", "shear friction")
    eta: float = param(0.3, "1/time", "viscous plate drag")
    gravity: float = param(0.0025, "length/time^2", "gravity g")
    radius: float = param(0.4, "length", "element radius r_g")
    mass: float = param(1.0, "mass", "element mass m")
    damping_mass: DampingMass = param("element", "1", "mass of the damping forces")
    plate_friction: PlateFriction = param("viscous", "1", "plate friction law")
    mu_p: float = param(0.3, "1", "plate friction coefficient (coulomb, stick)")
    v_reg: float = param(1e-4, "length/time", "regularisation speed of the Coulomb friction")
    mu: float = param(0.0, "1", "interparticle friction coefficient")
    k_t_ratio: float = param(2.0 / 7.0, "1", "tangential spring constant over k_g")
    gamma_t: float = param(0.0, "1/time", "tangential dashpot at the contact point")
    rolling: bool = param(False, "1", "single elements rotate as disks")

    def __post_init__(self) -> None:
        own = "ContactParams"
        check_range(own, "k_g", self.k_g, 0.0, open_low=True)
        check_range(own, "gamma", self.gamma, 0.0)
        check_range(own, "gamma_s", self.gamma_s, 0.0)
        check_range(own, "eta", self.eta, 0.0)
        check_range(own, "gravity", self.gravity, 0.0)
        check_range(own, "radius", self.radius, 0.0, open_low=True)
        check_range(own, "mass", self.mass, 0.0, open_low=True)
        check_range(own, "mu_p", self.mu_p, 0.0)
        check_range(own, "v_reg", self.v_reg, 0.0, open_low=True)
        check_range(own, "mu", self.mu, 0.0)
        check_range(own, "k_t_ratio", self.k_t_ratio, 0.0, open_low=True)
        check_range(own, "gamma_t", self.gamma_t, 0.0)
        check_choices(self)
        if not isinstance(self.rolling, (bool, np_bool)):
            raise ParameterError(own, "rolling", self.rolling, "true or false")

    @property
    def friction(self) -> bool:
        """True when contacts or plates carry static friction (history springs): mu > 0, or
        stick plates with mu_p > 0. Only then do the frictional kernels run."""
        return self.mu > 0.0 or (self.plate_friction == "stick" and self.mu_p > 0.0)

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
        sleep: grains at rest sleep (kernels section 10): not integrated, their contact forces
            with each other frozen, until touched by a moving grain or loaded differently.
            Semi-implicit Euler, serial, inertial dynamics only. False: today's kernels, bit
            for bit.
        sleep_speed: a grain falls asleep while its fastest element is slower than this
            [length/time] ...
        sleep_force: ... and its net force below this fraction of its weight (torque: of
            weight x r_g) [1] ...
        sleep_hold: ... for this long without a break [time].
        wake_speed: a sleeping grain wakes when an awake element faster than this touches it
            [length/time] ...
        wake_force: ... or when its net load changes by more than this fraction of its weight
            (torque: weight x r_g) from its load on falling asleep; gravity turning by
            wake_force radians counts as much [1].
    """

    dt: float = param(0.01, "time", "time step")
    integrator: Integrator = param("euler", "1", "integrator")
    skin: float = param(0.06, "length", "Verlet-list skin")
    overlap_max_fraction: float = param(0.5, "1", "largest overlap before a blow-up, in r_g")
    parallel: bool = param(False, "1", "prange force loop")
    newton3: bool = param(True, "1", "half neighbour list and Newton's third law")
    energy_check_every: int = param(2000, "1", "steps between energy-growth checks")
    dynamics: Dynamics = param("inertial", "1", "equations of motion")
    sleep: bool = param(False, "1", "grains at rest sleep")
    sleep_speed: float = param(1e-4, "length/time", "sleep: largest element speed")
    sleep_force: float = param(0.01, "1", "sleep: largest net force / weight")
    sleep_hold: float = param(3.0, "time", "sleep: time the thresholds must hold")
    wake_speed: float = param(2e-3, "length/time", "wake: speed of a touching element")
    wake_force: float = param(3.0, "1", "wake: change of the net load / weight")

    def __post_init__(self) -> None:
        own = "RunParams"
        check_range(own, "dt", self.dt, 0.0, open_low=True)
        check_range(own, "skin", self.skin, 0.0, open_low=True)
        for name in ("sleep_speed", "sleep_force", "sleep_hold", "wake_speed", "wake_force"):
            check_range(own, name, getattr(self, name), 0.0, open_low=True)
        if not isinstance(self.sleep, (bool, np_bool)):
            raise ParameterError(own, "sleep", self.sleep, "true or false")
        check_range(own, "overlap_max_fraction", self.overlap_max_fraction, 0.0, 2.0,
                    open_low=True)
        check_choices(self)
        if self.energy_check_every < 1:
            raise ParameterError(own, "energy_check_every", self.energy_check_every,
                                 "an integer >= 1")

    @property
    def integrator_code(self) -> int:
        return INTEGRATORS.index(self.integrator)


def check_dynamics(contact: ContactParams, run: RunParams) -> None:
    """Refuse contact parameters the chosen dynamics cannot use (ParameterError naming the
    run's field, with the contact's value that excludes it)."""
    if contact.friction and run.dynamics == "overdamped":
        raise ParameterError(
            "RunParams", "dynamics", run.dynamics,
            "'inertial' with static friction (mu > 0 or stick plates): the overdamped "
            "velocity solve needs forces linear in the velocity, which capped springs are not")
    if contact.friction and run.integrator != "euler":
        raise ParameterError(
            "RunParams", "integrator", run.integrator,
            "'euler' with static friction (mu > 0 or stick plates; the frictional kernels "
            "integrate by semi-implicit Euler)")
    if run.sleep:
        check_sleep(run)
    if run.dynamics != "overdamped":
        return
    if contact.plate_friction not in ("viscous", "stick"):
        raise ParameterError(
            "RunParams", "dynamics", run.dynamics,
            f"'inertial' with plate_friction = {contact.plate_friction!r} (the overdamped "
            "velocity solve needs forces linear in the velocity)")
    if not contact.eta > 0.0:
        raise ParameterError(
            "RunParams", "dynamics", run.dynamics,
            f"'inertial' with eta = {contact.eta!r} (overdamped: a grain without contacts has "
            "no defined velocity without plate drag)")


SLEEP_SCHEME = ("false with {key} = {value!r}: the sleeping kernel (kernels section 10) "
                "integrates the inertial dynamics by semi-implicit Euler, serially")


def check_sleep(run: RunParams) -> None:
    """Refuse sleeping with a scheme the sleeping kernel does not integrate (ParameterError
    naming RunParams.sleep, with the field that excludes it)."""
    for key, ok in (("dynamics", run.dynamics == "inertial"), ("integrator",
                    run.integrator == "euler"), ("parallel", not run.parallel)):
        if not ok:
            raise ParameterError("RunParams", "sleep", run.sleep,
                                 SLEEP_SCHEME.format(key=key, value=getattr(run, key)))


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
        mu=float(contact.mu),
        k_t=float(contact.k_t_ratio * contact.k_g),
        gamma_t=float(contact.gamma_t),
        stick=1.0 if contact.plate_friction == "stick" and contact.mu_p > 0.0 else 0.0,
        rolling=1.0 if contact.rolling else 0.0,
    )
