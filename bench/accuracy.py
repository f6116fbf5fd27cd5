"""`repose bench accuracy`: work-precision of both integrators over the step (SPEC §5).

For each integrator ('euler', 'verlet') and step dt in DTS, error against a converged reference
versus CPU time (process time of the run, so that a loaded shared machine inflates it little),
on three levels:

1. Collision: head-on pair of mobile monomers, gravity and drag off (SPEC §1), restitution and
   contact time against ``engine.pair_contact``; the contact start is swept over ``phases``
   positions within one step (where the first touching instant falls between two steps), and
   the phase-averaged value is compared (the worst phase is reported too). Contact time is
   read off the free flights before and after (exact for both schemes). A two-element run
   costs Python overhead, not steps, so this level's cost axis is 1/dt (steps per time unit).
2. Trajectories against a small-step run (dt_ref = DT_REF_TRAJ, verlet) from the same start
   (its own error estimated by the difference from the 2 dt_ref run):
   'settle': a lattice placement (seed 0, 100 elements in an 8 x 14 box, monomers and dimers)
   relaxing under gravity for T_SETTLE; error = RMS over elements of the position difference
   at T_SETTLE, relative to the RMS displacement of the reference over that time.
   'collapse': a lattice column (100 monomers or dimers, 6 wide) whose right wall moves out to
   30; error = RMS over t <= T_COLLAPSE of V_x(t) - V_x,ref(t), relative to the RMS of V_x,ref,
   and the same over the smooth early part t <= T_EARLY (later, intermittent slips make the
   trajectories diverge: the error there is no longer a discretisation error).
   The collapse packing is prepared once (dt = 0.01, euler) and shared; before each collapse
   the copy's step counter is set to 0, so that 'verlet' computes the acceleration after the
   wall moved instead of reusing the one stored at rest (see ``stale_acceleration``).
3. Theta_s from a quasi-static tilt (steps of DTHETA, each relaxed to rest; engine.tilt
   'steps') on small piles (150 elements in a 10 x 16 box; monomers and dimers, lattice and
   drop, ``seeds`` seeds). Each packing is prepared once (dt = 0.01, euler) and tilted with every
   (integrator, dt): the error is the tilt's discretisation error, Theta_s(dt) - Theta_s(ref),
   ref = (verlet, DT_REF_THETA). Set beside the seed-to-seed scatter (standard deviation over
   seeds of the reference Theta_s). For the lattice piles the whole case is also run at
   PIPELINE_DTS ('euler': preparation and tilt at that step, against both at the reference).
   Theta_s of one pile is a multiple of DTHETA, so an error
   below DTHETA shows as 0 or +-DTHETA per seed: the RMS over seeds is reported with the count
   of seeds that differ.

Level 4 (``--level 4``, not part of the default run) repeats level 3 on the dropped piles
(``--fine-piles`` for others, e.g. the lattice piles) with a finer increment FINE_DTHETA,
'euler' only at FINE_DTS, to resolve errors below DTHETA.

Level 5 (``--level 5``): dropped piles prepared *and* tilted at dt = 0.04 and 0.01 ('euler',
12 seeds each): another step gives another random pile, so the whole case is compared as a
distribution (means of Theta_s, P_d and the top height, difference in standard errors).

The default step's figure ``theta_s_error_over_scatter[pile]`` is the RMS over seeds of
Theta_s(0.01, euler) - Theta_s(ref) divided by the seed scatter of that pile. The front of each
level is the set of (integrator, dt) that no other beats in both CPU time and error.

Usage: ``repose bench accuracy [--json] [--quick] [--out FILE] [--plot FILE]``.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import numpy as np

if TYPE_CHECKING:  # the engine is imported where it is used (start-up time of `repose`)
    from engine.params import Integrator

from .common import (
    DIAMETER,
    RADIUS,
    cpu_timer,
    emit,
    jsonable,
    log_stderr,
    median,
    pareto_front,
    provenance,
    reference_detector,
    scene_packing,
)

INTEGRATORS: tuple[str, ...] = ("euler", "verlet")
DTS: tuple[float, ...] = (0.04, 0.02, 0.01, 0.005, 0.0025)
QUICK_DTS: tuple[float, ...] = (0.02, 0.01, 0.005)
DEFAULT = ("euler", 0.01)
DT_REF_TRAJ = 0.0003125  # [time]: reference step of level 2 (0.01 / 32)
DT_REF_THETA = 0.00125  # [time]: reference step of level 3 (0.01 / 8)
T_SETTLE = 20.0  # [time]
T_COLLAPSE = 300.0  # [time]
T_EARLY = 100.0  # [time]: the early, smooth part of the collapse (before the first slip events)
SAMPLE_COLLAPSE = 1.0  # [time]: V_x sampling interval (a multiple of every dt in DTS)
DTHETA = 0.25  # [degree]: quasi-static tilt increment of level 3
THETA_BOX = (10.0, 16.0)  # level 3 box [length]
THETA_ELEMENTS = 150
PIPELINE_DTS: tuple[float, ...] = (0.04, 0.02, 0.01, 0.005)  # level 3, whole case (lattice)
# level 4: Theta_s with a finer tilt increment, to resolve errors below DTHETA (dropped piles)
FINE_DTHETA = 0.05  # [degree]
FINE_DTS: tuple[float, ...] = (0.04, 0.02, 0.01)
FINE_PILES: tuple[tuple[str, str], ...] = (("monomer", "drop"), ("dimer", "drop"))
SHAPES = {"monomer": 1, "dimer": 2}
PILES: tuple[tuple[str, str], ...] = (("monomer", "lattice"), ("monomer", "drop"),
                                      ("dimer", "lattice"), ("dimer", "drop"))


# ----------------------------------------------------------------------------- level 1
def collide(integrator: str, dt: float, gap: float, speed: float = 0.1) -> tuple[float, float]:
    """One head-on collision of two mobile monomers; return (restitution, contact time [time]).

    Args:
        gap: initial surface gap [length]; the pair closes at ``speed`` [length/time].
    """
    from engine import ContactParams, RunParams, Simulation, build_state, linear_nmer, pair_contact

    contact = ContactParams(gravity=0.0, eta=0.0)
    x = RADIUS + 0.5 * gap
    mono = linear_nmer(1, DIAMETER)
    st = build_state([mono, mono], np.array([[-x, 0.0], [x, 0.0]]), np.zeros(2),
                     np.zeros((0, 2)), np.zeros(0, dtype=np.int64), 1.0, RADIUS)
    st.com_vel[:] = [[0.5 * speed, 0.0], [-0.5 * speed, 0.0]]
    st.vel[:2] = st.com_vel
    t_on = gap / speed
    t_c = pair_contact(contact).t_c
    sim = Simulation(st, contact, RunParams(dt=dt, integrator=cast("Integrator", integrator)))
    sim.run(math.ceil((t_on + 1.5 * t_c + 0.05) / dt))
    s = float(st.pos[1, 0] - st.pos[0, 0]) - DIAMETER
    rate = float(st.vel[1, 0] - st.vel[0, 0])
    if not (s > 0.0 and rate > 0.0):
        raise RuntimeError(f"collision at dt = {dt:g} ({integrator}): the pair did not separate")
    return rate / speed, (st.time - s / rate) - t_on


def level_collision(dts: tuple[float, ...], phases: int, reps: int) -> dict[str, Any]:
    """Level 1: phase-averaged restitution and contact time errors, CPU time per collision."""
    from engine import ContactParams, pair_contact

    ref = pair_contact(ContactParams(gravity=0.0, eta=0.0))
    speed = 0.1
    out: dict[str, Any] = {"restitution": ref.restitution, "t_c": ref.t_c, "phases": phases,
                           "runs": {}}
    for integrator in INTEGRATORS:  # compile / load the kernels before timing
        collide(integrator, dts[0], 2.0 * speed * dts[0], speed)
    for integrator in INTEGRATORS:
        for dt in dts:
            gaps = [speed * dt * (2.0 + k / phases) for k in range(phases)]
            times = []
            for _ in range(reps):
                with cpu_timer() as t:
                    vals = [collide(integrator, dt, g, speed) for g in gaps]
                times.append(t["cpu"])
            e = np.array([v[0] for v in vals])
            tc = np.array([v[1] for v in vals])
            out["runs"][f"{integrator}_{dt:g}"] = {
                "integrator": integrator, "dt": dt,
                "restitution_mean": float(e.mean()),
                "restitution_error": abs(float(e.mean()) / ref.restitution - 1.0),
                "restitution_error_worst_phase": float(np.max(np.abs(e / ref.restitution - 1))),
                "t_c_mean": float(tc.mean()),
                "t_c_error": abs(float(tc.mean()) - ref.t_c) / ref.t_c,
                "t_c_error_worst_phase": float(np.max(np.abs(tc - ref.t_c))) / ref.t_c,
                "cpu_s_per_collision": median(times) / phases,
                # a two-element run costs Python overhead, not steps: its front and plot use the
                # steps per time unit, what the step costs at scale (levels 2 and 3 time it)
                "steps_per_time": 1.0 / dt,
            }
    out["order"] = {}
    for integrator in INTEGRATORS:
        for key in ("restitution_error", "t_c_error", "restitution_error_worst_phase"):
            pts = [(r["dt"], r[key]) for r in out["runs"].values()
                   if r["integrator"] == integrator]
            out["order"][f"{integrator}_{key}"] = fitted_order(pts)
    return out


def fitted_order(points: list[tuple[float, float]]) -> float | None:
    """Least-squares slope of log(error) against log(dt) (None with < 2 positive errors)."""
    pts = [(d, e) for d, e in points if e > 0 and math.isfinite(e)]
    if len(pts) < 2:
        return None
    x = np.log([p[0] for p in pts])
    y = np.log([p[1] for p in pts])
    return float(np.polyfit(x, y, 1)[0])


# ----------------------------------------------------------------------------- level 2
def settle_positions(n: int, integrator: str, dt: float, t_end: float) -> np.ndarray:
    """Element positions (n_mobile, 2) [length] of a lattice placement relaxed for t_end.

    engine.prepare with a rest criterion that cannot hold (rest_vmax = 1e-300) and max_time =
    t_end returns the state at t_end exactly; the placement depends only on the seed (0).
    """
    from engine import Box, ContactParams, PrepareSettings, RunParams, linear_nmer, prepare

    # the damped dynamics of the settling is what is measured, not the minimised lattice
    settings = PrepareSettings(method="lattice", n_elements=100, rest_vmax=1e-300,
                               rest_ke=1e-300, max_time=t_end, check_every=t_end,
                               lattice_relax="dynamics")
    p = prepare(Box(width=8.0, height=14.0), linear_nmer(n, DIAMETER), ContactParams(),
                RunParams(dt=dt, integrator=cast("Integrator", integrator)), settings, seed=0)
    return p.state.pos[: p.state.n_mobile].copy()


def collapse_packing(n: int) -> Any:
    """The shared collapse start: 100 elements of n-mers in a 6-wide column, floor 30 long."""
    from engine import Box, ContactParams, PrepareSettings, RunParams, linear_nmer, prepare

    return prepare(Box(width=30.0, height=20.0, inner_width=6.0), linear_nmer(n, DIAMETER),
                   ContactParams(), RunParams(), PrepareSettings(method="lattice",
                                                                 n_elements=100), seed=0)


def collapse_vx(packing: Any, integrator: str, dt: float, t_end: float,
                prime: bool = True) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(time, V_x(t), final positions) of a collapse of a copy of ``packing`` [time, length/time,
    length]. prime: reset the step counter so that 'verlet' evaluates its first acceleration
    after the wall moved (module docstring)."""
    from engine import CollapseSettings, ContactParams, Packing, RunParams, collapse

    state = packing.state.copy()
    if prime:
        state.step = 0
    pk = Packing(state=state, box=packing.box, shape=packing.shape, seed=packing.seed,
                 info=packing.info, contact=packing.contact)
    r = collapse(pk, ContactParams(), RunParams(dt=dt, integrator=cast("Integrator", integrator)),
                 CollapseSettings(duration=t_end, sample_every=SAMPLE_COLLAPSE, windows=(),
                                  stop_at_rest=False))
    return r.time, r.v_x, r.final_pos


