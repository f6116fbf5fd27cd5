"""`repose bench stability`: every step and every stiffness ends in a stated outcome (SPEC §5).

Three parts, all on small dense packings prepared by ``engine.prepare(method='lattice')`` at the
SPEC defaults in a lined 8 x 14 box (100 monomers; 50 dimers), plus the pressed patch of
``bench.common.pressed_patch`` (30 monomers at overlap 0.02, the loaded scene that set
engine.stability.VERLET_SAFETY):

1. Sweep. Step dt = multiple x the computed limit of the scheme for multiples 0.25 ... 3, three
   schemes (SCHEMES: the inertial integrators 'euler' and 'verlet', limit
   ``critical_dt(contact, integrator)``, and the overdamped dynamics
   ``RunParams(dynamics='overdamped')``, limit ``overdamped_critical_dt``; all three through
   ``engine.stability.step_limit``), contacts k_g in 1 ... 1e4, gamma and gamma_s in 0 ... 100
   (overdamped contacts included: gamma = 100 at k_g = 1 or 20 has zeta >> 1), plus
   PLATE_CONTACTS (no plate drag, eta = 0; Coulomb plate friction), which the overdamped dynamics
   must refuse with a ValueError (``params.check_dynamics``); their step is then a multiple of
   the overdamped formula evaluated anyway. Each case first runs as a study would
   (``Simulation(check_step=True)``), then, when that was refused, once more with
   ``check_step=False`` to see what the refused step would have done (a ValueError refusal is
   refused again: it does not depend on the step check). Outcomes:
   'refused' (StepTooLarge, or ValueError for parameters the dynamics cannot use, before any
   step; ``reason`` tells which), 'stable' (the fixed number of steps ran and every
   position and velocity is finite), 'unstable_<reason>' (engine.Unstable with its reason and
   diagnosis), and two that must never happen: 'silent_nonfinite' (a recorder saw a non-finite
   value the engine did not stop on) and 'error' (any other exception). The cases go into an
   xarray Dataset (dimension ``case``), written with netCDF4 to a temporary archive and opened
   again, and the non-finite values in it are counted (``nonfinite_values_archived``: 0).
2. Measured limit. Per scheme and loaded scene, the largest multiple of its computed limit at which
   the scene runs N steps (and at least T_REST time units) stably with ``check_step=False``: a
   scan of multiples, then bisection between the last stable and the first unstable scanned
   multiple; the measured limit is then the largest stable trial below the smallest unstable
   trial of all (stability is not monotone in dt near the edge). Reported beside the computed
   limit and the limit before its safety factor (``linear_limit``: for 'verlet' the linear
   lattice limit ``linear_critical_dt``, for 'overdamped' the bound over all packings,
   overdamped_critical_dt / OVERDAMPED_SAFETY; for 'euler' the computed limit itself).
   Between "comes to rest" and "blows up" lies a band of steps at which the scene neither blows
   up nor comes to rest (it chatters at speeds ~1e-3, bounded, so no engine check fires): the
   rest limit (fastest element below AT_REST_SPEED after the N steps) is bisected the same way.
3. Long run. The settled 100-element piles run for 10^7 steps (``--quick``: 10^5) at the
   default step (dt = 0.01), both integrators, with the engine's own checks on: the largest
   displacement of any element from its start, the largest kinetic energy per element and the
   energy change. The overdamped dynamics costs ~40 conjugate-gradient force passes per step, so
   its long runs take OVERDAMPED_LONG_STEPS = 10^5 steps (``--quick``: 10^4).

The energy-growth check of the engine compares the energy between checks; its default interval
(2000 steps) would make the first check of a 2000-step run its reference, so the sweep and the
bisection check every 500 steps (RunParams.energy_check_every; everything else default). The
check runs at steps that are multiples of 500 of the state's step counter and its first
evaluation only sets the reference: a run that does not span two such steps (any run shorter
than 500 steps, some shorter than 1000) is never checked for energy growth, and growth within
the first check interval of a run is not seen (a 5000-step case gets 9 or 10 comparisons, a
1000-step ``--quick`` case 1 or 2). For the overdamped dynamics the checked "mechanical energy"
includes 0.5 m v^2 of the solved velocities, which is not a decreasing quantity there (the
elastic + gravitational energy is): an 'unstable_energy_growth' of an overdamped case is
reported as such, with ``forced_potential_change`` (elastic + gravitational, end minus start)
beside it.

Usage: ``repose bench stability [--json] [--quick] [--out FILE] [--archive FILE]``.
"""

from __future__ import annotations

import argparse
import itertools
import math
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import numpy as np

if TYPE_CHECKING:  # the engine is imported where it is used (start-up time of `repose`)
    import xarray as xr

    from engine.params import Integrator


