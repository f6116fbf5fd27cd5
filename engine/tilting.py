"""Tilt protocol: rotate gravity until the first avalanche; its angle is Theta_s (SPEC §3).

Gravity is g (sin theta, -cos theta): a positive tilt pulls the pile toward +x (the right wall).

Three ways to tilt:
  - 'ramp': theta grows continuously at ``rate`` [degree/time] from 0;
  - 'steps': theta grows by ``step`` [degree]; after each increment the pile relaxes until it is
    at rest (the preparation's rest criterion) or ``relax_max`` time has passed;
  - 'aqs' (athermal quasi-static): the pile is first taken to its energy minimum at theta = 0
    (engine.minimization, FIRE); then theta grows in increments from the last stable minimum,
    each followed by a minimisation from that minimum. The detector compares the minimum with
    the configuration at the start of the increment (as in 'steps'). Increments start at
    ``coarse_step`` [degree]. A failing increment longer than ``bisection_tolerance`` is not
    taken as the pile's failure: the stable minimum is restored (a copy of the arrays, not a
    re-run) and the increment halved; after GROW_AFTER held increments in a row a halved
    increment doubles again (up to coarse_step). Theta_s = theta_fail is the first angle whose
    minimisation from the stable minimum at theta_stable >= theta_fail - bisection_tolerance
    fails: both ends of the bracket lie on one path. (Plain bisection of the first failing
    coarse increment would not ensure that: a dropped monomer pile failed 2° increments from
    10° at 12°, bisected to [11.94, 12.0], yet the minimum at 11.94 held at 12.0 and, in
    0.1° increments, up to 14.0 — where damped dynamics from the same minimum fails too.)
    A trial fails when the detector fires or when its minimisation does not converge within
    its cap (only a verified minimum is taken as stable; every such trial is counted in
    ``n_not_converged``). A failing trial's minimisation stops as soon as the detector fires
    (checked every ``minimize.check_every`` iterations, as 'steps' checks during its
    relaxation): its final state is never a stable one, so stopping early cannot change the
    bracket.

Detectors (``engine.detection``): 'surface' (the default: surface grains covering L* r_g of the
free surface moved by more than d*_s r_g) and 'fraction' (f* of all elements moved by more than
d* r_g). Both are checked on every check of the same tilt against the same reference (the start
of the increment or step; the ramp: the configuration ``window`` earlier); ``detector.kind``
decides theta_s; with ``detector.record_all`` the tilt goes on until the other has fired too,
so ``theta_surface`` and ``theta_fraction`` come from one tilt path. After a detector fires
and another is still pending, the tilt goes on from where the failing increment ends ('aqs':
the next minimum; 'steps': the relaxation runs on to rest or relax_max), as a solo run of the
pending detector would, for which that increment held.
A step relaxes until the pile is macroscopically at rest: fewer than the 'fraction' detector's
element count faster than rest_vmax and the mean kinetic energy below rest_ke, held for
``hold``, or until relax_max. With ``moving_at_cap`` set, a step in which at least that many
elements still move faster than rest_vmax when relax_max runs out also counts as failed
('moving_at_cap') for every pending detector; by default it does not (slow creep is not an
avalanche), but the angle where it first happens is recorded. The detectors are checked every
``check_every`` time units. Besides theta_s the result records the onset angle of the last
uninterrupted stretch in which the fastest element exceeded ``speed`` (a kinetic-energy signal
that tells how early the motion that became the avalanche began).
"""

from __future__ import annotations

import dataclasses
import math
import time as _time
import typing
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from . import flow
from .compile import KernelUse, minimize_use, run_use
from .detection import Detectors, DetectorSettings, check_watched
from .errors import ParameterError
from .minimization import MinimizeResult, MinimizeSettings, check_method, minimize
from .params import ContactParams, RunParams, check_choices, check_positive, param
from .params import field_meta as _meta
from .preparation import Packing, PrepareSettings
from .scene import Box
from .shapes import Shape
from .simulation import Simulation
from .state import State
from .surface import delaunay_neighbors

TiltMode = Literal["ramp", "steps", "aqs"]
TILT_MODES: tuple[str, ...] = typing.get_args(TiltMode)


