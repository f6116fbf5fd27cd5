"""Energy minimisation of a pile over its grains' positions and orientations (FIRE).

With the paper's force law (no tangential springs, no Coulomb cap) the dissipative forces vanish
at rest, so a pile at rest is a local minimum of U = elastic + gravitational energy (SPEC §3).
``minimize(sim)`` takes the Simulation's state to the nearest such minimum (in FIRE's sense:
downhill with inertia) by the kernel ``kernels.minimize_fire``: FIRE 2.0 (Bitzek et al., PRL 97,
170201, 2006; Guenole et al., Comput. Mater. Sci. 175, 109584, 2020; LAMMPS ``min_fire.cpp``)
with the rigid-body power P = F.V + tau omega of HOOMD-blue's ``FIREEnergyMinimizer`` (Nguyen et
al., Comput. Phys. Commun. 182, 2307, 2011). Defaults are the FIRE 2.0 paper's (n_delay 20,
f_inc 1.1, f_dec 0.5, alpha_start 0.25, f_alpha 0.99, N_P-max 2000) except the step, which is
set by this model's stiffest vibration.

Convergence: every grain's net force ``|F| <= tolerance x M g`` (its weight), and every rigid
grain's torque ``|tau| <= tolerance x M g r_g``. Why 1e-4 (the default): a residual force dF
leaves a position error dF / k along a mode of stiffness k. The stiffest modes are contacts,
k = k_g m, so the error is <= tolerance x g/k_g = 1.25e-8 [length] at the defaults; the softest
modes of a stable pile are held by gravity alone (a grain in a floor pocket: k ~ M g / r_g), so
the error is <= tolerance x r_g = 4e-5 [length] — 2,500 times below the avalanche detector's
0.25 r_g. Only within a hair of an instability (where the softest stiffness goes to zero) is
the error larger, and there the minimisation is slow to converge: that shows as ``converged``
False (recorded, never passed silently), not as a wrong answer.

The driver rebuilds the neighbour list when the kernel asks, stops when ``until`` says so (checked
every ``check_every`` iterations; the tilt protocol stops a failing increment once the detector
fires) and leaves every velocity at zero. It runs the serial kernel whatever the thread mode
(kernels: "energy minimisation"), so its result does not depend on the thread count.
"""

from __future__ import annotations

import math
import typing
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from . import kernels
from .errors import ParameterError, Unstable
from .params import ContactParams, check_choices, field_meta, param
from .simulation import Simulation, check_contained
from .state import State

MINIMIZE_STATUSES: tuple[str, ...] = ("converged", "max_iterations", "stuck", "stopped")
MinimizeMethod = Literal["fire", "lbfgs"]
MINIMIZE_METHODS: tuple[str, ...] = typing.get_args(MinimizeMethod)
LBFGS_FRICTION = ("'fire' with static friction (mu > 0 or stick plates): each force evaluation "
                  "commits the springs' slips, and a line search evaluates trial points it "
                  "does not keep")