def _rms(a: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.asarray(a) ** 2))) if np.size(a) else 0.0


def level_trajectory(dts: tuple[float, ...], reps: int, t_settle: float, t_collapse: float,
                     dt_ref: float, shapes: tuple[str, ...],
                     log: Callable[[str], None], t_early: float = T_EARLY) -> dict[str, Any]:
    """Level 2: settle positions and collapse V_x(t) against the dt_ref verlet run."""
    out: dict[str, Any] = {"dt_ref": dt_ref, "t_settle": t_settle, "t_collapse": t_collapse,
                           "settle": {}, "collapse": {}}
    for shape in shapes:
        n = SHAPES[shape]
        for integrator in INTEGRATORS:  # compile / load the kernels before timing
            settle_positions(n, integrator, dts[0], 1.0)
        ref_pos = settle_positions(n, "verlet", dt_ref, t_settle)
        ref_half = settle_positions(n, "verlet", 2.0 * dt_ref, t_settle)
        start = settle_positions(n, "verlet", dt_ref, dt_ref)  # the placement, one step on
        moved = _rms(np.linalg.norm(ref_pos - start, axis=1))
        runs: dict[str, Any] = {}
        for integrator in INTEGRATORS:
            for dt in dts:
                times = []
                for _ in range(reps):
                    with cpu_timer() as t:
                        pos = settle_positions(n, integrator, dt, t_settle)
                    times.append(t["cpu"])
                err = _rms(np.linalg.norm(pos - ref_pos, axis=1))
                runs[f"{integrator}_{dt:g}"] = {"integrator": integrator, "dt": dt,
                                                "rms_position_error": err,
                                                "relative_error": err / moved,
                                                "cpu_s": median(times)}
        out["settle"][shape] = {
            "rms_displacement_ref": moved,
            "reference_error_estimate": _rms(np.linalg.norm(ref_half - ref_pos, axis=1)) / moved,
            "runs": runs}
        log(f"accuracy level 2 settle {shape}: RMS displacement {moved:.3g}")
        pk = collapse_packing(n)
        t_ref, v_ref, p_ref = collapse_vx(pk, "verlet", dt_ref, t_collapse)
        _, v_ref_half, _ = collapse_vx(pk, "verlet", 2.0 * dt_ref, t_collapse)
        scale = _rms(v_ref)
        runs = {}
        for integrator in INTEGRATORS:
            for dt in dts:
                times = []
                for _ in range(reps):
                    with cpu_timer() as t:
                        tt, v, pos = collapse_vx(pk, integrator, dt, t_collapse)
                    times.append(t["cpu"])
                if tt.shape != t_ref.shape or not np.allclose(tt, t_ref):
                    raise RuntimeError(f"collapse sample times differ at dt = {dt:g}")
                err = _rms(v - v_ref)
                early = t_ref <= t_early
                runs[f"{integrator}_{dt:g}"] = {
                    "integrator": integrator, "dt": dt, "rms_vx_error": err,
                    "relative_error": err / scale,
                    "relative_error_early": _rms((v - v_ref)[early]) / _rms(v_ref[early]),
                    "rms_final_position_error": _rms(np.linalg.norm(pos - p_ref, axis=1)),
                    "cpu_s": median(times)}
        out["collapse"][shape] = {
            "rms_vx_ref": scale,
            "reference_error_estimate": _rms(v_ref_half - v_ref) / scale,
            "reference_error_estimate_early": _rms((v_ref_half - v_ref)[t_ref <= t_early])
            / _rms(v_ref[t_ref <= t_early]),
            "t_early": t_early,
            "runs": runs,
            "stale_acceleration": stale_acceleration(pk, t_collapse, v_ref, scale)}
        log(f"accuracy level 2 collapse {shape}: RMS V_x {scale:.3g}")
    return out