@dataclass(frozen=True)
class TiltSettings:
    """Tilt protocol parameters.

    Attributes:
        mode: 'ramp', 'steps' or 'aqs' (module docstring).
        rate: ramp rate [degree/time].
        step: increment of the quasi-static steps [degree].
        relax_max: longest relaxation after one step [time].
        max_angle: give up (no avalanche) beyond this angle [degree].
        detector: the avalanche detector.
        rest: the rest criterion of the step relaxation (rest_vmax, rest_ke, hold, check_every
            of a PrepareSettings).
        coarse_step: 'aqs': increment from the last stable minimum until the first failure
            [degree].
        bisection_tolerance: 'aqs': width of the final bracket [theta_stable, theta_fail]
            [degree] (0.1: a fifth of the 0.5° steps of the reference protocol).
        minimize: 'aqs': the energy minimiser of each increment.
    """

    # 'aqs' by default: 20x cheaper than 'steps', and its bracket is confirmed by damped
    # dynamics where the two disagree (benchmarks/theta.md); 'steps' stays the reference
    mode: TiltMode = param("aqs", "1", "tilt mode")
    rate: float = param(1e-3, "degree/time", "ramp rate")
    step: float = param(0.5, "degree", "tilt step")
    relax_max: float = param(500.0, "time", "longest relaxation after one step")
    max_angle: float = param(60.0, "degree", "largest tilt angle")
    detector: DetectorSettings = field(default_factory=DetectorSettings)
    rest: PrepareSettings = field(default_factory=PrepareSettings)
    coarse_step: float = param(2.0, "degree", "aqs: increment until the first failure")
    bisection_tolerance: float = param(0.1, "degree", "aqs: width of the final bracket")
    minimize: MinimizeSettings = field(default_factory=MinimizeSettings)

    def __post_init__(self) -> None:
        check_choices(self)
        check_positive(self, "rate", "step", "relax_max", "coarse_step", "bisection_tolerance")
        if not 0 < self.max_angle <= 90:
            raise ParameterError("TiltSettings", "max_angle", self.max_angle, "(0, 90]")
        if self.coarse_step < self.bisection_tolerance:
            raise ParameterError("TiltSettings", "coarse_step", self.coarse_step,
                                 f">= bisection_tolerance = {self.bisection_tolerance!r}")



AQS_FRICTION = ("'steps' or 'ramp' with plate_friction = 'coulomb': the regularised Coulomb "
                "plate force has no static regime the minimiser could hold (plate_friction = "
                "'stick' is static plate friction that 'aqs' honours)")


TILT_SLEEP = ("false with the tilt's dynamic modes ('steps', 'ramp'): a sleeping pile sees a "
              "turning gravity only once its load changed by wake_force weights")


def check_quasi_static(settings: TiltSettings, contact: ContactParams,
                       run: RunParams | None = None) -> None:
    """Refuse an 'aqs' tilt of a model whose statics the minimiser does not represent, an
    'lbfgs' minimiser with static friction (``minimization.check_method``), and sleeping grains
    in a dynamic tilt (``run``, when given).

    Viscous plate drag and the contact damping vanish at rest, so the minima of the elastic and
    gravitational energy are the model's static equilibria; static friction (mu > 0, 'stick'
    plates) is a set of capped springs whose slips the minimisation follows (kernels section
    8), so its equilibria are found too. The regularised Coulomb plate force ('coulomb') does
    not vanish for a grain pushed at rest and has no spring the minimiser could hold, so with
    it the minimiser would miss every pile the plates hold (readings at 705 elements gave
    exactly the viscous angles): refused.

    Raises:
        ParameterError: naming TiltSettings.mode, MinimizeSettings.method or RunParams.sleep.
    """
    if settings.mode == "aqs" and contact.plate_friction == "coulomb":
        raise ParameterError("TiltSettings", "mode", settings.mode, AQS_FRICTION)
    if settings.mode == "aqs":
        check_method(settings.minimize, contact)
    if run is not None and run.sleep and settings.mode != "aqs":
        raise ParameterError("RunParams", "sleep", run.sleep, TILT_SLEEP)