@dataclass(frozen=True)
class MinimizeSettings:
    """FIRE energy minimiser (module docstring).

    Attributes:
        method: 'fire' (FIRE 2.0, the reference; static friction needs it) or 'lbfgs'
            (limited-memory BFGS with a backtracking line search, kernels section 9;
            frictionless piles only) over the same coordinates, to the same tolerance.
        tolerance: convergence: max grain ``|F| / (M g)`` and max rigid-grain ``|tau| / (M g r_g)``
            both at most this [1] (module docstring: why 1e-4).
        max_iterations: cap of one minimisation [1]; beyond it the result says not converged.
        dt_max: largest FIRE step, as a fraction of the undamped stability limit of
            semi-implicit Euler 2/sqrt(6 k_g) of the stiffest packing mode [1] (0.5: 0.091
            [time] at k_g = 20; scaled so that a study over k_g stays stable).
        dt_start: first FIRE step, same units [1].
        dt_min: smallest FIRE step after decreases, same units [1].
        n_delay: iterations with P > 0 before dt grows (and none of the first n_delay
            iterations decreases it) [1].
        f_inc: dt growth factor [1]. f_dec: dt decrease factor after P <= 0 [1].
        alpha_start: FIRE velocity mixing at a restart [1]. f_alpha: its decay factor [1].
        max_uphill: iterations with P <= 0 in a row after which the minimisation gives up
            ('stuck') [1].
        max_move: no element moves further than this per iteration [r_g].
        check_every: iterations between two ``until`` checks [1].
        memory: 'lbfgs': curvature pairs (s, y) kept [1].
    """

    method: MinimizeMethod = param("fire", "1", "energy minimiser")
    tolerance: float = param(1e-4, "1", "convergence: max grain force / weight")
    max_iterations: int = param(50_000, "1", "iteration cap of one minimisation")
    dt_max: float = param(0.5, "1", "largest FIRE step / undamped Euler step limit")
    dt_start: float = param(0.1, "1", "first FIRE step / undamped Euler step limit")
    dt_min: float = param(0.002, "1", "smallest FIRE step / undamped Euler step limit")
    n_delay: int = param(20, "1", "iterations with P > 0 before the step grows")
    f_inc: float = param(1.1, "1", "FIRE step growth factor")
    f_dec: float = param(0.5, "1", "FIRE step decrease factor")
    alpha_start: float = param(0.25, "1", "FIRE velocity mixing at a restart")
    f_alpha: float = param(0.99, "1", "FIRE mixing decay factor")
    max_uphill: int = param(2000, "1", "uphill iterations in a row before giving up")
    max_move: float = param(0.05, "1", "largest move of an element per iteration, in r_g")
    check_every: int = param(100, "1", "iterations between two stop checks")
    memory: int = param(5, "1", "lbfgs: curvature pairs kept")

    def __post_init__(self) -> None:
        name = type(self).__name__
        check_choices(self)
        for key in ("tolerance", "dt_max", "dt_start", "dt_min", "max_move", "alpha_start",
                    "f_alpha", "f_dec"):
            v = getattr(self, key)
            if not (math.isfinite(v) and v > 0):
                raise ParameterError(name, key, v, "> 0")
        for key in ("max_iterations", "n_delay", "max_uphill", "check_every", "memory"):
            v = getattr(self, key)
            if isinstance(v, bool) or int(v) != v or v < (0 if key == "n_delay" else 1):
                low = 0 if key == "n_delay" else 1
                raise ParameterError(name, key, v, f"an integer >= {low}")
        if self.dt_max > 1.0:
            raise ParameterError(name, "dt_max", self.dt_max,
                                 "(0, 1] (a fraction of the stability limit)")
        if self.dt_start > self.dt_max:
            raise ParameterError(name, "dt_start", self.dt_start, f"<= dt_max = {self.dt_max!r}")
        if self.dt_min > self.dt_start:
            raise ParameterError(name, "dt_min", self.dt_min,
                                 f"<= dt_start = {self.dt_start!r}")
        for key in ("alpha_start", "f_alpha", "f_dec"):
            v = getattr(self, key)
            if not v < 1.0:
                raise ParameterError(name, key, v, "(0, 1)")
        if not (math.isfinite(self.f_inc) and self.f_inc > 1.0):
            raise ParameterError(name, "f_inc", self.f_inc, "> 1")
        if self.max_move > 1.0:
            raise ParameterError(name, "max_move", self.max_move, "(0, 1] [r_g]")

    def kernel_params(self, k_g: float, radius: float) -> kernels.FireParams:
        """The absolute FIRE parameters for a contact stiffness k_g [1/time^2] and r_g."""
        limit = 2.0 / math.sqrt(6.0 * k_g)
        return kernels.FireParams(
            dt_max=self.dt_max * limit, dt_min=self.dt_min * limit, f_inc=float(self.f_inc),
            f_dec=float(self.f_dec), alpha_start=float(self.alpha_start),
            f_alpha=float(self.f_alpha), n_delay=float(self.n_delay),
            max_uphill=float(self.max_uphill), tolerance=float(self.tolerance),
            max_move=float(self.max_move * radius),
        )

    def lbfgs_params(self, k_g: float, radius: float) -> kernels.LbfgsParams:
        """The absolute L-BFGS parameters for k_g [1/time^2] and r_g [length]; the first
        inverse-Hessian scale is that of the stiffest packing mode, 1 / (6 k_g) [time^2]."""
        return kernels.LbfgsParams(memory=float(self.memory), tolerance=float(self.tolerance),
                                   max_move=float(self.max_move * radius),
                                   h0=1.0 / (6.0 * k_g))


