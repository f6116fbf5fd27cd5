"""Warm the Numba disk cache: compile (or load) every kernel entry point on a tiny scene.

Call it once in a parent process before starting parallel workers (style §3.8: many processes
writing the same cache entries at once is a known crash); workers then only read the cache.
"""

from __future__ import annotations

import time

import numpy as np

from .minimization import MinimizeSettings, minimize
from .params import ContactParams, RunParams
from .shapes import linear_nmer
from .simulation import Simulation
from .state import State, build_state


def _tiny_state() -> State:
    """A dimer and a monomer touching a floor element and a flat wall."""
    shapes = [linear_nmer(2, 0.8), linear_nmer(1, 0.8)]
    coms = np.array([[0.0, 0.75], [1.19, 0.75]])
    walls = np.array([[0.0, 0.0], [0.8, 0.0]])
    return build_state(shapes, coms, np.zeros(2), walls, np.zeros(2, np.int64), 1.0, 0.4,
                       planes=np.array([[1.0, 0.0, -2.0]]))


def warm_up() -> dict[str, float]:
    """Compile or load every entry point; return seconds spent per (integrator or dynamics,
    mode)."""
    out: dict[str, float] = {}
    contact = ContactParams()
    for integrator in ("euler", "verlet"):
        for label, run in (
            ("half", RunParams(integrator=integrator, newton3=True)),
            ("full", RunParams(integrator=integrator, newton3=False)),
            ("parallel", RunParams(integrator=integrator, parallel=True)),
        ):
            t0 = time.perf_counter()
            sim = Simulation(_tiny_state(), contact, run)
            sim.gravity_rate = 1e-4
            sim.run(3)
            sim.energies()
            sim.grain_loads()
            out[f"{integrator}/{label}"] = time.perf_counter() - t0
    for label, newton3 in (("half", True), ("full", False)):
        t0 = time.perf_counter()
        sim = Simulation(_tiny_state(), contact, RunParams(dynamics="overdamped", newton3=newton3))
        sim.run(3)
        out[f"overdamped/{label}"] = time.perf_counter() - t0
    # the FIRE minimiser (tilt mode 'aqs', lattice preparation): half list and full list
    for label, newton3 in (("half", True), ("full", False)):
        t0 = time.perf_counter()
        sim = Simulation(_tiny_state(), contact, RunParams(newton3=newton3))
        minimize(sim, MinimizeSettings(max_iterations=3))
        out[f"minimize/{label}"] = time.perf_counter() - t0
    # L-BFGS (MinimizeSettings.method = 'lbfgs') and sleeping grains (RunParams.sleep)
    t0 = time.perf_counter()
    minimize(Simulation(_tiny_state(), contact, RunParams()),
             MinimizeSettings(method="lbfgs", max_iterations=3))
    out["minimize/lbfgs"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    Simulation(_tiny_state(), contact, RunParams(sleep=True)).run(3)
    out["euler/sleep"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    Simulation(_tiny_state(), contact, RunParams(), spatial_sort=True).run(3)
    out["euler/half/sorted"] = time.perf_counter() - t0
    return out