def check_tilt(settings: TiltSettings, contact: ContactParams, packing_box: Box,
               shape: Shape) -> None:
    """Refuse a tilt whose physics cannot work, before any work (issue 24): no gravity (the
    tilt turns gravity; without it no pile ever fails), or a surface detector that watches no
    grain (``detection.check_watched``).

    Raises:
        ParameterError: naming ContactParams.gravity or DetectorSettings.wall_margin.
    """
    if not contact.gravity > 0.0:
        raise ParameterError("ContactParams", "gravity", contact.gravity,
                             "> 0 for a tilt (the tilt turns gravity; without it no pile fails)")
    check_watched(settings.detector, packing_box, shape, contact.radius)


@dataclass(frozen=True, eq=False)
class TiltResult:
    """What the tilt protocol found (archived per case).

    theta_s is the answer of the detector ``detector.kind`` names; theta_surface and
    theta_fraction are each detector's first firing on the same tilt (nan: not by max_angle,
    or not looked for without ``record_all``). theta_stable, theta_onset, reason, n_moved,
    fraction_moved, where_x, where_y and surface_length_moved describe theta_s's event.
    Besides theta_s it keeps a history, one row per quasi-static step,
    per ramp check or per 'aqs' minimisation (in the order tried: the coarse increments, then the
    bisection trials), from which other definitions of Theta_s can be read off the same run
    (they are valid up to the angle where the run stopped).

    In 'aqs' mode: theta_s = theta_fail, the upper end of the final bracket, and theta_stable its
    lower end; theta_onset = theta_s (no velocities); theta_cumulative and theta_small are the
    smallest angles tried that met their criterion; theta_moving is the smallest angle whose
    minimisation did not converge (the counterpart of a relaxation that ran out), and
    history_moving and history_ke are 0 (minima are at rest); tilt_time is 0 (no simulated time),
    tilt_steps = force_evaluations counts the force evaluations of every minimisation and
    tilt_element_steps those times the mobile elements (the cost measure shared with 'steps',
    where each step is one force evaluation); n_moved, fraction_moved, where_x and where_y
    describe the last failing trial.
    """

    theta_s: float = field(metadata=_meta("degree", "maximum angle of stability (first avalanche)"))
    found: int = field(metadata=_meta("1", "1 if an avalanche was detected before max_angle"))
    theta_onset: float = field(
        metadata=_meta("degree", "onset angle: start of the last uninterrupted stretch with the "
                                 "fastest element above the speed threshold")
    )
    theta_stable: float = field(metadata=_meta("degree", "last angle at which the pile held"))
    theta_fail: float = field(
        metadata=_meta("degree", "angle of the failing increment (aqs: upper end of the bracket)")
    )
    theta_surface: float = field(
        metadata=_meta("degree", "first angle the surface detector fired")
    )
    theta_fraction: float = field(
        metadata=_meta("degree", "first angle the fraction detector fired")
    )
    theta_cumulative: float = field(
        metadata=_meta("degree", "first angle with the threshold displacement from the start")
    )
    theta_small: float = field(
        metadata=_meta("degree", "first angle with the fraction displaced by a quarter threshold")
    )
    theta_moving: float = field(
        metadata=_meta("degree", "first angle with the element count still moving (rest_vmax)")
    )
    n_moved: int = field(
        metadata=_meta("1", "elements displaced beyond the fraction detector's threshold")
    )
    fraction_moved: float = field(metadata=_meta("1", "fraction of elements displaced"))
    where_x: float = field(metadata=_meta("length", "mean x of the displaced elements"))
    where_y: float = field(metadata=_meta("length", "mean y of the displaced elements"))
    surface_length_moved: float = field(
        metadata=_meta("1", "surface length covered by the moved surface grains, in r_g")
    )
    surface_length_total: float = field(
        metadata=_meta("1", "surface length of the surface detector's grains, in r_g")
    )
    n_surface_grains: int = field(
        metadata=_meta("1", "grains the surface detector watches")
    )
    reason: str = field(
        metadata=_meta("", "what fired: displacement, moving_at_cap, not_converged; or why "
                           "nothing did: max_angle, no_surface_grains")
    )
    history_theta: NDArray[np.float64] = field(metadata=_meta("degree", "tilt angle of each row",
                                                              ("history",)))
    history_fraction: NDArray[np.float64] = field(
        metadata=_meta("1", "fraction displaced beyond the threshold from the reference",
                       ("history",))
    )
    history_fraction_small: NDArray[np.float64] = field(
        metadata=_meta("1", "fraction displaced beyond a quarter of the threshold", ("history",))
    )
    history_surface_length: NDArray[np.float64] = field(
        metadata=_meta("1", "surface length moved beyond the surface threshold, in r_g",
                       ("history",))
    )
    history_moving: NDArray[np.float64] = field(
        metadata=_meta("1", "fraction of elements faster than rest_vmax", ("history",))
    )
    history_ke: NDArray[np.float64] = field(
        metadata=_meta("mass length^2/time^2", "kinetic energy per element", ("history",))
    )
    history_evaluations: NDArray[np.float64] = field(
        metadata=_meta("1", "force evaluations of the row (steps: time steps)", ("history",))
    )
    history_residual: NDArray[np.float64] = field(
        metadata=_meta("1", "aqs: final max grain force / weight (torque / weight r_g)",
                       ("history",))
    )
    force_evaluations: int = field(
        metadata=_meta("1", "force evaluations of the tilt (steps, ramp: time steps)")
    )
    n_minimizations: int = field(metadata=_meta("1", "aqs: energy minimisations"))
    minimizer_iterations: int = field(metadata=_meta("1", "aqs: FIRE iterations in all"))
    n_not_converged: int = field(
        metadata=_meta("1", "aqs: minimisations not converged; steps: relaxations that ran out")
    )
    tilt_time: float = field(metadata=_meta("time", "simulated time of the tilt"))
    tilt_steps: int = field(metadata=_meta("1", "steps of the tilt"))
    tilt_element_steps: float = field(metadata=_meta("1", "element-steps of the tilt"))
    tilt_wall_time: float = field(metadata=_meta("s", "wall-clock time of the tilt"))