def check_method(settings: MinimizeSettings, contact: ContactParams) -> None:
    """Refuse 'lbfgs' for a contact law with static friction (kernels section 9).

    Raises:
        ParameterError: naming MinimizeSettings.method.
    """
    if settings.method == "lbfgs" and contact.friction:
        raise ParameterError("MinimizeSettings", "method", settings.method, LBFGS_FRICTION)


@dataclass(frozen=True)
class MinimizeResult:
    """What one minimisation did.

    Attributes:
        converged: the residuals met the tolerance.
        status: 'converged', 'max_iterations' (cap reached), 'stuck' (max_uphill iterations
            with P <= 0 in a row) or 'stopped' (``until`` said so first).
        iterations: FIRE iterations (position updates) [1].
        force_evaluations: force passes, including the one at each kernel entry and after each
            velocity reset [1].
        residual_force: max grain ``|F| / (M g)`` at the end [1].
        residual_torque: max rigid-grain ``|tau| / (M g r_g)`` at the end [1].
        rebuilds: neighbour-list rebuilds [1].
        max_overlap: largest overlap at the end [length].
    """

    converged: bool = field(metadata=field_meta("1", "minimisation converged"))
    status: str = field(metadata=field_meta("", "how the minimisation ended"))
    iterations: int = field(metadata=field_meta("1", "FIRE iterations"))
    force_evaluations: int = field(metadata=field_meta("1", "force evaluations"))
    residual_force: float = field(metadata=field_meta("1", "max grain force / weight"))
    residual_torque: float = field(metadata=field_meta("1", "max grain torque / (weight r_g)"))
    rebuilds: int = field(metadata=field_meta("1", "neighbour-list rebuilds"))
    max_overlap: float = field(metadata=field_meta("length", "largest overlap at the end"))

    @property
    def residual(self) -> float:
        """The larger of the two residuals [1]."""
        return max(self.residual_force, self.residual_torque)