from .common import (
    emit,
    finite_or,
    jsonable,
    log_stderr,
    pressed_patch,
    provenance,
    scene_packing,
)

MULTIPLES: tuple[float, ...] = (0.25, 0.5, 0.9, 1.0, 1.5, 3.0)
QUICK_MULTIPLES: tuple[float, ...] = (0.5, 1.0, 3.0)
# (k_g, gamma, gamma_s): the full product of the extremes and the default, and k_g decades
_K_G = (1.0, 20.0, 1e4)
_GAMMA = (0.0, 2.4, 100.0)
_GAMMA_S = (0.0, 1.2, 100.0)
CONTACTS: tuple[tuple[float, float, float], ...] = (
    *itertools.product(_K_G, _GAMMA, _GAMMA_S),
    (10.0, 2.4, 1.2), (100.0, 2.4, 1.2), (1000.0, 2.4, 1.2),
)
QUICK_CONTACTS: tuple[tuple[float, float, float], ...] = (
    (20.0, 2.4, 1.2), (1.0, 0.0, 0.0), (1e4, 100.0, 100.0), (20.0, 100.0, 0.0), (1e4, 0.0, 0.0),
)
# plate variants at the default contact: allowed for the inertial schemes, refused (ValueError)
# by the overdamped dynamics
PLATE_CONTACTS: tuple[dict[str, Any], ...] = (
    {"k_g": 20.0, "gamma": 2.4, "gamma_s": 1.2, "eta": 0.0},
    {"k_g": 20.0, "gamma": 2.4, "gamma_s": 1.2, "plate_friction": "coulomb"},
)
SCHEMES: tuple[str, ...] = ("euler", "verlet", "overdamped")
OVERDAMPED_LONG_STEPS = 100_000
OUTCOMES: tuple[str, ...] = (
    "stable", "refused", "unstable_nonfinite", "unstable_overlap", "unstable_energy_growth",
    "unstable_noconverge", "silent_nonfinite", "error", "unstable_escaped", "unstable_too_fast",
)  # appended, not inserted: the codes of committed results keep their meaning
SWEEP_SCENES: tuple[str, ...] = ("mono_lattice", "dimer_lattice")
LIMIT_SCENES: tuple[str, ...] = ("pressed_patch", "mono_lattice", "dimer_lattice",
                                 "pressed_patch_k50")
SCAN: tuple[float, ...] = (0.25, 0.5, 0.75, 0.9, 1.0, 1.1, 1.25, 1.5, 2.0, 2.5, 3.0, 4.0)
# the overdamped limit is a bound over all packings x 0.5: a lattice scene may hold to 2x or more
OVERDAMPED_SCAN: tuple[float, ...] = (*SCAN, 5.0, 6.0, 8.0)
QUICK_SCAN: tuple[float, ...] = (0.5, 1.0, 1.5, 2.0, 3.0)
ENERGY_CHECK_EVERY = 500
AT_REST_SPEED = 1e-8  # [length/time]: "came to rest" in the limit scan
T_REST = 2000.0  # [time]: a limit trial runs at least this long, so that it can come to rest


# ----------------------------------------------------------------------------- scenes
def scene_state(name: str) -> tuple[Any, dict[str, Any]]:
    """(state at rest or pressed, contact overrides) of a named scene (module docstring)."""
    if name == "mono_lattice":
        return scene_packing(1, "lattice", 100).state, {}
    if name == "dimer_lattice":
        return scene_packing(2, "lattice", 100).state, {}
    if name == "pressed_patch":
        return pressed_patch(), {}
    if name == "pressed_patch_k50":
        return pressed_patch(spacing=0.795), {"k_g": 50.0}
    raise ValueError(f"scene = {name!r}; allowed: {SWEEP_SCENES + LIMIT_SCENES}")


def run_params(scheme: str, dt: float, **kw: Any) -> Any:
    """engine.RunParams of a scheme ('euler', 'verlet' or 'overdamped') at step dt."""
    from engine import RunParams

    if scheme == "overdamped":
        return RunParams(dt=dt, dynamics="overdamped", **kw)
    if scheme not in SCHEMES:
        raise ValueError(f"scheme = {scheme!r}; allowed: {SCHEMES}")
    return RunParams(dt=dt, integrator=cast("Integrator", scheme), **kw)


def scheme_limits(contact: Any, scheme: str) -> tuple[float, float, str]:
    """(computed limit, limit before the safety factor, refusal) of a scheme [time].

    The computed limit is ``engine.stability.step_limit``; where the dynamics refuses the
    contact (ValueError, e.g. overdamped with eta = 0 or Coulomb plate friction) the overdamped
    formula is evaluated anyway (NaN if it has no value) and the refusal text is returned.
    """
    from engine.stability import (
        linear_critical_dt,
        overdamped_critical_dt,
        overdamped_linear_bound,
        step_limit,
    )

    refusal = ""
    try:
        limit, _ = step_limit(contact, run_params(scheme, 1.0))
    except ValueError as e:
        refusal = str(e)
        try:
            limit = overdamped_critical_dt(contact)
        except ZeroDivisionError:
            limit = math.nan
    if scheme == "overdamped":
        return limit, overdamped_linear_bound(contact), refusal
    return limit, linear_critical_dt(contact, scheme), refusal