def _lowest(current: float, theta: float) -> float:
    """The smaller angle of the two, nan counting as none (monotone tilts: the first one)."""
    return theta if math.isnan(current) or theta < current else current


class _History:
    """Rows of the tilt history and the (smallest) angles at which secondary criteria held."""

    n_columns = 8

    def __init__(self, need: int, n_mobile: int) -> None:
        self.rows: list[tuple[float, ...]] = []
        self.need_fraction = need / max(1, n_mobile)
        self.cumulative = math.nan
        self.small = math.nan
        self.moving = math.nan
        self.evaluations = 0  # force evaluations counted so far (rows report the difference)

    def add(self, theta: float, det: Detectors, sim: Simulation, rest_vmax: float,
            moving_counts: bool = True) -> None:
        moving = sim.count_faster(rest_vmax) / max(1, det.fraction.n_mobile)
        steps = sim.counters.steps
        self._row(theta, det, sim, moving, sim.kinetic_per_element(), steps - self.evaluations,
                  math.nan, moving_counts and moving >= self.need_fraction)
        self.evaluations = steps

    def add_minimum(self, theta: float, det: Detectors, sim: Simulation,
                    res: MinimizeResult) -> None:
        """A row for an 'aqs' minimisation (no velocities: moving and ke are 0)."""
        self._row(theta, det, sim, 0.0, 0.0, res.force_evaluations, res.residual,
                  not res.converged and res.status != "stopped")

    def _row(self, theta: float, det: Detectors, sim: Simulation, moving: float,
             ke: float, evaluations: float, residual: float, moving_held: bool) -> None:
        big, small = det.fraction.fractions()
        self.rows.append((theta, big, small, det.surface.covered, moving, ke, float(evaluations),
                          residual))
        if small >= self.need_fraction:
            self.small = _lowest(self.small, theta)
        if moving_held:
            self.moving = _lowest(self.moving, theta)
        if det.fraction.cumulative(sim.state.pos):
            self.cumulative = _lowest(self.cumulative, theta)

    def arrays(self) -> list[NDArray[np.float64]]:
        a = np.array(self.rows, dtype=np.float64).reshape(-1, self.n_columns)
        return [a[:, k].copy() for k in range(self.n_columns)]