def stale_acceleration(packing: Any, t_end: float, v_ref: np.ndarray, scale: float,
                       t_early: float = T_EARLY) -> dict:
    """engine.collapse as called by a study ('verlet' keeps the acceleration stored at rest for
    its first half-kick after the wall moved) against the primed run, at dt = 0.01."""
    t, v_stale, _ = collapse_vx(packing, "verlet", 0.01, t_end, prime=False)
    _, v_primed, _ = collapse_vx(packing, "verlet", 0.01, t_end, prime=True)
    e = t <= t_early
    early = _rms(v_ref[e])
    return {"dt": 0.01,
            "relative_vx_error_unprimed": _rms(v_stale - v_ref) / scale,
            "relative_vx_error_primed": _rms(v_primed - v_ref) / scale,
            "relative_vx_difference": _rms(v_stale - v_primed) / scale,
            "early_relative_vx_error_unprimed": _rms((v_stale - v_ref)[e]) / early,
            "early_relative_vx_error_primed": _rms((v_primed - v_ref)[e]) / early}


# ----------------------------------------------------------------------------- level 3
def theta_packing(shape: str, method: str, seed: int, n_elements: int, dt: float = 0.01,
                  integrator: str = "euler") -> Any:
    """A level-3 pile at rest (prepared at dt = 0.01, euler, unless asked otherwise)."""
    return scene_packing(SHAPES[shape], method, n_elements, THETA_BOX, seed, dt, integrator)


def theta_s(packing: Any, integrator: str, dt: float, dtheta: float,
            max_angle: float) -> tuple[float, float, dict[str, Any]]:
    """Theta_s [degree] of a quasi-static tilt, its CPU time [s] and the other readings."""
    from engine import ContactParams, RunParams, TiltSettings, tilt

    with cpu_timer() as t:
        run = RunParams(dt=dt, integrator=cast("Integrator", integrator))
        r = tilt(packing, ContactParams(), run,
                 TiltSettings(mode="steps", step=dtheta, max_angle=max_angle,
                              detector=reference_detector()))
    return float(r.theta_s), t["cpu"], {"found": r.found, "reason": r.reason,
                                        "theta_stable": r.theta_stable,
                                        "element_steps": r.tilt_element_steps}