class _SilentNonfinite(Exception):
    """A recorder found a non-finite value that the engine did not stop on."""


class Watch:
    """Recorder: largest element kinetic energy, mean kinetic energy per element and largest
    displacement from the start, every ``every`` steps; raises on a non-finite value."""

    def __init__(self, every: int, start: np.ndarray, mass: float = 1.0) -> None:
        self.every = max(1, int(every))
        self.start = start.copy()
        self.mass = mass
        self.ke_max = 0.0  # largest 0.5 m |v_i|^2 of any element [mass length^2/time^2]
        self.ke_mean_max = 0.0  # largest mean kinetic energy per element
        self.disp_max = 0.0  # [length]
        self.samples: list[tuple[float, float, float, float]] = []  # (time, disp, ke_el, ke)
        self.keep = False

    def record(self, sim: Any) -> None:
        s = sim.state
        pos = s.pos[: s.n_mobile]
        vel = s.vel[: s.n_mobile]
        if not (np.all(np.isfinite(pos)) and np.all(np.isfinite(vel))):
            raise _SilentNonfinite(f"non-finite state at step {s.step} not stopped by the engine")
        v2 = np.sum(vel * vel, axis=1)
        ke_el = 0.5 * self.mass * float(v2.max()) if v2.size else 0.0
        ke = 0.5 * self.mass * float(v2.mean()) if v2.size else 0.0
        d = pos - self.start
        disp = float(np.sqrt(np.max(np.sum(d * d, axis=1)))) if d.size else 0.0
        self.ke_max = max(self.ke_max, ke_el)
        self.ke_mean_max = max(self.ke_mean_max, ke)
        self.disp_max = max(self.disp_max, disp)
        if self.keep:
            self.samples.append((float(s.time), disp, ke_el, ke))


