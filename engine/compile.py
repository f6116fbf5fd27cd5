"""Warm the Numba disk cache: compile (or load) the kernel entry points a run uses.

Call it once in a parent process before starting parallel workers (style §3.8: many processes
writing the same cache entries at once is a known crash); workers then only read the cache.
What a run uses is a ``KernelUse`` (``run_use``, ``minimize_use`` and the ``*_use`` functions of
the preparation and the protocols); compiling what no case reaches cost a cold start twice as
much as the kernels it used (Table I: benchmarks/study.md, issue 21's last section).
"""

from __future__ import annotations

import time
import typing
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Literal

import numpy as np

from .minimization import MinimizeSettings, minimize
from .params import ContactParams, RunParams
from .shapes import linear_nmer
from .simulation import SORT_MIN_ELEMENTS, Simulation
from .state import State, build_state

Integrator = Literal["euler", "verlet"]
ListMode = Literal["half", "full", "parallel"]
Minimizer = Literal["fire", "lbfgs"]
INTEGRATORS: tuple[Integrator, ...] = typing.get_args(Integrator)
LIST_MODES: tuple[ListMode, ...] = typing.get_args(ListMode)
MINIMIZERS: tuple[Minimizer, ...] = typing.get_args(Minimizer)


@dataclass(frozen=True)
class KernelUse:
    """The families of kernel entry points a run reaches (what ``warm_up`` compiles).

    Attributes:
        integrators: inertial integrators stepped ('euler', 'verlet').
        modes: neighbour-list modes ('half': serial Newton 3, 'full': serial full list,
            'parallel': prange full list).
        overdamped: the overdamped dynamics (kernels section 6).
        minimizers: energy minimisers ('fire', 'lbfgs').
        frictionless: a frictionless contact law (the kernels without history springs).
        friction: static friction's history springs (ContactParams.friction).
        sleep: sleeping grains (RunParams.sleep).
        spatial_sort: the spatially sorted copy (Simulation.spatial_sort).
    """

    integrators: frozenset[Integrator] = frozenset()
    modes: frozenset[ListMode] = frozenset()
    overdamped: bool = False
    minimizers: frozenset[Minimizer] = frozenset()
    frictionless: bool = False
    friction: bool = False
    sleep: bool = False
    spatial_sort: bool = False

    def __or__(self, other: KernelUse) -> KernelUse:
        return KernelUse(self.integrators | other.integrators, self.modes | other.modes,
                         self.overdamped or other.overdamped,
                         self.minimizers | other.minimizers,
                         self.frictionless or other.frictionless, self.friction or other.friction,
                         self.sleep or other.sleep, self.spatial_sort or other.spatial_sort)


# every entry point (the warm-up before KernelUse existed; ``warm_up()`` without an argument)
EVERYTHING = KernelUse(frozenset(INTEGRATORS), frozenset(LIST_MODES), True,
                       frozenset(MINIMIZERS), True, True, True, True)


def _mode(run: RunParams) -> ListMode:
    """The list mode of ``Simulation`` for these RunParams."""
    return "parallel" if run.parallel else ("half" if run.newton3 else "full")


def run_use(contact: ContactParams, run: RunParams, n_mobile: int | None = None) -> KernelUse:
    """What a ``Simulation(state, contact, run)`` stepping with ``run`` reaches.

    Args:
        contact, run: its force law and integration.
        n_mobile: its mobile elements (spatial sorting from ``SORT_MIN_ELEMENTS``); None:
            unknown, counted as sorted.
    """
    od = run.dynamics == "overdamped"
    return KernelUse(frozenset() if od else frozenset({run.integrator}),
                     frozenset({_mode(run)}), od, frozenset(), not contact.friction,
                     contact.friction, run.sleep and not od,
                     n_mobile is None or n_mobile >= SORT_MIN_ELEMENTS)


def minimize_use(contact: ContactParams, run: RunParams, settings: MinimizeSettings,
                 n_mobile: int | None = None) -> KernelUse:
    """What ``minimize(Simulation(state, contact, run), settings)`` reaches: the Simulation's
    list (its construction steps nothing) and the minimiser."""
    return KernelUse(modes=frozenset({_mode(run)}), minimizers=frozenset({settings.method}),
                     frictionless=not contact.friction, friction=contact.friction,
                     spatial_sort=n_mobile is None or n_mobile >= SORT_MIN_ELEMENTS)