def theta_task(shape: str, method: str, seed: int, dts: tuple[float, ...], dtheta: float,
               dt_ref: float, n_elements: int, max_angle: float,
               pipeline_dts: tuple[float, ...] = (),
               integrators: tuple[str, ...] = INTEGRATORS,
               check_ref: bool = True) -> dict[str, Any]:
    """One pile of level 3: the references and every (integrator, dt) tilt of it.

    pipeline_dts: also prepare the pile at each of these steps ('euler') and tilt it at the same
    step, against preparation and tilt at (verlet, dt_ref): the whole case's error, lattice
    piles only (a dropped pile prepared at another step is another random pile).
    """
    pk = theta_packing(shape, method, seed, n_elements)
    th_ref, _, _ = theta_s(pk, "verlet", dt_ref, dtheta, max_angle)
    th_ref_e = theta_s(pk, "euler", dt_ref, dtheta, max_angle)[0] if check_ref else math.nan
    runs = {}
    for integrator in integrators:
        for dt in dts:
            th, cpu, _ = theta_s(pk, integrator, dt, dtheta, max_angle)
            runs[f"{integrator}_{dt:g}"] = (th, cpu)
    pipeline: dict[str, Any] = {}
    if pipeline_dts and method == "lattice":
        pk_ref = theta_packing(shape, method, seed, n_elements, dt_ref, "verlet")
        pipeline["ref"] = theta_s(pk_ref, "verlet", dt_ref, dtheta, max_angle)[0]
        for dt in pipeline_dts:
            with cpu_timer() as t:
                pk_dt = theta_packing(shape, method, seed, n_elements, dt, "euler")
            th, cpu, _ = theta_s(pk_dt, "euler", dt, dtheta, max_angle)
            pipeline[f"euler_{dt:g}"] = (th, cpu + t["cpu"])
    return {"shape": shape, "method": method, "seed": seed, "ref": th_ref, "ref_euler": th_ref_e,
            "runs": runs, "pipeline": pipeline, "prep_settled": int(pk.info.settled),
            "prep_top_height": float(pk.info.top_height)}


def _over(error: float, scatter: float) -> float | None:
    """error / scatter; 0 when the error is 0, None when only the scatter is 0 (undefined)."""
    if error == 0:
        return 0.0
    return error / scatter if scatter > 0 else None


def level_theta(dts: tuple[float, ...], seeds: int, dtheta: float, dt_ref: float,
                piles: tuple[tuple[str, str], ...], n_elements: int, max_angle: float,
                log: Callable[[str], None], workers: int = 1,
                pipeline_dts: tuple[float, ...] = (),
                integrators: tuple[str, ...] = INTEGRATORS,
                check_ref: bool = True) -> dict[str, Any]:
    """Level 3: Theta_s(dt) - Theta_s(ref) per seed, beside the seed scatter, per pile.

    ``workers`` > 1 runs the (pile, seed) tasks in that many processes (CPU times stay per
    process, but two busy cores share caches and memory bandwidth).
    """
    out: dict[str, Any] = {"dt_ref": dt_ref, "dtheta": dtheta, "seeds": seeds,
                           "n_elements": n_elements, "box": list(THETA_BOX), "piles": {},
                           "workers": workers}
    tasks = [(shape, method, seed, dts, dtheta, dt_ref, n_elements, max_angle, pipeline_dts,
              integrators, check_ref) for shape, method in piles for seed in range(seeds)]
    done: list[dict[str, Any]] = []

    def note(r: dict[str, Any]) -> None:
        done.append(r)
        log(f"accuracy level 3 {r['shape']}_{r['method']} seed {r['seed']}: ref {r['ref']:g} "
            f"(euler ref {r['ref_euler']:g}); "
            + ", ".join(f"{k} {v[0]:g}" for k, v in r["runs"].items()))

    if workers > 1:
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(workers) as pool:
            for r in pool.map(theta_task, *zip(*tasks, strict=True)):
                note(r)
    else:
        for t in tasks:
            note(theta_task(*t))
    for shape, method in piles:
        key = f"{shape}_{method}"
        mine = sorted((r for r in done if r["shape"] == shape and r["method"] == method),
                      key=lambda r: r["seed"])
        ref_a = np.array([r["ref"] for r in mine])
        ref_e = np.array([r["ref_euler"] for r in mine])
        scatter = float(np.std(ref_a, ddof=1)) if len(mine) > 1 else math.nan
        runs: dict[str, Any] = {}
        for k in mine[0]["runs"]:
            th = np.array([r["runs"][k][0] for r in mine])
            cpu = [r["runs"][k][1] for r in mine]
            err = th - ref_a
            integrator, dt = k.split("_")
            rms = float(np.sqrt(np.mean(err**2))) if np.all(np.isfinite(err)) else math.nan
            runs[k] = {"integrator": integrator, "dt": float(dt), "theta_s": th.tolist(),
                       "error": err.tolist(), "rms_error": rms,
                       "mean_error": float(np.mean(err)),
                       "seeds_differing": int(np.count_nonzero(err != 0)),
                       "error_over_scatter": _over(rms, scatter),
                       "error_over_dtheta": rms / dtheta,
                       "cpu_s_median": median(cpu), "cpu_s": cpu}
        pipe: dict[str, Any] = {}
        if mine[0]["pipeline"]:
            pref = np.array([r["pipeline"]["ref"] for r in mine])
            pipe["theta_s_ref"] = pref.tolist()
            pipe["seed_scatter"] = float(np.std(pref, ddof=1)) if len(mine) > 1 else math.nan
            for k in mine[0]["pipeline"]:
                if k == "ref":
                    continue
                th = np.array([r["pipeline"][k][0] for r in mine])
                err = th - pref
                rms = float(np.sqrt(np.mean(err**2))) if np.all(np.isfinite(err)) else math.nan
                pipe[k] = {"theta_s": th.tolist(), "error": err.tolist(), "rms_error": rms,
                           "error_over_scatter": _over(rms, pipe["seed_scatter"]),
                           "cpu_s_median": median([r["pipeline"][k][1] for r in mine])}
        out["piles"][key] = {
            "pipeline": pipe,
            "theta_s_ref": ref_a.tolist(), "theta_s_ref_euler": ref_e.tolist(),
            "reference_seeds_euler_differs": int(np.count_nonzero(ref_e != ref_a)),
            "seed_scatter": scatter, "seed_mean": float(np.mean(ref_a)), "runs": runs,
            "prep_settled": [r["prep_settled"] for r in mine]}
    return out