def minimize(
    sim: Simulation,
    settings: MinimizeSettings | None = None,
    until: Callable[[Simulation], bool] | None = None,
) -> MinimizeResult:
    """Minimise U over the grains of ``sim.state`` at its gravity angle (state changed in place).

    Args:
        sim: the Simulation (state, force law, neighbour list); its thread mode only chooses the
            list (half list for the serial Newton-3 mode, else the full list), never threads.
        settings: FIRE parameters and tolerance.
        until: optional early stop, called every ``settings.check_every`` iterations; True stops
            the minimisation with status 'stopped'.

    Returns:
        MinimizeResult. Every velocity (element, grain, angular) is zero afterwards, as are the
        grains' accelerations.

    Raises:
        ParameterError: gravity is 0 (the tolerance is relative to the weight), or 'lbfgs'
            with static friction (``check_method``).
        Unstable: non-finite positions, an overlap beyond the run's bound or an element
            outside the box.
    """
    settings = settings or MinimizeSettings()
    contact = sim.contact
    if not contact.gravity > 0.0:
        raise ParameterError("ContactParams", "gravity", contact.gravity,
                             "> 0 with a minimisation (the convergence tolerance is relative "
                             "to the grains' weight)")
    check_method(settings, contact)
    if settings.method == "lbfgs":
        return _minimize_lbfgs(sim, settings, until)
    s = sim.state
    fp = settings.kernel_params(contact.k_g, contact.radius)
    s.vel[:] = 0.0
    s.com_vel[:] = 0.0
    s.omega[:] = 0.0
    sim.rebuild()
    rebuilds = 1
    pos_ref = s.pos.copy()
    # static friction: the springs' slips are the moves of the minimisation (kernels section
    # 8), their history on the list this driver passes (the public numbering), from and back
    # to the State at every rebuild and at the end
    nbr_start, nbr_idx = sim.neighbor_list()
    half = sim.mode == kernels.SERIAL_HALF
    # None: the kernel's frictionless specialisation (it reads the history when mu > 0 or
    # on stick plates, even of mu_p = 0, which keep no history: an empty one)
    hist: NDArray[np.float64] | None = None
    if sim.friction:
        hist = _history_on(s, nbr_start, nbr_idx, half)
    elif sim.kp.mu > 0.0 or sim.kp.stick > 0.0:
        hist = np.zeros(0)
    pos_prev = s.pos.copy()
    ang_prev = s.angle.copy()
    fire_state = np.array([fp.dt_max * settings.dt_start / settings.dt_max, fp.alpha_start])
    fire_counts = np.zeros(4, dtype=np.int64)
    out = np.zeros(3)
    force = np.zeros((s.n_mobile, 2))
    ovl = np.zeros(s.n_mobile)
    iterations = 0
    evaluations = 0
    status_name = "max_iterations"
    while True:
        n = min(settings.check_every, settings.max_iterations - iterations)
        status, done, evals = kernels.minimize_fire(
            s.pos, s.vel, force, ovl, s.com, s.angle, s.com_vel, s.omega, s.grain_start,
            s.body_offset, s.mass, s.inertia, nbr_start, nbr_idx, pos_ref, s.planes, sim.kp, fp,
            s.gravity_angle, sim.mode, sim.run_params.skin, n, fire_state, fire_counts, out,
            s.grain_of, hist, s.plane_xi, s.anchor_xi, pos_prev, ang_prev,
        )
        iterations += int(done)
        evaluations += int(evals)
        if status == kernels.REBUILD:
            if sim.friction and hist is not None:
                _history_off(s, nbr_start, nbr_idx, hist, half)
            sim.rebuild()
            rebuilds += 1
            pos_ref[...] = s.pos
            nbr_start, nbr_idx = sim.neighbor_list()
            if sim.friction:
                hist = _history_on(s, nbr_start, nbr_idx, half)
            continue
        end = _outcome(status, sim, settings, until, iterations, out, "FIRE")
        if end is not None:
            status_name = end
            break
    if sim.friction and hist is not None:
        _history_off(s, nbr_start, nbr_idx, hist, half)
    s.com_vel[:] = 0.0
    s.omega[:] = 0.0
    s.acc[:] = 0.0
    s.alpha[:] = 0.0
    return MinimizeResult(
        converged=status_name == "converged",
        status=status_name,
        iterations=iterations,
        force_evaluations=evaluations,
        residual_force=float(out[0]),
        residual_torque=float(out[1]),
        rebuilds=rebuilds,
        max_overlap=float(out[2]),
    )