def _tiny_state() -> State:
    """A dimer and a monomer touching a floor element and a flat wall."""
    shapes = [linear_nmer(2, 0.8), linear_nmer(1, 0.8)]
    coms = np.array([[0.0, 0.75], [1.19, 0.75]])
    walls = np.array([[0.0, 0.0], [0.8, 0.0]])
    return build_state(shapes, coms, np.zeros(2), walls, np.zeros(2, np.int64), 1.0, 0.4,
                       planes=np.array([[1.0, 0.0, -2.0]]))


def _warm_law(contact: ContactParams, use: KernelUse, modes: frozenset[ListMode],
              integrators: frozenset[Integrator], out: dict[str, float]) -> None:
    """warm_up's part for one contact law (frictionless, or with static friction)."""
    friction = contact.friction
    tag = "/friction" if friction else ""
    for label in LIST_MODES:
        if label not in modes:
            continue
        half, parallel = label == "half", label == "parallel"
        t0 = time.perf_counter()
        sim = Simulation(_tiny_state(), contact, RunParams(newton3=half, parallel=parallel))
        sim.energies()
        sim.grain_loads()
        out[f"list/{label}{tag}"] = time.perf_counter() - t0
        for integrator in INTEGRATORS:
            if integrator not in integrators:
                continue
            t0 = time.perf_counter()
            sim = Simulation(_tiny_state(), contact, RunParams(
                integrator=integrator, newton3=half, parallel=parallel))
            sim.gravity_rate = 1e-4
            sim.run(3)
            out[f"{integrator}/{label}{tag}"] = time.perf_counter() - t0
        if use.overdamped and not parallel and not friction:
            t0 = time.perf_counter()
            Simulation(_tiny_state(), contact, RunParams(dynamics="overdamped",
                                                         newton3=half)).run(3)
            out[f"overdamped/{label}"] = time.perf_counter() - t0
        # the minimisers run serially in every mode (half list, else the full list)
        if "fire" in use.minimizers and not parallel:
            t0 = time.perf_counter()
            minimize(Simulation(_tiny_state(), contact, RunParams(newton3=half)),
                     MinimizeSettings(max_iterations=3))
            out[f"minimize/{label}{tag}"] = time.perf_counter() - t0
    if "lbfgs" in use.minimizers and not friction:  # L-BFGS is frictionless only
        t0 = time.perf_counter()
        minimize(Simulation(_tiny_state(), contact, RunParams()),
                 MinimizeSettings(method="lbfgs", max_iterations=3))
        out["minimize/lbfgs"] = time.perf_counter() - t0
    if use.sleep:
        t0 = time.perf_counter()
        Simulation(_tiny_state(), contact, RunParams(sleep=True)).run(3)
        out[f"euler/sleep{tag}"] = time.perf_counter() - t0


def warm_up(use: KernelUse | Iterable[KernelUse] | None = None) -> dict[str, float]:
    """Compile or load the entry points ``use`` names (None: every one); return seconds spent
    per (integrator or dynamics, mode).

    Every Simulation builds a list and may check its energy and loads: those entry points are
    warmed for every list mode used. The frictional kernels are warmed with a law of mu > 0.
    """
    if use is None:
        use = EVERYTHING
    elif not isinstance(use, KernelUse):
        total = KernelUse()
        for u in use:
            total = total | u
        use = total
    out: dict[str, float] = {}
    modes = use.modes or frozenset({"half"})
    if use.frictionless or not use.friction:
        _warm_law(ContactParams(), use, modes, use.integrators, out)
    if use.friction:
        # the frictional kernels integrate by Euler only, one kernel for every list mode
        # (params.check_dynamics)
        _warm_law(ContactParams(mu=0.5), use, frozenset({"half"}),
                  frozenset({"euler"}) if use.integrators else frozenset(), out)
    if use.spatial_sort:
        t0 = time.perf_counter()
        Simulation(_tiny_state(), ContactParams(), RunParams(), spatial_sort=True).run(3)
        out["euler/half/sorted"] = time.perf_counter() - t0
    return out