@dataclass
class _Work:
    """What the tilt adds to the result besides the detectors' angles: the minimiser's work
    ('aqs') and the event of theta_s (the decisive detector's firing)."""

    minimizations: int = 0
    iterations: int = 0
    evaluations: int = 0
    not_converged: int = 0
    before: State | None = None  # the pile at the decisive detector's theta_stable
    after: State | None = None  # the pile at the end of the check or trial that fired it
    stable: float = 0.0  # theta_stable [degree]
    onset: float = math.nan  # ramp: onset of the decisive event [degree]
    n_moved: int = 0
    where_x: float = math.nan
    where_y: float = math.nan
    surface_moved: float = 0.0  # [r_g]

    def fired(self, det: Detectors, kinds: tuple[str, ...], theta: float, reason: str,
              state: State) -> None:
        """Record that ``kinds`` fired at ``theta``; the event of theta_s if the decisive
        detector is among them (the detectors' marks are those of this check)."""
        if det.decisive in kinds and math.isnan(det.theta[det.decisive]):
            moved = det.fraction.moved
            pos = state.pos[: state.n_mobile]
            self.after = state.copy()
            self.n_moved = int(moved.sum())
            self.where_x = float(pos[moved, 0].mean()) if self.n_moved else math.nan
            self.where_y = float(pos[moved, 1].mean()) if self.n_moved else math.nan
            self.surface_moved = det.surface.covered
        det.record(kinds, theta, reason)

    def held(self, det: Detectors, theta: float, state: State) -> None:
        """The pile held at ``theta`` for the decisive detector (still pending)."""
        if math.isnan(det.theta[det.decisive]):
            self.stable = theta
            self.before = state.copy()


@dataclass(frozen=True)
class TiltStates:
    """The pile on both sides of Theta_s (what ``tilt_run`` returns beside the result).

    Attributes:
        before: the pile at ``theta_stable``: 'steps', the state the last held step ended in
            (the start of the failing step); 'aqs', the stable minimum the failing trial started
            from; 'ramp', the state at the check before the detection.
        after: the pile at the end of the check, step or trial in which the deciding detector
            fired ('aqs': where the failing minimisation stopped — at the next minimum when
            another detector was still pending, else on the way to it), or at max_angle.
    """

    before: State
    after: State


def tilt_use(contact: ContactParams, run: RunParams, settings: TiltSettings,
             n_mobile: int | None = None) -> KernelUse:
    """The kernels a tilt of a pile of ``n_mobile`` elements reaches (``warm_up``): the
    minimiser ('aqs') or the model's dynamics."""
    if settings.mode == "aqs":
        return minimize_use(contact, run, settings.minimize, n_mobile)
    return run_use(contact, run, n_mobile)


def tilt(
    packing: Packing,
    contact: ContactParams | None = None,
    run: RunParams | None = None,
    settings: TiltSettings | None = None,
) -> TiltResult:
    """Tilt a prepared pile until its first avalanche (the packing's state is not changed).

    Returns:
        TiltResult with theta_s in degrees (nan when nothing was found below max_angle).
    """
    return tilt_run(packing, contact, run, settings)[0]