def drop_task(shape: str, dt: float, seed: int, dtheta: float, n_elements: int) -> dict[str, Any]:
    """One dropped pile prepared and tilted at (euler, dt): Theta_s, P_d, top height, costs."""
    # imported here like the engine in every benchmark: `repose --help` does not load numba
    from workflows.execution.tasks import structure_variables

    with cpu_timer() as t:
        pk = theta_packing(shape, "drop", seed, n_elements, dt, "euler")
    th, cpu, _ = theta_s(pk, "euler", dt, dtheta, 70.0)
    values, _ = structure_variables(pk)
    return {"shape": shape, "dt": dt, "seed": seed, "theta_s": th, "p_d": values.get("p_d"),
            "top_height": float(pk.info.top_height), "cpu_s": t["cpu"] + cpu}


def level_drop_statistics(dts: tuple[float, ...], seeds: int, shapes: tuple[str, ...],
                          dtheta: float, n_elements: int, workers: int,
                          log: Callable[[str], None]) -> dict[str, Any]:
    """Level 5: dropped piles prepared *and* tilted at each step are other random piles, so
    the whole case is compared as a distribution: mean and spread over seeds of Theta_s, P_d and
    the top height at each (euler) step, and the difference of the means in units of its
    standard error."""
    tasks = [(shape, dt, 1000 + seed, dtheta, n_elements) for shape in shapes for dt in dts
             for seed in range(seeds)]
    if workers > 1:
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(workers) as pool:
            done = list(pool.map(drop_task, *zip(*tasks, strict=True)))
    else:
        done = [drop_task(*t) for t in tasks]
    out: dict[str, Any] = {"dts": list(dts), "seeds": seeds, "dtheta": dtheta,
                           "n_elements": n_elements, "seed_offset": 1000, "shapes": {}}
    for shape in shapes:
        per: dict[str, Any] = {}
        for dt in dts:
            rows = [r for r in done if r["shape"] == shape and r["dt"] == dt]
            d: dict[str, Any] = {"cpu_s_median": median([r["cpu_s"] for r in rows])}
            for q in ("theta_s", "p_d", "top_height"):
                v = np.array([r[q] for r in rows], dtype=float)
                v = v[np.isfinite(v)]
                d[q] = {"mean": float(v.mean()), "std": float(v.std(ddof=1)), "n": int(v.size),
                        "values": v.tolist()}
            per[f"euler_{dt:g}"] = d
        ref = per[f"euler_{min(dts):g}"]
        for d in per.values():
            for q in ("theta_s", "p_d", "top_height"):
                a, b = d[q], ref[q]
                se = math.sqrt(a["std"] ** 2 / a["n"] + b["std"] ** 2 / b["n"])
                a["difference_from_smallest_dt"] = a["mean"] - b["mean"]
                a["difference_over_se"] = (a["mean"] - b["mean"]) / se if se > 0 else 0.0
        out["shapes"][shape] = per
        log(f"accuracy level 5 {shape}: " + ", ".join(
            f"{k}: theta {d['theta_s']['mean']:.2f}+-{d['theta_s']['std']:.2f}, p_d "
            f"{d['p_d']['mean']:.3f}" for k, d in per.items()))
    return out


# ----------------------------------------------------------------------------- summary
def fronts(res: dict[str, Any]) -> dict[str, list[str]]:
    """Per level and measure, the (integrator, dt) labels on the CPU-time / error front."""
    out: dict[str, list[str]] = {}
    c = res["collision"]["runs"]
    for key in ("restitution_error", "t_c_error"):
        out[f"collision_{key}"] = pareto_front(
            [(r["steps_per_time"], r[key], k) for k, r in c.items()])
    for shape, d in res["trajectory"]["settle"].items():
        out[f"settle_{shape}"] = pareto_front(
            [(r["cpu_s"], r["relative_error"], k) for k, r in d["runs"].items()])
    for shape, d in res["trajectory"]["collapse"].items():
        # the early window is the discretisation error; the full one is dominated by divergence
        out[f"collapse_{shape}_early"] = pareto_front(
            [(r["cpu_s"], r["relative_error_early"], k) for k, r in d["runs"].items()])
        out[f"collapse_{shape}_full"] = pareto_front(
            [(r["cpu_s"], r["relative_error"], k) for k, r in d["runs"].items()])
    for pile, d in res["theta"]["piles"].items():
        pts = [(r["cpu_s_median"], r["rms_error"], k) for k, r in d["runs"].items()
               if r["rms_error"] == r["rms_error"]]
        out[f"theta_{pile}"] = pareto_front(pts)
    return out


def choose_default(res: dict[str, Any], target: float = 0.25) -> dict[str, Any]:
    """The cheapest (integrator, dt) whose Theta_s error is below ``target`` x seed scatter for
    every pile (RMS over seeds), with its cost beside the others' (module docstring)."""
    piles = res["theta"]["piles"]
    labels = list(next(iter(piles.values()))["runs"])
    rows = []
    for lab in labels:
        ratios = [d["runs"][lab]["error_over_scatter"] for d in piles.values()]
        cost = sum(d["runs"][lab]["cpu_s_median"] for d in piles.values())
        ok = all(r is not None and r < target for r in ratios)
        rows.append({"label": lab, "cpu_s_all_piles": cost, "max_error_over_scatter":
                     max((r for r in ratios if r is not None), default=None), "meets": ok})
    rows.sort(key=lambda r: r["cpu_s_all_piles"])
    meets = [r for r in rows if r["meets"]]
    return {"target_error_over_scatter": target, "candidates": rows,
            "cheapest_meeting_target": meets[0]["label"] if meets else None}