def _outcome(status: int, sim: Simulation, settings: MinimizeSettings,
             until: Callable[[Simulation], bool] | None, iterations: int,
             out: NDArray[np.float64], name: str) -> str | None:
    """What a minimiser kernel's status (not REBUILD) means for the driver: the status name to
    end with, or None to go on.

    Raises:
        Unstable: non-finite positions, an overlap beyond the run's bound or an element
            outside the box.
    """
    if status == kernels.NONFINITE:
        raise Unstable("nonfinite", iterations,
                       f"non-finite positions after {iterations} {name} iterations")
    if status == kernels.OVERLAP:
        raise Unstable(
            "overlap", iterations,
            f"overlap {out[2]:.4g} beyond {sim.run_params.overlap_max_fraction:g} r_g = "
            f"{sim.kp.overlap_max:.4g} after {iterations} iterations of the energy "
            "minimisation; k_g is too soft for the load",
        )
    contact = sim.contact
    check_contained(sim.state, iterations, f"gravity g = {contact.gravity:g}, "
                    f"k_g = {contact.k_g:g} (energy minimisation)")
    if status == kernels.CONVERGED:
        return "converged"
    if status == kernels.STUCK:
        return "stuck"
    if until is not None and until(sim):
        return "stopped"
    if iterations >= settings.max_iterations:
        return "max_iterations"
    return None


def _minimize_lbfgs(
    sim: Simulation,
    settings: MinimizeSettings,
    until: Callable[[Simulation], bool] | None,
) -> MinimizeResult:
    """``minimize`` by L-BFGS (kernels section 9; frictionless): the same driver loop, the
    memory kept across rebuilds; ``iterations`` counts accepted steps."""
    s = sim.state
    contact = sim.contact
    lp = settings.lbfgs_params(contact.k_g, contact.radius)
    s.vel[:] = 0.0
    s.com_vel[:] = 0.0
    s.omega[:] = 0.0
    sim.rebuild()
    rebuilds = 1
    pos_ref = s.pos.copy()
    nbr_start, nbr_idx = sim.neighbor_list()
    m = int(settings.memory)
    s_mem = np.zeros((m, s.n_grain, 3))
    y_mem = np.zeros((m, s.n_grain, 3))
    rho = np.zeros(m)
    lb_state = np.zeros(1)
    lb_counts = np.zeros(2, dtype=np.int64)
    out = np.zeros(3)
    iterations = 0
    evaluations = 0
    status_name = "max_iterations"
    while True:
        n = min(settings.check_every, settings.max_iterations - iterations)
        status, done, evals = kernels.minimize_lbfgs(
            s.pos, s.com, s.angle, s.grain_start, s.body_offset, s.mass, s.inertia, nbr_start,
            nbr_idx, pos_ref, s.planes, sim.kp, lp, s.gravity_angle, sim.mode,
            sim.run_params.skin, n, s_mem, y_mem, rho, lb_state, lb_counts, out,
        )
        iterations += int(done)
        evaluations += int(evals)
        if status == kernels.REBUILD:
            sim.rebuild()
            rebuilds += 1
            pos_ref[...] = s.pos
            nbr_start, nbr_idx = sim.neighbor_list()
            continue
        end = _outcome(status, sim, settings, until, iterations, out, "L-BFGS")
        if end is not None:
            status_name = end
            break
    s.acc[:] = 0.0
    s.alpha[:] = 0.0
    return MinimizeResult(
        converged=status_name == "converged",
        status=status_name,
        iterations=iterations,
        force_evaluations=evaluations,
        residual_force=float(out[0]),
        residual_torque=float(out[1]),
        rebuilds=rebuilds,
        max_overlap=float(out[2]),
    )


def _history_on(s: State, nbr_start: NDArray[np.int64], nbr_idx: NDArray[np.int64],
                half: bool) -> NDArray[np.float64]:
    """The State's contact history aligned with a list (kernels.history_to_list)."""
    hist = np.zeros(nbr_idx.shape[0])
    kernels.history_to_list(s.contacts, s.contact_xi, nbr_start, nbr_idx, half, hist)
    return hist


def _history_off(s: State, nbr_start: NDArray[np.int64], nbr_idx: NDArray[np.int64],
                 hist: NDArray[np.float64], half: bool) -> None:
    """A list-aligned contact history back into the State."""
    s.contacts, s.contact_xi = kernels.history_from_list(nbr_start, nbr_idx, hist, s.n_mobile,
                                                         half)