def tilt_run(
    packing: Packing,
    contact: ContactParams | None = None,
    run: RunParams | None = None,
    settings: TiltSettings | None = None,
) -> tuple[TiltResult, TiltStates]:
    """``tilt``, and the pile just before and after Theta_s (``TiltStates``)."""
    contact = contact or ContactParams()
    run = run or RunParams()
    settings = settings or TiltSettings()
    check_quasi_static(settings, contact, run)
    check_tilt(settings, contact, packing.box, packing.shape)
    state = packing.state.copy()
    state.gravity_angle = 0.0
    sim = Simulation(state, contact, run)
    t0 = _time.perf_counter()
    time0 = state.time
    work = _Work()
    if settings.mode == "aqs":
        # the surface is read off the minimum at theta = 0, where the tilt starts
        _aqs_start(sim, settings, work)
        det = Detectors(settings.detector, contact.radius, state)
        hist = _History(det.fraction.need, state.n_mobile)
        _aqs(sim, det, hist, settings, work)
    else:
        det = Detectors(settings.detector, contact.radius, state)
        hist = _History(det.fraction.need, state.n_mobile)
        (_ramp if settings.mode == "ramp" else _steps)(sim, det, hist, settings, work)
    state = sim.state  # 'aqs' restores copies into it; the object stays the same
    theta_s = det.theta[det.decisive]
    found = not math.isnan(theta_s)
    if not found:
        work.stable = math.degrees(state.gravity_angle) if settings.mode == "ramp" else (
            work.stable)
    h_theta, h_big, h_small, h_surf, h_moving, h_ke, h_evals, h_residual = hist.arrays()
    steps = work.evaluations if settings.mode == "aqs" else int(sim.counters.steps)
    n_moved = work.n_moved if found else 0
    states = TiltStates(before=work.before if work.before is not None else state.copy(),
                        after=work.after if work.after is not None else state.copy())
    onset = theta_s
    if settings.mode == "ramp" and found and not math.isnan(work.onset):
        onset = work.onset
    return TiltResult(
        theta_s=theta_s,
        found=int(found),
        theta_onset=onset,
        theta_stable=work.stable,
        theta_fail=theta_s,
        theta_surface=det.theta["surface"],
        theta_fraction=det.theta["fraction"],
        theta_cumulative=hist.cumulative,
        theta_small=hist.small,
        theta_moving=hist.moving,
        n_moved=n_moved,
        fraction_moved=n_moved / max(1, state.n_mobile),
        where_x=work.where_x if found else math.nan,
        where_y=work.where_y if found else math.nan,
        surface_length_moved=work.surface_moved if found else 0.0,
        surface_length_total=det.surface.total,
        n_surface_grains=int(det.surface.grains.shape[0]),
        reason=det.reason[det.decisive],
        history_theta=h_theta,
        history_fraction=h_big,
        history_fraction_small=h_small,
        history_surface_length=h_surf,
        history_moving=h_moving,
        history_ke=h_ke,
        history_evaluations=h_evals,
        history_residual=h_residual,
        force_evaluations=steps,
        n_minimizations=work.minimizations,
        minimizer_iterations=work.iterations,
        n_not_converged=work.not_converged,
        tilt_time=float(state.time - time0),
        tilt_steps=steps,
        tilt_element_steps=float(steps * state.n_mobile),
        tilt_wall_time=float(_time.perf_counter() - t0),
    ), states


def _ramp(sim: Simulation, det: Detectors, hist: _History, settings: TiltSettings,
          work: _Work) -> None:
    s = sim.state
    ds = settings.detector
    rest_vmax = settings.rest.rest_vmax
    every = max(1, round(ds.check_every / sim.run_params.dt))
    sim.gravity_rate = math.radians(settings.rate)
    det.fraction.reset(s.pos)
    onset = math.nan
    theta_max = math.radians(settings.max_angle)
    while s.gravity_angle < theta_max and not det.done():
        theta_before = math.degrees(s.gravity_angle)
        work.held(det, theta_before, s)
        sim.run(every)
        fast = sim.max_speed() > ds.speed
        if fast and math.isnan(onset):
            onset = theta_before
        elif not fast:
            onset = math.nan
        fired = det.check(s.pos, det.fraction.reference())
        det.fraction.push(s.pos)
        theta = math.degrees(s.gravity_angle)
        hist.add(theta, det, sim, rest_vmax)
        if fired:
            if det.decisive in fired and math.isnan(det.theta[det.decisive]):
                work.onset = onset
            work.fired(det, fired, theta, "displacement", s)


def _steps(sim: Simulation, det: Detectors, hist: _History, settings: TiltSettings,
           work: _Work) -> None:
    s = sim.state
    ds = settings.detector
    rest = settings.rest
    every = max(1, round(ds.check_every / sim.run_params.dt))
    need_hold = max(1, math.ceil(rest.hold / ds.check_every))
    n_checks = max(1, math.ceil(settings.relax_max / ds.check_every))
    need = det.fraction.need
    k = 0
    work.held(det, 0.0, s)
    while not det.done():
        k += 1
        theta = k * settings.step
        if theta > settings.max_angle + 1e-9:
            return
        s.gravity_angle = math.radians(theta)
        sim.reset_energy_reference()
        ref = s.pos[: s.n_mobile].copy()
        pending = set(det.pending())
        fired: set[str] = set()
        held = 0
        capped = True
        for _ in range(n_checks):
            sim.run(every)
            fired.update(det.check(s.pos, ref))
            if fired >= pending:
                capped = False
                break
            # macroscopic rest: fewer elements moving than an avalanche needs (a lone creeping
            # surface grain does not keep the pile "moving")
            quiet = sim.count_faster(rest.rest_vmax) < need
            held = held + 1 if quiet and sim.kinetic_per_element() < rest.rest_ke else 0
            if held >= need_hold:
                capped = False
                break
        det.check(s.pos, ref)  # the marks of the step's end, for the history and the event
        hist.add(theta, det, sim, rest.rest_vmax, moving_counts=capped or bool(fired))
        work.not_converged += int(capped and not fired)
        if fired:
            work.fired(det, tuple(sorted(fired)), theta, "displacement", s)
        if capped and ds.moving_at_cap and sim.count_faster(rest.rest_vmax) >= need:
            work.fired(det, det.pending(), theta, "moving_at_cap", s)
        work.held(det, theta, s)