def plot_work_precision(res: dict[str, Any], path: str | Path,
                        chosen: tuple[str, float] | None = None) -> None:
    """Work-precision diagram (matplotlib, Agg): one panel per level, error vs CPU time.

    A star marks the present default (DEFAULT), a red ring the ``chosen`` (integrator, dt).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import NullFormatter

    fig, grid = plt.subplots(2, 2, figsize=(13, 9.5))
    axes = grid.ravel()
    colors = {"euler": "tab:blue", "verlet": "tab:orange"}
    marks = {"monomer": "o", "dimer": "s"}

    def series(ax: Any, runs: dict[str, Any], xkey: str, ykey: str, label: str,
               marker: str = "o", ls: str = "-") -> None:
        for integ in INTEGRATORS:
            rs = sorted((r for r in runs.values() if r["integrator"] == integ),
                        key=lambda r: -r["dt"])
            x = [r[xkey] for r in rs]
            y = [max(r[ykey], 1e-16) if r[ykey] is not None else np.nan for r in rs]
            ax.plot(x, y, ls, marker=marker, color=colors[integ], label=f"{integ} {label}")
            for r, xi, yi in zip(rs, x, y, strict=True):
                if (integ, r["dt"]) == DEFAULT:
                    ax.plot([xi], [yi], marker="*", ms=16, color="k", zorder=5)
                if chosen is not None and (integ, r["dt"]) == chosen:
                    ax.plot([xi], [yi], marker="o", ms=15, mfc="none", mec="red", mew=2,
                            zorder=6)
                ax.annotate(f"{r['dt']:g}", (xi, yi), fontsize=6, xytext=(2, 2),
                            textcoords="offset points")

    c = res["collision"]["runs"]
    series(axes[0], c, "steps_per_time", "restitution_error", "restitution")
    series(axes[0], c, "steps_per_time", "t_c_error", "contact time", "^", "--")
    axes[0].set(title="1. pair collision vs analytic", xlabel="steps per time unit (1/dt)",
                ylabel="relative error (phase average)")
    for shape, d in res["trajectory"]["settle"].items():
        series(axes[1], d["runs"], "cpu_s", "relative_error", f"settle {shape}", marks[shape])
    for shape, d in res["trajectory"]["collapse"].items():
        series(axes[2], d["runs"], "cpu_s", "relative_error", f"collapse {shape}", marks[shape])
        series(axes[2], d["runs"], "cpu_s", "relative_error_early",
               f"collapse {shape}, t <= {d['t_early']:g}", marks[shape], ":")
    axes[1].set(title="2a. settling pile, positions at T", xlabel="CPU time per run [s]",
                ylabel="RMS position error / RMS displacement")
    axes[2].set(title="2b. collapse, V_x(t)", xlabel="CPU time per run [s]",
                ylabel="RMS V_x error / RMS V_x")
    ax = axes[3]
    floor = 0.1 * res["theta"]["dtheta"]
    for i, (pile, d) in enumerate(res["theta"]["piles"].items()):
        rs = d["runs"]
        for integ in INTEGRATORS:
            sel = sorted((r for r in rs.values() if r["integrator"] == integ),
                         key=lambda r: -r["dt"])
            x = [r["cpu_s_median"] for r in sel]
            y = [max(r["rms_error"], floor) if r["rms_error"] is not None else np.nan
                 for r in sel]
            ax.plot(x, y, "-", marker="osD^"[i % 4], color=colors[integ], alpha=0.8,
                    label=f"{integ} {pile}")
            for r, xi, yi in zip(sel, x, y, strict=True):
                if (integ, r["dt"]) == DEFAULT:
                    ax.plot([xi], [yi], marker="*", ms=16, color="k", zorder=5)
                if chosen is not None and (integ, r["dt"]) == chosen:
                    ax.plot([xi], [yi], marker="o", ms=15, mfc="none", mec="red", mew=2,
                            zorder=6)
        sc = d["seed_scatter"]
        if sc and math.isfinite(sc):
            ax.axhline(0.25 * sc, color=f"C{i + 2}", ls=":", lw=1.2,
                       label=f"scatter/4 {pile}")
    ax.axhline(res["theta"]["dtheta"], color="grey", ls="--", lw=1.2,
               label=f"tilt increment {res['theta']['dtheta']:g} deg (resolution)")
    ax.set(title=f"3. Theta_s vs the small-step value, RMS over seeds (0 drawn at {floor:g})",
           xlabel="CPU time per tilt [s]", ylabel="Theta_s error [degree]")
    if all(r["rms_error"] == 0 for d in res["theta"]["piles"].values()
           for r in d["runs"].values()):
        ax.text(0.03, 0.32, f"every error is 0 at the tilt increment {res['theta']['dtheta']:g}"
                " degree, i.e. below it (dashed)\n(dotted: a quarter of the seed scatter of each"
                " pile)",
                transform=ax.transAxes, fontsize=8)
    for ax in axes:
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.xaxis.set_minor_formatter(NullFormatter())
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=6)
    fig.suptitle("repose work-precision (star: present default euler dt = 0.01"
                 + (f"; red ring: chosen {chosen[0]} dt = {chosen[1]:g})" if chosen else ")"))
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


# ----------------------------------------------------------------------------- driver
def bench_accuracy(quick: bool = False, reps: int | None = None, seeds: int | None = None,
                   plot: str | None = None, levels: tuple[int, ...] = (1, 2, 3),
                   workers: int = 1, fine_piles: tuple[tuple[str, str], ...] = FINE_PILES,
                   log: Callable[[str], None] = log_stderr) -> dict[str, Any]:
    """Run the three levels; return every figure as a JSON-ready dict (module docstring)."""
    dts = QUICK_DTS if quick else DTS
    reps = reps or (1 if quick else 3)
    res: dict[str, Any] = {"command": "repose bench accuracy" + (" --quick" if quick else ""),
                           **provenance(), "dts": list(dts), "default": list(DEFAULT),
                           "cost": "process CPU time [s]"}
    t0 = time.perf_counter()
    if 1 in levels:
        res["collision"] = level_collision(dts, 8 if quick else 32, reps)
        log("accuracy level 1 done")
    if 2 in levels:
        res["trajectory"] = level_trajectory(
            dts, reps, 5.0 if quick else T_SETTLE, 10.0 if quick else T_COLLAPSE,
            0.000625 if quick else DT_REF_TRAJ, ("monomer",) if quick else tuple(SHAPES), log,
            5.0 if quick else T_EARLY)
    if 3 in levels:
        if quick:
            res["theta"] = level_theta(dts, seeds or 2, 1.0, 0.0025, (("monomer", "lattice"),),
                                       60, 45.0, log, workers, (0.02,))
        else:
            res["theta"] = level_theta(dts, seeds or 6, DTHETA, DT_REF_THETA, PILES,
                                       THETA_ELEMENTS, 70.0, log, workers, PIPELINE_DTS)
        ratio = {}
        for pile, d in res["theta"]["piles"].items():
            ratio[pile] = d["runs"][f"{DEFAULT[0]}_{DEFAULT[1]:g}"]["error_over_scatter"]
        res["theta_s_error_over_scatter"] = ratio
        res["theta_s_seed_scatter"] = {p: d["seed_scatter"] for p, d in
                                       res["theta"]["piles"].items()}
        res["choice"] = choose_default(res)
    if 4 in levels:
        res["theta_fine"] = level_theta(
            FINE_DTS, seeds or 4, FINE_DTHETA, DT_REF_THETA, fine_piles, THETA_ELEMENTS, 70.0,
            log, workers, (), ("euler",), False)
    if 5 in levels:
        res["drop_statistics"] = level_drop_statistics(
            (0.04, 0.01), seeds or 12, tuple(SHAPES), DTHETA, THETA_ELEMENTS, workers, log)
    if {1, 2, 3} <= set(levels):
        res["fronts"] = fronts(res)
        if plot:
            plot_work_precision(res, plot)
            res["plot"] = str(plot)
    res["seconds"] = time.perf_counter() - t0
    return res


def _degrees(values: list[float]) -> str:
    """A list of angles for a table cell, rounded to 0.01 degree."""
    return "[" + ", ".join(f"{v:.2f}".rstrip("0").rstrip(".") if v == v else "nan"
                           for v in values) + "]"


def format_report(res: dict[str, Any]) -> str:
    """Markdown tables of a bench_accuracy result."""
    lines = [f"# {res['command']}  (git {res['git_commit']}, engine {res['engine_digest']}"
             f"{', uncommitted engine changes' if res['engine_uncommitted_changes'] else ''})"]
    if "collision" in res:
        c = res["collision"]
        lines += ["", f"Level 1, pair collision (e = {c['restitution']:.4f}, t_c = "
                  f"{c['t_c']:.4f}; {c['phases']} phases):", "",
                  "| integrator | dt | e error | e error worst phase | t_c error | "
                  "CPU ms/collision |",
                  "|---|---|---|---|---|---|"]
        for r in c["runs"].values():
            lines.append(f"| {r['integrator']} | {r['dt']:g} | {r['restitution_error']:.2e} | "
                         f"{r['restitution_error_worst_phase']:.2e} | {r['t_c_error']:.2e} | "
                         f"{1e3 * r['cpu_s_per_collision']:.2f} |")
        lines.append("fitted orders: " + ", ".join(
            f"{k} {v:.2f}" for k, v in c["order"].items() if v is not None))
    if "trajectory" in res:
        tr = res["trajectory"]
        for part in ("settle", "collapse"):
            for shape, d in tr[part].items():
                err = "relative_error"
                early = part == "collapse"
                lines += ["", f"Level 2, {part} {shape} (ref verlet dt = {tr['dt_ref']:g}; its "
                          f"error estimate, ref vs 2 dt_ref: {d['reference_error_estimate']:.2e}"
                          + (f", early {d['reference_error_estimate_early']:.2e})" if early
                             else ")"), "",
                          "| integrator | dt | relative error |"
                          + (f" early (t <= {d['t_early']:g}) |" if early else "") + " CPU s |",
                          "|---|---|---|---|" + ("---|" if early else "")]
                for r in d["runs"].values():
                    lines.append(f"| {r['integrator']} | {r['dt']:g} | {r[err]:.2e} | "
                                 + (f"{r['relative_error_early']:.2e} | " if early else "")
                                 + f"{r['cpu_s']:.3f} |")
    if "theta" in res:
        th = res["theta"]
        for pile, d in th["piles"].items():
            lines += ["", f"Level 3, Theta_s {pile}: ref (verlet dt = {th['dt_ref']:g}) "
                      f"{_degrees(d['theta_s_ref'])}, scatter {d['seed_scatter']:.3g} deg, "
                      f"dtheta {th['dtheta']:g}", "",
                      "| integrator | dt | Theta_s per seed | RMS error | seeds differing | "
                      "error/scatter | CPU s (median) |", "|---|---|---|---|---|---|---|"]
            for r in d["runs"].values():
                eos = r["error_over_scatter"]
                lines.append(f"| {r['integrator']} | {r['dt']:g} | {_degrees(r['theta_s'])} | "
                             f"{r['rms_error']:.3g} | {r['seeds_differing']} | "
                             f"{'-' if eos is None else f'{eos:.3g}'} | "
                             f"{r['cpu_s_median']:.2f} |")
            pipe = d.get("pipeline") or {}
            if pipe:
                lines += ["", f"whole case (preparation and tilt at dt, euler) against both at "
                          f"the reference: ref {_degrees(pipe['theta_s_ref'])}, scatter "
                          f"{pipe['seed_scatter']:.3g}", "",
                          "| dt | Theta_s per seed | RMS error | error/scatter | CPU s |",
                          "|---|---|---|---|---|"]
                for k, r in pipe.items():
                    if not k.startswith("euler_"):
                        continue
                    eos = r["error_over_scatter"]
                    lines.append(f"| {k[6:]} | {_degrees(r['theta_s'])} | {r['rms_error']:.3g} | "
                                 f"{'-' if eos is None else f'{eos:.3g}'} | "
                                 f"{r['cpu_s_median']:.2f} |")
        lines += ["", "theta_s_error_over_scatter (euler 0.01): "
                  f"{res['theta_s_error_over_scatter']}",
                  f"cheapest meeting the target: {res['choice']['cheapest_meeting_target']}"]
    if "theta_fine" in res:
        th = res["theta_fine"]
        for pile, d in th["piles"].items():
            lines += ["", f"Level 4, Theta_s {pile}, increment {th['dtheta']:g} deg: ref "
                      f"(verlet dt = {th['dt_ref']:g}) {_degrees(d['theta_s_ref'])}, scatter "
                      f"{d['seed_scatter']:.3g} deg", "",
                      "| integrator | dt | Theta_s per seed | RMS error | error/scatter | CPU s |",
                      "|---|---|---|---|---|---|"]
            for r in d["runs"].values():
                eos = r["error_over_scatter"]
                lines.append(f"| {r['integrator']} | {r['dt']:g} | {_degrees(r['theta_s'])} | "
                             f"{r['rms_error']:.3g} | {'-' if eos is None else f'{eos:.3g}'} | "
                             f"{r['cpu_s_median']:.2f} |")
    if "drop_statistics" in res:
        ds = res["drop_statistics"]
        lines += ["", f"Level 5, dropped piles prepared and tilted at dt (euler), {ds['seeds']} "
                  "seeds each:", "", "| shape | dt | Theta_s mean +- std | (diff)/SE | P_d mean "
                  "+- std | (diff)/SE | top height mean | (diff)/SE | CPU s per case |",
                  "|---|---|---|---|---|---|---|---|---|"]
        for shape, per in ds["shapes"].items():
            for k, d in per.items():
                t, p, h = ({k2: (math.nan if v is None else v) for k2, v in d[q].items()}
                           for q in ("theta_s", "p_d", "top_height"))
                lines.append(f"| {shape} | {k[6:]} | {t['mean']:.2f} +- {t['std']:.2f} | "
                             f"{t['difference_over_se']:+.2f} | {p['mean']:.3f} +- {p['std']:.3f} "
                             f"| {p['difference_over_se']:+.2f} | {h['mean']:.3f} | "
                             f"{h['difference_over_se']:+.2f} | {d['cpu_s_median']:.2f} |")
    if "fronts" in res:
        lines += ["", "fronts: " + "; ".join(f"{k}: {', '.join(v)}" for k, v in
                                             res["fronts"].items())]
    return "\n".join(lines)




# ----------------------------------------------------------------------------- CLI


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The options of ``repose bench accuracy`` (registered by ``bench.cli``)."""
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--quick", action="store_true", help="tiny workloads (seconds)")
    p.add_argument("--reps", type=int, default=None, help="timing repeats (median; default 3)")
    p.add_argument("--seeds", type=int, default=None, help="seeds per pile (default 6)")
    p.add_argument("--level", type=int, action="append", choices=(1, 2, 3, 4, 5), default=None,
                   help="run only this level (repeatable; default 1, 2, 3; level 4: the "
                   "finer-increment Theta_s check of the dropped piles; level 5: dropped piles "
                   "prepared and tilted at dt = 0.04 vs 0.01 as distributions)")
    p.add_argument("--fine-piles", default=None, metavar="PILE,...",
                   help="level 4 piles (default monomer_drop,dimer_drop; any of "
                   + ", ".join(f"{a}_{b}" for a, b in PILES) + ")")
    p.add_argument("--workers", type=int, default=1,
                   help="processes for the Theta_s tilts (level 3; default 1)")
    p.add_argument("--plot", default=None, help="work-precision PNG (e.g. "
                   "benchmarks/work_precision.png)")
    p.add_argument("--out", default=None, help="also write the JSON object to this file")
    p.add_argument("--from-json", default=None, metavar="FILE",
                   help="run nothing: read a result written by --out, print its tables and draw "
                   "--plot from it")
    p.add_argument("--chosen", default=None, metavar="INTEGRATOR:DT",
                   help="ring this point in the plot (e.g. euler:0.04)")