def run_one(state0: Any, contact: Any, scheme: str, dt: float, steps: int,
            check_step: bool) -> dict[str, Any]:
    """Run ``steps`` steps of a copy of state0 with a scheme (SCHEMES) at step dt; return the
    outcome and what was seen.

    Returns:
        dict: outcome (one of OUTCOMES), steps_run, unstable_step (steps into the run at which
        engine.Unstable was raised; -1 if none), reason ('step_too_large' or
        'invalid_parameters' when refused, the Unstable reason when unstable) and
        diagnosis (text, empty when stable), ke_max, ke_mean_max [mass length^2/time^2],
        disp_max [length], max_overlap [length], final_max_speed [length/time],
        potential_change (elastic + gravitational energy at the end minus at the start
        [mass length^2/time^2]; 0 when the end state is not finite).
    """
    from engine import Simulation, StepTooLarge, Unstable

    out: dict[str, Any] = {"outcome": "stable", "steps_run": 0, "unstable_step": -1,
                           "reason": "", "diagnosis": "", "ke_max": 0.0, "ke_mean_max": 0.0,
                           "disp_max": 0.0, "max_overlap": 0.0, "final_max_speed": 0.0,
                           "potential_change": 0.0}
    state = state0.copy()
    step0 = state.step
    try:
        run = run_params(scheme, dt, energy_check_every=ENERGY_CHECK_EVERY)
        sim = Simulation(state, contact, run, check_step=check_step)
    except StepTooLarge as e:
        out.update(outcome="refused", reason="step_too_large", diagnosis=str(e))
        return out
    except ValueError as e:  # parameters the dynamics cannot use (params.check_dynamics)
        out.update(outcome="refused", reason="invalid_parameters", diagnosis=str(e))
        return out
    except Exception as e:  # a bug to report, not a result
        out.update(outcome="error", reason=type(e).__name__, diagnosis=str(e)[:300])
        return out
    watch = Watch(max(1, steps // 50), state.pos[: state.n_mobile], contact.mass)
    e0 = sim.energies()
    try:
        sim.run(steps, recorders=[watch])
        s = sim.state
        if not (np.all(np.isfinite(s.pos)) and np.all(np.isfinite(s.vel))):
            raise _SilentNonfinite("non-finite state at the end not stopped by the engine")
        out["final_max_speed"] = sim.max_speed()
    except Unstable as e:
        out.update(outcome=f"unstable_{e.reason}", unstable_step=int(e.step) - step0,
                   reason=e.reason,
                   diagnosis=e.diagnosis)
    except _SilentNonfinite as e:
        out.update(outcome="silent_nonfinite", reason="silent_nonfinite", diagnosis=str(e))
    except Exception as e:  # anything else is a bug to report, not a result
        out.update(outcome="error", reason=type(e).__name__, diagnosis=str(e)[:300])
    if np.all(np.isfinite(state.pos)):
        e1 = sim.energies()
        out["potential_change"] = finite_or(
            (e1.elastic + e1.gravitational) - (e0.elastic + e0.gravitational))
    out.update(steps_run=int(sim.counters.steps), ke_max=watch.ke_max,
               ke_mean_max=watch.ke_mean_max, disp_max=watch.disp_max,
               max_overlap=finite_or(sim.max_overlap, -1.0))
    return out


# ----------------------------------------------------------------------------- sweep
def sweep(quick: bool = False, steps: int | None = None,
          log: Callable[[str], None] = log_stderr) -> list[dict[str, Any]]:
    """Part 1: every (scene, contact, scheme, multiple) case, checked then forced."""
    from engine import ContactParams

    steps = steps or (1000 if quick else 5000)
    contacts = [dict(zip(("k_g", "gamma", "gamma_s"), c, strict=True))
                for c in (QUICK_CONTACTS if quick else CONTACTS)] + list(PLATE_CONTACTS)
    multiples = QUICK_MULTIPLES if quick else MULTIPLES
    rows: list[dict[str, Any]] = []
    for scene in SWEEP_SCENES:
        state0, _ = scene_state(scene)
        t0 = time.perf_counter()
        for over, scheme, m in itertools.product(contacts, SCHEMES, multiples):
            contact = ContactParams(**over)
            limit, linear, refusal = scheme_limits(contact, scheme)
            dt = m * limit
            checked = run_one(state0, contact, scheme, dt, steps, check_step=True)
            forced = checked
            if checked["outcome"] == "refused":
                forced = run_one(state0, contact, scheme, dt, steps, check_step=False)
            row = {"scene": scene, "k_g": contact.k_g, "gamma": contact.gamma,
                   "gamma_s": contact.gamma_s, "eta": contact.eta,
                   "plate_friction": contact.plate_friction, "scheme": scheme, "multiple": m,
                   "dt": dt, "critical_dt": limit, "linear_limit": linear,
                   "zeta_pair": _zeta(contact), "steps": steps,
                   "dynamics_refused": bool(refusal),
                   "checked_outcome": checked["outcome"], "checked_reason": checked["reason"],
                   "checked_diagnosis": checked["diagnosis"]}
            row.update({f"forced_{k}": v for k, v in forced.items()})
            rows.append(row)
        log(f"stability sweep {scene}: {sum(r['scene'] == scene for r in rows)} cases in "
            f"{time.perf_counter() - t0:.1f} s")
    return rows


def _zeta(contact: Any) -> float:
    from engine import pair_contact

    return float(pair_contact(contact).zeta)


# ----------------------------------------------------------------------------- limits
def measured_limit(scene: str, scheme: str, steps: int, scan: tuple[float, ...],
                   bisections: int = 7, t_rest: float = T_REST) -> dict[str, Any]:
    """Part 2: largest multiple of the scheme's computed limit at which ``scene`` runs ``steps``
    steps stably (and at least ``t_rest`` time units), and the largest at which it comes to rest.

    Scan ``scan`` (ascending), then bisect between the last stable multiple before the first
    unstable one and that one. Stable means outcome 'stable' with check_step=False.
    """
    from engine import ContactParams

    state0, over = scene_state(scene)
    contact = ContactParams(**over)
    limit, linear, _ = scheme_limits(contact, scheme)
    points: list[dict[str, Any]] = []

    def trial(m: float) -> tuple[bool, bool]:
        n = max(steps, math.ceil(t_rest / (m * limit)))
        r = run_one(state0, contact, scheme, m * limit, n, check_step=False)
        ok = r["outcome"] == "stable"
        rest = bool(ok and r["final_max_speed"] < AT_REST_SPEED)
        points.append({"multiple": m, "outcome": r["outcome"], "at_rest": rest,
                       "final_max_speed": r["final_max_speed"], "ke_max": r["ke_max"]})
        return ok, rest

    results = [(m, *trial(m)) for m in scan]
    lo, hi = _bisect(results, 1, trial, bisections)
    rest_lo, rest_hi = _bisect(results, 2, trial, bisections)
    stable_above = [m for m, ok, _ in results if ok and math.isfinite(hi) and m > hi]
    # stability is not monotone in dt near the edge (the rest bisection can find an unstable
    # step below the scan's edge): the measured limit is the largest stable trial below the
    # smallest unstable trial of all, the scan's edge is kept as scan_multiple
    bad = min((p["multiple"] for p in points if p["outcome"] != "stable"), default=math.inf)
    safe = max((p["multiple"] for p in points if p["outcome"] == "stable"
                and p["multiple"] < bad), default=0.0)
    return {
        "scene": scene, "scheme": scheme, "contact": contact.as_dict(), "steps": steps,
        "computed_limit": limit, "linear_limit": linear,
        "measured_multiple": safe, "first_unstable_multiple": bad if math.isfinite(bad) else None,
        "measured_limit": safe * limit, "scan_multiple": lo,
        "scan_first_unstable_multiple": hi if math.isfinite(hi) else None,
        "stable_scan_points_above_first_unstable": stable_above,
        "rest_multiple": rest_lo,
        "first_not_at_rest_multiple": rest_hi if math.isfinite(rest_hi) else None,
        "rest_limit": rest_lo * limit,
        "unstable_below_scan_edge": sorted(p["multiple"] for p in points
                                           if p["outcome"] != "stable" and p["multiple"] < lo),
        "points": sorted(points, key=lambda p: p["multiple"]),
    }


def _bisect(results: list[tuple[float, bool, bool]], k: int,
            trial: Callable[[float], tuple[bool, bool]], n: int) -> tuple[float, float]:
    """(last multiple with property k, first without) from an ascending scan, then bisected."""
    first_bad = next((i for i, r in enumerate(results) if not r[k]), None)
    if first_bad is None:
        return results[-1][0], math.inf
    if first_bad == 0:
        return 0.0, results[0][0]
    lo, hi = results[first_bad - 1][0], results[first_bad][0]
    for _ in range(n):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if trial(mid)[k - 1] else (lo, mid)
    return lo, hi


# ----------------------------------------------------------------------------- long run
def long_run(scene: str, scheme: str, steps: int, samples: int = 1000) -> dict[str, Any]:
    """Part 3: a settled pile at the default step for ``steps`` steps, engine checks on."""
    from engine import ContactParams, RunParams, Simulation, Unstable

    state0, _ = scene_state(scene)
    state = state0.copy()
    contact = ContactParams()
    sim = Simulation(state, contact, run_params(scheme, RunParams().dt))
    watch = Watch(max(1, steps // samples), state.pos[: state.n_mobile], contact.mass)
    watch.keep = True
    e0 = sim.energies().total
    outcome, diagnosis = "stable", ""
    c0 = time.process_time()
    w0 = time.perf_counter()
    try:
        sim.run(steps, recorders=[watch])
    except Unstable as e:
        outcome, diagnosis = f"unstable_{e.reason}", e.diagnosis
    except _SilentNonfinite as e:
        outcome, diagnosis = "silent_nonfinite", str(e)
    cpu = time.process_time() - c0
    wall = time.perf_counter() - w0
    e1 = sim.energies().total
    smp = np.array(watch.samples).reshape(-1, 4)
    n = smp.shape[0]
    tenth = smp[max(0, n // 10 - 1), 1] if n else 0.0
    return {
        "scene": scene, "scheme": scheme, "dt": sim.run_params.dt,
        "steps": int(sim.counters.steps), "n_mobile": state.n_mobile, "outcome": outcome,
        "diagnosis": diagnosis,
        "max_displacement": watch.disp_max,
        "displacement_at_10pct": float(tenth),
        "displacement_at_end": float(smp[-1, 1]) if n else 0.0,
        "max_ke_per_element": watch.ke_max,
        "max_mean_ke_per_element": watch.ke_mean_max,
        "final_max_speed": sim.max_speed(),
        "energy_start": e0, "energy_end": e1, "energy_change": e1 - e0,
        "rebuilds": int(sim.counters.rebuilds),
        "cg_iterations_per_step": sim.counters.cg_iterations / max(1, sim.counters.steps),
        "cpu_s": cpu, "wall_s": wall,
        "element_steps_per_cpu_s": sim.counters.element_steps / cpu if cpu > 0 else 0.0,
        "samples": smp,
    }


# ----------------------------------------------------------------------------- archive
def build_dataset(rows: list[dict[str, Any]], limits: list[dict[str, Any]],
                  longs: list[dict[str, Any]]) -> Any:
    """The sweep (dim ``case``), limit scans (dim ``trial``) and long runs (dim ``sample``)."""
    import xarray as xr

    ds = xr.Dataset(attrs={"title": "repose bench stability",
                           "outcomes": " ".join(OUTCOMES)})
    units = {"k_g": "1/time^2", "gamma": "1/time", "gamma_s": "1/time", "multiple": "1",
             "eta": "1/time", "dt": "time", "critical_dt": "time", "linear_limit": "time",
             "zeta_pair": "1",
             "forced_ke_max": "mass length^2/time^2", "forced_ke_mean_max": "mass length^2/time^2",
             "forced_disp_max": "length", "forced_max_overlap": "length",
             "forced_final_max_speed": "length/time",
             "forced_potential_change": "mass length^2/time^2"}
    if rows:
        for key in rows[0]:
            vals = [r[key] for r in rows]
            attrs = {"units": units[key]} if key in units else {}
            if key.endswith("outcome"):
                codes = np.array([OUTCOMES.index(v) for v in vals], dtype=np.int32)
                ds[key] = ("case", codes, {"flag_values": np.arange(len(OUTCOMES), dtype=np.int32),
                                           "flag_meanings": " ".join(OUTCOMES)})
            elif isinstance(vals[0], str):
                ds[key] = ("case", np.array(vals, dtype=object), attrs)
            else:
                ds[key] = ("case", np.asarray(vals), attrs)
    trials = [(lim["scene"], lim["scheme"], p) for lim in limits for p in lim["points"]]
    if trials:
        ds["trial_scene"] = ("trial", np.array([t[0] for t in trials], dtype=object))
        ds["trial_scheme"] = ("trial", np.array([t[1] for t in trials], dtype=object))
        ds["trial_multiple"] = ("trial", np.array([t[2]["multiple"] for t in trials]))
        ds["trial_outcome"] = ("trial", np.array([OUTCOMES.index(t[2]["outcome"])
                                                  for t in trials], dtype=np.int32),
                               {"flag_meanings": " ".join(OUTCOMES)})
        ds["trial_ke_max"] = ("trial", np.array([t[2]["ke_max"] for t in trials]),
                              {"units": "mass length^2/time^2"})
    for k, lr in enumerate(longs):
        smp = lr["samples"]
        dim = f"sample_{k}"
        ds[f"long_{k}_time"] = (dim, smp[:, 0], {"units": "time",
                                                 "long_name": f"{lr['scene']} {lr['scheme']}"})
        ds[f"long_{k}_max_displacement"] = (dim, smp[:, 1], {"units": "length"})
        ds[f"long_{k}_max_ke_element"] = (dim, smp[:, 2], {"units": "mass length^2/time^2"})
        ds[f"long_{k}_mean_ke"] = (dim, smp[:, 3], {"units": "mass length^2/time^2"})
    return ds


def count_nonfinite(ds: xr.Dataset) -> int:
    """Non-finite values in every numeric variable and coordinate of a Dataset."""
    n = 0
    for name in list(ds.data_vars) + list(ds.coords):
        a = np.asarray(ds[name].values)
        if a.dtype.kind in "fc":
            n += int(np.count_nonzero(~np.isfinite(a)))
    return n


def archive_roundtrip(ds: xr.Dataset, path: Path | None = None) -> tuple[int, list[str], str]:
    """Write ds with netCDF4, open it again, count non-finite values.

    Returns:
        (non-finite count, variable names read back, path written).
    """
    import xarray as xr

    if path is None:
        tmp = tempfile.NamedTemporaryFile(prefix="repose-stability-", suffix=".nc", delete=False)
        tmp.close()
        path = Path(tmp.name)
    ds.to_netcdf(path, engine="netcdf4")
    with xr.open_dataset(path, engine="netcdf4") as back:
        back.load()
        return count_nonfinite(back), sorted(str(v) for v in back.data_vars), str(path)


# ----------------------------------------------------------------------------- driver
def bench_stability(quick: bool = False, long_steps: int | None = None,
                    archive: str | None = None,
                    log: Callable[[str], None] = log_stderr) -> dict[str, Any]:
    """Run the three parts; return every figure as a JSON-ready dict (module docstring)."""
    res: dict[str, Any] = {"command": "repose bench stability" + (" --quick" if quick else ""),
                           **provenance()}
    t0 = time.perf_counter()
    rows = sweep(quick, log=log)
    counts: dict[str, int] = dict.fromkeys(OUTCOMES, 0)
    for r in rows:
        counts[r["forced_outcome"]] += 1
    res["sweep"] = {
        "cases": len(rows), "steps_per_case": rows[0]["steps"] if rows else 0,
        "scenes": list(SWEEP_SCENES), "schemes": list(SCHEMES),
        "contacts_k_g_gamma_gamma_s": [list(c) for c in (QUICK_CONTACTS if quick else CONTACTS)],
        "plate_contacts": list(PLATE_CONTACTS),
        "multiples": list(QUICK_MULTIPLES if quick else MULTIPLES),
        "checked_outcomes": _count(rows, "checked_outcome"),
        "final_outcomes": counts,
        "by_scheme": {sc: _count([r for r in rows if r["scheme"] == sc], "forced_outcome")
                      for sc in SCHEMES},
        "refusals": _refusals(rows),
        "by_scheme_multiple": _by_scheme_multiple(rows),
        "refused_but_stable": _refused_stable(rows),
        "unstable_below_limit": [_brief(r) for r in rows
                                 if r["multiple"] < 1.0 and not r["dynamics_refused"]
                                 and r["forced_outcome"] != "stable"],
        "unstable_below_limit_by_scheme": {
            sc: _count([r for r in rows if r["scheme"] == sc and r["multiple"] < 1.0
                        and not r["dynamics_refused"] and r["forced_outcome"] != "stable"],
                       "forced_outcome") for sc in SCHEMES},
        "examples": _examples(rows),
    }
    steps_b = 3000 if quick else 20_000
    limits = []
    scenes = ("pressed_patch", "mono_lattice") if quick else LIMIT_SCENES
    for scheme in SCHEMES:
        scan = QUICK_SCAN if quick else (OVERDAMPED_SCAN if scheme == "overdamped" else SCAN)
        for scene in scenes:
            lim = measured_limit(scene, scheme, steps_b, scan, bisections=3 if quick else 7,
                                 t_rest=200.0 if quick else T_REST)
            limits.append(lim)
            log(f"limit {scheme} {scene}: measured {lim['measured_multiple']:.3f} x "
                f"computed = {lim['measured_limit']:.4g} (computed {lim['computed_limit']:.4g},"
                f" before safety factor {lim['linear_limit']:.4g})")
    res["limits"] = {}
    for scheme in SCHEMES:
        mine = [lim for lim in limits if lim["scheme"] == scheme]
        default = [lim for lim in mine if lim["contact"]["k_g"] == 20.0]
        worst = min(default, key=lambda lim: lim["measured_limit"])
        resting = min(default, key=lambda lim: lim["rest_limit"])
        entry = {"measured_limit": worst["measured_limit"],
                 "measured_multiple": worst["measured_multiple"],
                 "rest_limit": resting["rest_limit"], "rest_multiple": resting["rest_multiple"],
                 "rest_limiting_scene": resting["scene"],
                 "computed_limit": worst["computed_limit"],
                 "measured_over_computed": worst["measured_limit"] / worst["computed_limit"],
                 "limiting_scene": worst["scene"], "steps": steps_b,
                 "per_scene": {lim["scene"]: {k: v for k, v in lim.items() if k != "contact"}
                               for lim in mine}}
        if scheme != "euler":
            entry["linear_limit"] = worst["linear_limit"]
            entry["measured_over_linear"] = worst["measured_limit"] / worst["linear_limit"]
        res["limits"][scheme] = entry
    n_long = long_steps or (100_000 if quick else 10_000_000)
    n_long_od = min(n_long, OVERDAMPED_LONG_STEPS // 10 if quick else OVERDAMPED_LONG_STEPS)
    longs = []
    for scheme in SCHEMES:
        for scene in ("mono_lattice", "dimer_lattice"):
            lr = long_run(scene, scheme, n_long_od if scheme == "overdamped" else n_long)
            longs.append(lr)
            log(f"long run {scene} {scheme}: {lr['steps']} steps, {lr['outcome']}, max disp "
                f"{lr['max_displacement']:.3g}, max KE/element {lr['max_ke_per_element']:.3g}, "
                f"{lr['cpu_s']:.1f} s CPU")
    res["long_run"] = {f"{lr['scene']}_{lr['scheme']}": {k: v for k, v in lr.items()
                                                         if k != "samples"} for lr in longs}
    ds = build_dataset(rows, limits, longs)
    nonfinite, names, path = archive_roundtrip(ds, Path(archive) if archive else None)
    if not archive:
        Path(path).unlink(missing_ok=True)
    res["archive"] = {"path": archive or "(temporary, removed)", "engine": "netcdf4",
                      "variables": len(names), "cases": len(rows)}
    res["nonfinite_values_archived"] = nonfinite
    res["seconds"] = time.perf_counter() - t0
    return res


def _count(rows: list[dict[str, Any]], key: str) -> dict[str, int]:
    out: dict[str, int] = dict.fromkeys(OUTCOMES, 0)
    for r in rows:
        out[r[key]] += 1
    return {k: v for k, v in out.items() if v}


def _refusals(rows: list[dict[str, Any]]) -> dict[str, dict[str, int]]:
    """Refused cases per scheme and reason (checked run; forced run in brackets of the key)."""
    out: dict[str, dict[str, int]] = {}
    for r in rows:
        if r["checked_outcome"] == "refused":
            key = f"{r['checked_reason']} (forced: {r['forced_outcome']})"
            d = out.setdefault(r["scheme"], {})
            d[key] = d.get(key, 0) + 1
    return out


def _by_scheme_multiple(rows: list[dict[str, Any]]) -> dict[str, dict[str, dict[str, int]]]:
    """Outcome counts per scheme and multiple; 'refused/<forced outcome>' for refused cases,
    'invalid/refused' for the contacts the dynamics refuses (ValueError)."""
    out: dict[str, dict[str, dict[str, int]]] = {}
    for r in rows:
        d = out.setdefault(r["scheme"], {}).setdefault(f"{r['multiple']:g}", {})
        key = r["forced_outcome"]
        if r["checked_reason"] == "invalid_parameters":
            key = f"invalid/{key}"
        elif r["checked_outcome"] == "refused":
            key = f"refused/{key}"
        d[key] = d.get(key, 0) + 1
    return out


def _brief(r: dict[str, Any]) -> dict[str, Any]:
    return {k: r[k] for k in ("scene", "scheme", "k_g", "gamma", "gamma_s", "eta",
                              "plate_friction", "multiple",
                              "dt", "checked_outcome", "forced_outcome", "forced_unstable_step",
                              "forced_potential_change", "forced_diagnosis")}


def _refused_stable(rows: list[dict[str, Any]]) -> dict[str, int]:
    out: dict[str, int] = {}
    for r in rows:
        if r["checked_outcome"] == "refused" and r["forced_outcome"] == "stable":
            key = f"{r['scheme']} x{r['multiple']:g}"
            out[key] = out.get(key, 0) + 1
    return out


def _examples(rows: list[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """One case per final outcome, with its diagnosis."""
    out: dict[str, dict[str, Any]] = {}
    for r in rows:
        key = f"{r['scheme']}: {r['checked_outcome']}/{r['forced_outcome']}"
        if key not in out:
            out[key] = _brief(r) | {"checked_diagnosis": r["checked_diagnosis"]}
    return out


def format_report(res: dict[str, Any]) -> str:
    """Human-readable tables of a bench_stability result (markdown)."""
    sw = res["sweep"]
    lines = [f"# {res['command']}  (git {res['git_commit']}, engine {res['engine_digest']}"
             f"{', uncommitted engine changes' if res['engine_uncommitted_changes'] else ''})",
             "", f"sweep: {sw['cases']} cases x {sw['steps_per_case']} steps; final outcomes: "
             + ", ".join(f"{k} {v}" for k, v in sw["final_outcomes"].items() if v),
             f"non-finite values in the re-opened archive: {res['nonfinite_values_archived']}",
             "", "| scheme | multiple of computed limit | outcomes (checked run / forced run) |",
             "|---|---|---|"]
    for integ, d in sw["by_scheme_multiple"].items():
        for m, c in d.items():
            lines.append(f"| {integ} | {m} | " + ", ".join(f"{k} {v}" for k, v in
                                                          sorted(c.items())) + " |")
    lines += ["", "| scheme | scene | computed limit | before safety factor | measured limit "
              "| measured/computed | first unstable multiple | comes to rest below (multiple) |",
              "|---|---|---|---|---|---|---|---|"]
    for integ, e in res["limits"].items():
        for scene, lim in e["per_scene"].items():
            fu = lim["first_unstable_multiple"]
            rest = lim["rest_multiple"]
            lines.append(
                f"| {integ} | {scene} | {lim['computed_limit']:.4g} | {lim['linear_limit']:.4g} "
                f"| {lim['measured_limit']:.4g} | {lim['measured_multiple']:.3f} | "
                f"{'-' if fu is None else f'{fu:.3f}'} | {rest:.3f} |")
    lines += ["", "| long run | steps | outcome | max displacement | max KE per element "
              "| energy change | M el-steps/CPU-s | CG passes/step |",
              "|---|---|---|---|---|---|---|---|"]
    for key, lr in res["long_run"].items():
        lines.append(f"| {key} | {lr['steps']:.3g} | {lr['outcome']} | "
                     f"{lr['max_displacement']:.3g} | {lr['max_ke_per_element']:.3g} | "
                     f"{lr['energy_change']:.3g} | {lr['element_steps_per_cpu_s'] / 1e6:.1f} | "
                     f"{lr['cg_iterations_per_step']:.1f} |")
    return "\n".join(lines)




# ----------------------------------------------------------------------------- CLI


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The options of ``repose bench stability`` (registered by ``bench.cli``)."""
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--quick", action="store_true", help="a few contacts and multiples, 10^5-step "
                   "long run (a minute)")
    p.add_argument("--long-steps", type=int, default=None,
                   help="steps of the inertial long runs (default 10^7, --quick 10^5); the "
                   "overdamped ones take at most 10^5 (--quick 10^4)")
    p.add_argument("--archive", default=None, help="keep the netCDF archive at this path")
    p.add_argument("--out", default=None, help="also write the JSON object to this file")


def run(args: argparse.Namespace) -> int:
    """Entry point of ``repose bench stability``."""
    res = jsonable(bench_stability(args.quick, args.long_steps, args.archive))
    parts = ["repose bench stability"] + (["--json"] if args.json else []) + (
        ["--quick"] if args.quick else []) + (
        [f"--long-steps {args.long_steps}"] if args.long_steps else [])
    res["command"] = " ".join(parts)
    return emit(res, args.out, args.json, format_report)