def _restore(state: State, saved: State, sim: Simulation) -> None:
    """Put a saved copy's arrays back into the same State object (the Simulation holds it) and
    rebuild the neighbour list."""
    for k, v in vars(saved).items():
        setattr(state, k, v.copy() if isinstance(v, np.ndarray) else v)
    sim.rebuild()


# 'aqs': consecutive held increments after which a halved increment doubles again (up to
# coarse_step), so that a false alarm of a coarse increment costs a few trials, not the rest of
# the tilt at the finest increment
GROW_AFTER = 2


def _aqs_start(sim: Simulation, settings: TiltSettings, work: _Work) -> None:
    """The start of an 'aqs' tilt: the minimum nearest the prepared pile, at theta = 0."""
    sim.state.gravity_angle = 0.0
    res = minimize(sim, settings.minimize)
    work.minimizations += 1
    work.iterations += res.iterations
    work.evaluations += res.force_evaluations
    work.not_converged += int(not res.converged)


def _aqs(sim: Simulation, det: Detectors, hist: _History, settings: TiltSettings,
         work: _Work) -> None:
    """Athermal quasi-static tilt: increments from the last stable minimum, halved on a
    failure until a failure is seen within ``bisection_tolerance`` (module docstring)."""
    s = sim.state
    ms = settings.minimize
    n = s.n_mobile

    def trial(theta: float) -> tuple[bool, tuple[str, ...], MinimizeResult]:
        s.gravity_angle = math.radians(theta)
        ref = s.pos[:n].copy()
        pending = set(det.pending())
        fired: set[str] = set()

        def until(_sim: Simulation) -> bool:
            # stop once every pending detector has fired at some check: the rest of the
            # minimisation cannot make them un-fire
            fired.update(det.check(s.pos, ref))
            return fired >= pending

        res = minimize(sim, ms, until=until)
        fired.update(det.check(s.pos, ref))  # the final state: the marks of the history row
        work.minimizations += 1
        work.iterations += res.iterations
        work.evaluations += res.force_evaluations
        work.not_converged += int(not res.converged and not fired)
        return not fired and res.converged, tuple(sorted(fired)), res

    det.fraction.reset(s.pos)
    work.held(det, 0.0, s)
    stable = 0.0
    saved = s.copy()
    increment = settings.coarse_step
    held_in_a_row = 0
    tol = settings.bisection_tolerance
    while stable < settings.max_angle - 1e-9 and not det.done():
        theta = min(stable + increment, settings.max_angle)
        held, fired, res = trial(theta)
        hist.add_minimum(theta, det, sim, res)
        if not held and theta - stable > tol + 1e-9:
            # a failure after a longer increment is not yet a failure of the pile: the
            # increment may have jumped over rearrangements that smaller ones pass (or pass
            # below the detector's threshold one at a time). Back to the stable minimum, half
            # the increment.
            _restore(s, saved, sim)
            increment *= 0.5
            held_in_a_row = 0
            continue
        if not held:
            # a failure from the stable minimum at most tol below: the bracket, both ends on
            # one path, for the detectors that fired (all pending ones when the minimiser ran
            # out: only a verified minimum is stable)
            work.fired(det, fired or det.pending(), theta,
                       "displacement" if fired else "not_converged", s)
            if det.done():
                return
            # another detector is pending: go on from where this increment ended, as its solo
            # run would, for which the increment held ('trial' only stops early once every
            # pending detector fired, so this is the next minimum, or the minimiser's cap)
        stable = theta
        saved = s.copy()
        work.held(det, theta, s)
        held_in_a_row += 1
        if held_in_a_row >= GROW_AFTER and increment < settings.coarse_step:
            increment = min(2.0 * increment, settings.coarse_step)
            held_in_a_row = 0