def run(args: argparse.Namespace) -> int:
    """Entry point of ``repose bench accuracy``."""
    chosen = None
    if args.chosen:
        integ, _, dt = args.chosen.partition(":")
        chosen = (integ, float(dt))
    if args.from_json:
        res = json.loads(Path(args.from_json).read_text())
        for r in res.get("collision", {}).get("runs", {}).values():
            r.setdefault("steps_per_time", 1.0 / r["dt"])  # results written before it existed
        if all(k in res for k in ("collision", "trajectory", "theta")):
            res["fronts"] = fronts(res)
        if args.plot:
            plot_work_precision(res, args.plot, chosen)
        print(json.dumps(res) if args.json else format_report(res))
        return 0
    levels = tuple(sorted(set(args.level))) if args.level else (1, 2, 3)
    fine = FINE_PILES
    if args.fine_piles:
        names = {f"{a}_{b}": (a, b) for a, b in PILES}
        bad = [p for p in args.fine_piles.split(",") if p not in names]
        if bad:
            raise SystemExit(f"--fine-piles {args.fine_piles!r}: unknown {bad}; allowed: "
                             f"{', '.join(names)}")
        fine = tuple(names[p] for p in args.fine_piles.split(","))
    res = jsonable(bench_accuracy(args.quick, args.reps, args.seeds, args.plot, levels,
                                   args.workers, fine))
    parts = ["repose bench accuracy"] + (["--json"] if args.json else []) + (
        ["--quick"] if args.quick else [])
    for flag, v in (("--reps", args.reps), ("--seeds", args.seeds), ("--plot", args.plot),
                    ("--workers", args.workers if args.workers != 1 else None),
                    ("--fine-piles", args.fine_piles)):
        if v is not None:
            parts.append(f"{flag} {v}")
    parts += [f"--level {lv}" for lv in (args.level or [])]
    res["command"] = " ".join(parts)
    return emit(res, args.out, args.json, format_report)