# ------------------------------------------------------------------ how the pile failed
@dataclass(frozen=True, eq=False)
class TiltFailureResult(TiltResult):
    """``TiltResult`` and how the pile failed at Theta_s: the flow measures (``engine.flow``)
    of the failing step as the tilt found it, from ``TiltStates.before`` (the last stable pile)
    to ``TiltStates.after`` (aqs: where the failing minimisation stopped when the detector
    fired: the onset of the failure, not its end). The moving region is the elements
    displaced by more than the fraction detector's d* (``displacement`` r_g); depth is counted
    in layers below the free surface of ``before``, the lattice directions are those of its
    bonds (``flow.bond_orientation``); ``fail_style`` is ``flow.failure_kind``. Measured cost:
    10-30 ms per tilt (one triangulation), against 2-9 s for an aqs tilt of 705 elements."""

    fail_style: str = field(metadata=_meta(
        "", "how the pile failed: none, surface, block or bulk (engine.flow.failure_kind)"))
    fail_moved_fraction: float = field(metadata=_meta(
        "1", "failing step: fraction of elements displaced beyond the fraction threshold"))
    fail_thickness: float = field(metadata=_meta(
        "1", "failing step: layers below the surface holding 95 % of the moved elements"))
    fail_surface_share: float = field(metadata=_meta(
        "1", "failing step: share of the moved elements in the top two layers"))
    fail_alignment: float = field(metadata=_meta(
        "1", "failing step: alignment of the displacements with the lattice directions"))
    fail_coherence: float = field(metadata=_meta(
        "1", "failing step: |sum of the displacements| / sum of their lengths"))
    fail_correlation: float = field(metadata=_meta(
        "1", "failing step: correlation of bonded moving neighbours' displacements"))
    fail_depth_share: NDArray[np.float64] = field(metadata=_meta(
        "1", "failing step: share of the moved elements per layer below the surface",
        ("depth",)))


def failure_measures(states: TiltStates, radius: float, threshold: float
                     ) -> dict[str, object]:
    """The ``fail_*`` fields of ``TiltFailureResult`` from the states on both sides of Theta_s.

    Args:
        states: the pile before and after the failing step.
        radius: r_g [length].
        threshold: an element moved if displaced by more than this [length].
    """
    before = states.before
    n = before.n_mobile
    u = states.after.pos[:n] - before.pos[:n]
    mag = np.hypot(u[:, 0], u[:, 1])
    moving = mag > threshold
    sums = np.zeros(flow.N_LAYERS)
    align = corr = math.nan
    if moving.any():
        graph = delaunay_neighbors(before.pos, radius)
        depth = flow.surface_depth(before.pos, graph, n, radius, before.planes)
        sums = flow.depth_sums(depth[moving])
        phi0, _order = flow.bond_orientation(before.pos, graph, n)
        align = flow.lattice_alignment(u[moving], phi0)
        dot, norm = flow.displacement_correlation(u, graph, moving)
        corr = dot / norm if norm > 0 else math.nan
    thickness = flow.motion_thickness(sums)
    coh = flow.coherence(u[moving])
    return {
        "fail_style": flow.failure_kind(thickness, coh),
        "fail_moved_fraction": float(moving.mean()) if n else math.nan,
        "fail_thickness": thickness,
        "fail_surface_share": flow.surface_share(sums),
        "fail_alignment": align,
        "fail_coherence": coh,
        "fail_correlation": corr,
        "fail_depth_share": flow.depth_shares(sums),
    }


def tilt_failure(
    packing: Packing,
    contact: ContactParams | None = None,
    run: RunParams | None = None,
    settings: TiltSettings | None = None,
) -> TiltFailureResult:
    """``tilt``, and how the pile failed at Theta_s (``TiltFailureResult``): the tilt
    protocol's run function."""
    contact = contact or ContactParams()
    settings = settings or TiltSettings()
    result, states = tilt_run(packing, contact, run, settings)
    found = result.found == 1
    measures = failure_measures(states, contact.radius,
                                settings.detector.displacement * contact.radius)
    if not found:  # no avalanche by max_angle: the states are the same pile
        measures["fail_style"] = "none"
    values = {f.name: getattr(result, f.name) for f in dataclasses.fields(result)}
    return TiltFailureResult(**values, **measures)  # type: ignore[arg-type]  # fields checked
