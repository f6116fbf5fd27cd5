"""`repose bench skips`: each skip of SPEC §5 measured against the same run without it.

For every skip: the CPU time with the skip and without it, measured side by side (runs
interleaved, medians over ``reps``), the speed-up, and a check that the result is unchanged.

- ``rebuild``: the neighbour list is rebuilt only when an element moved skin/2 (default skin) vs
  a skin of 1e-9, which rebuilds after every step in which anything moved; rebuilds per 1000
  steps counted, on a settled pile (150 monomers) and a collapsing one (100 monomers); the
  result: the largest position difference after the run (summation order only).
- ``rotation``: monomers skip the rigid-body work (no reduction, no rotation). The engine has no
  switch for that: a grain of one element always takes the point path of the kernels, so a
  "1-element clump" is a monomer by construction. What can be turned off is the all-monomer
  loop the kernels pick when every grain is one element: the same monomer scene plus one dimer
  resting 1000 away (touching nothing) runs the general per-grain loop; the result: the
  monomers' positions are identical. Also shown, labelled indicative (not the same scene): CPU
  time per element-step of the settled monomer pile beside the dimer pile of the same size.
- ``tilt_stop``: a quasi-static tilt stops at its avalanche vs the same tilt run to max_angle
  (a detector that cannot fire: displacement threshold 1e9 r_g). The result: the history rows
  before the avalanche step (angle, kinetic energy, fraction moving) are identical.
- ``settle_stop``: preparation stops at rest (the rest criterion held for ``hold``) vs a
  fixed-length relaxation of ``FIXED_SETTLE`` time units (a criterion that cannot hold). The
  result: the largest position difference between the two packings and Theta_s of both.
- ``packing_reuse``: the study runner prepares each stage once and runs every case of the stage
  on it (``cases.run_stage`` + ``cases.run_case``) vs a preparation per case. A tilt study of
  6 cases in 2 stages (detector displacement x seed), lattice and dropped piles. The result:
  fresh and shared packings are bit-identical and so are the cases' Theta_s.
- ``structure``: the Delaunay analysis runs only when the study asks for it (outputs.structure)
  vs always; same study, ``run_case`` with and without it. The result: Theta_s unchanged.

Usage: ``repose bench skips [--json] [--quick] [--reps N] [--out FILE]``.
"""

from __future__ import annotations

import argparse
import math
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from .common import (
    cpu_timer,
    emit,
    jsonable,
    log_stderr,
    median,
    provenance,
    reference_detector,
    scene_packing,
)

TINY_SKIN = 1e-9  # [length]
FIXED_SETTLE = 2000.0  # [time]: fixed-length relaxation, above every settle time measured here


def _same(a: float, b: float) -> bool:
    """Equal, or both NaN (no avalanche below max_angle in both)."""
    return bool(a == b or (a != a and b != b))


def _state_run(state0: Any, steps: int, run_kw: dict[str, Any]) -> tuple[float, Any, Any]:
    """(CPU seconds, final state, counters) of ``steps`` steps of a copy of state0."""
    from engine import ContactParams, RunParams, Simulation

    sim = Simulation(state0.copy(), ContactParams(), RunParams(**run_kw))
    r0 = sim.counters.rebuilds
    with cpu_timer() as t:
        sim.run(steps)
    sim.counters.rebuilds -= r0
    return t["cpu"], sim.state, sim.counters


def _collapse_start() -> Any:
    """A state of 100 monomers whose right wall has just moved from 6 to 30 (flowing scene)."""
    from engine import Box, ContactParams, PrepareSettings, RunParams, linear_nmer, prepare
    from engine.scene import RIGHT

    pk = prepare(Box(width=30.0, height=20.0, inner_width=6.0), linear_nmer(1, 0.8),
                 ContactParams(), RunParams(), PrepareSettings(method="lattice", n_elements=100),
                 seed=0)
    st = pk.state.copy()
    st.pos[np.flatnonzero(st.wall_id == RIGHT) + st.n_mobile, 0] = 30.0
    return st


def skip_rebuild(steps: int, reps: int) -> dict[str, Any]:
    """Neighbour list rebuilt when needed (default skin) vs (almost) every step (skin 1e-9)."""
    from engine import RunParams

    scenes = {"settled_150_monomers": scene_packing(1, "lattice", 150, (10.0, 16.0)).state,
              "collapse_100_monomers": _collapse_start()}
    out: dict[str, Any] = {}
    for name, st0 in scenes.items():
        for kw in ({}, {"skin": TINY_SKIN}):  # warm up both paths
            _state_run(st0, 10, kw)
        on, off = [], []
        for _ in range(reps):
            on.append(_state_run(st0, steps, {}))
            off.append(_state_run(st0, steps, {"skin": TINY_SKIN}))
        d = float(np.max(np.abs(on[0][1].pos - off[0][1].pos)))
        t_on = median([r[0] for r in on])
        t_off = median([r[0] for r in off])
        out[name] = {
            "steps": steps, "n_mobile": int(st0.n_mobile),
            "cpu_s_skip": t_on, "cpu_s_no_skip": t_off, "speedup": t_off / t_on,
            "rebuilds_per_1000_skip": 1000.0 * on[0][2].rebuilds / steps,
            "rebuilds_per_1000_no_skip": 1000.0 * off[0][2].rebuilds / steps,
            "max_position_difference": d,
            "bit_identical": bool(np.array_equal(on[0][1].pos, off[0][1].pos)),
            "skin_skip": RunParams().skin, "skin_no_skip": TINY_SKIN}
    return out


def with_distant_dimer(state: Any) -> Any:
    """The same monomer state plus one dimer resting on four lining elements 1000 above it.

    Above the open top, not beside the box: an element beyond a side wall is outside the box,
    which stops a run as unstable ('escaped'). The dimer touches nothing of the scene, so the
    monomers' motion is the same; but the scene is
    no longer all single elements, which sends every grain through the general per-grain loop
    (branch on grain size) instead of the all-monomer loop the kernels pick by themselves.
    """
    from engine import build_state, linear_nmer

    n = state.n_mobile
    if state.n_grain != n:
        raise ValueError("with_distant_dimer: the scene must be all monomers")
    mono, dimer = linear_nmer(1, 0.8), linear_nmer(2, 0.8)
    y0 = float(np.sqrt(0.8**2 - 0.4**2))  # resting in the pockets of a lining at spacing 0.8
    far = np.array([[4.0 + 0.8 * k, 1000.0] for k in range(4)])
    walls = np.concatenate([state.pos[n:], far])
    wall_id = np.concatenate([state.wall_id, np.zeros(4, dtype=np.int64)])
    coms = np.concatenate([state.com, [[5.2, 1000.0 + y0]]])
    st = build_state([mono] * n + [dimer], coms, np.zeros(n + 1), walls, wall_id, 1.0, 0.4,
                     state.planes)
    for name in ("com_vel", "acc"):
        getattr(st, name)[:n] = getattr(state, name)
    st.vel[:n] = state.vel[:n]
    st.pos[:n] = state.pos[:n]
    st.time, st.step, st.gravity_angle = state.time, state.step, state.gravity_angle
    return st


def skip_rotation(steps: int, reps: int) -> dict[str, Any]:
    """Monomer-only scenes (module docstring): all-monomer loop vs the general per-grain loop,
    and the monomer and dimer piles side by side (indicative)."""
    mono = scene_packing(1, "lattice", 150, (10.0, 16.0)).state
    dimer = scene_packing(2, "lattice", 150, (10.0, 16.0)).state
    scenes = {"settled_150_monomers": mono, "collapse_100_monomers": _collapse_start()}
    out: dict[str, Any] = {"switch": None, "steps": steps, "note": (
        "no switch for the rotational work itself: a one-element grain always takes the point "
        "path (no reduction, no rotation), so a 1-element clump is a monomer by construction. "
        "What can be turned off is the all-monomer loop the kernels choose when every grain is "
        "a single element: adding one dimer far from the scene (touching nothing) forces the "
        "general per-grain loop with the same monomer motion.")}
    for name, st0 in scenes.items():
        st1 = with_distant_dimer(st0)
        for st in (st0, st1):
            _state_run(st, 10, {})
        on, off = [], []
        for _ in range(reps):
            on.append(_state_run(st0, steps, {}))
            off.append(_state_run(st1, steps, {}))
        n = st0.n_mobile
        d = float(np.max(np.abs(on[0][1].pos[:n] - off[0][1].pos[:n])))
        out[name] = {"cpu_s_skip": median([r[0] for r in on]),
                     "cpu_s_no_skip": median([r[0] for r in off]),
                     "speedup": median([r[0] for r in off]) / median([r[0] for r in on]),
                     "max_position_difference": d,
                     "bit_identical": bool(np.array_equal(on[0][1].pos[:n], off[0][1].pos[:n]))}
    for st in (mono, dimer):
        _state_run(st, 10, {})
    tm, td = [], []
    for _ in range(reps):
        tm.append(_state_run(mono, steps, {})[0])
        td.append(_state_run(dimer, steps, {})[0])
    ns_m = 1e9 * median(tm) / (steps * mono.n_mobile)
    ns_d = 1e9 * median(td) / (steps * dimer.n_mobile)
    out.update(ns_per_element_step_monomer=ns_m, ns_per_element_step_dimer=ns_d,
               dimer_over_monomer=ns_d / ns_m)
    return out


def skip_tilt_stop(reps: int, dtheta: float, max_angle: float) -> dict[str, Any]:
    """Tilt stopping at the avalanche vs running to max_angle with a detector that never fires."""
    from engine import ContactParams, RunParams, TiltSettings, tilt

    pk = scene_packing(1, "lattice", 150, (10.0, 16.0))
    on_s = TiltSettings(mode="steps", step=dtheta, max_angle=max_angle,
                        detector=reference_detector())
    off_s = TiltSettings(mode="steps", step=dtheta, max_angle=max_angle,
                         detector=reference_detector(displacement=1e9))
    t_on, t_off = [], []
    r_on = r_off = None
    for _ in range(reps):
        with cpu_timer() as t:
            r_on = tilt(pk, ContactParams(), RunParams(), on_s)
        t_on.append(t["cpu"])
        with cpu_timer() as t:
            r_off = tilt(pk, ContactParams(), RunParams(), off_s)
        t_off.append(t["cpu"])
    assert r_on is not None and r_off is not None
    k = len(r_on.history_theta) - 1  # rows before the avalanche step
    same = all(np.array_equal(getattr(r_on, f)[:k], getattr(r_off, f)[:k])
               for f in ("history_theta", "history_ke", "history_moving"))
    return {"dtheta": dtheta, "max_angle": max_angle, "theta_s": r_on.theta_s,
            "steps_skip": r_on.tilt_steps, "steps_no_skip": r_off.tilt_steps,
            "cpu_s_skip": median(t_on), "cpu_s_no_skip": median(t_off),
            "speedup": median(t_off) / median(t_on),
            "history_rows_compared": k, "history_identical_before_avalanche": bool(same),
            "no_skip_reason": r_off.reason}


def skip_settle_stop(reps: int) -> dict[str, Any]:
    """Preparation stopping at rest vs a fixed FIXED_SETTLE relaxation, lattice piles."""
    from engine import (
        Box,
        ContactParams,
        PrepareSettings,
        RunParams,
        TiltSettings,
        linear_nmer,
        prepare,
        tilt,
    )

    out: dict[str, Any] = {}
    box = Box(width=10.0, height=16.0)
    for shape, n in (("monomer", 1), ("dimer", 2)):
        # the skip measured is the dynamics' stop at rest (not the minimised lattice)
        on_set = PrepareSettings(method="lattice", n_elements=150, lattice_relax="dynamics")
        off_set = PrepareSettings(method="lattice", n_elements=150, rest_vmax=1e-300,
                                  rest_ke=1e-300, max_time=FIXED_SETTLE,
                                  check_every=FIXED_SETTLE, lattice_relax="dynamics")
        t_on, t_off = [], []
        p_on = p_off = None
        for _ in range(reps):
            with cpu_timer() as t:
                p_on = prepare(box, linear_nmer(n, 0.8), ContactParams(), RunParams(), on_set)
            t_on.append(t["cpu"])
            with cpu_timer() as t:
                p_off = prepare(box, linear_nmer(n, 0.8), ContactParams(), RunParams(), off_set)
            t_off.append(t["cpu"])
        assert p_on is not None and p_off is not None
        m = p_on.state.n_mobile
        d = float(np.max(np.hypot(*(p_on.state.pos[:m] - p_off.state.pos[:m]).T)))
        ts = TiltSettings(mode="steps", step=0.5, detector=reference_detector())
        th_on = tilt(p_on, settings=ts).theta_s
        th_off = tilt(p_off, settings=ts).theta_s
        out[shape] = {"settle_time_skip": p_on.info.prep_time,
                      "settle_time_no_skip": p_off.info.prep_time,
                      "cpu_s_skip": median(t_on), "cpu_s_no_skip": median(t_off),
                      "speedup": median(t_off) / median(t_on),
                      "max_position_difference": d,
                      "theta_s_skip": th_on, "theta_s_no_skip": th_off,
                      "max_speed_skip": p_on.info.max_speed,
                      "max_speed_no_skip": p_off.info.max_speed}
    return out


STUDY = """
[study]
name = "skips"
protocol = "tilt"
[scene]
width = 10.0
height = 16.0
n_elements = {n}
preparation = "{preparation}"
[model]
dt = 0.01
[protocol]
mode = "steps"
step = 0.5
[protocol.detector]
kind = "fraction"
record_all = false
[outputs]
structure = {structure}
[grid]
seed = 2
"protocol.detector.displacement" = [0.25, 0.5, 1.0]
"""


def _load(text: str) -> Any:
    # the pipeline (engine, numba) is imported where it is used: `repose --help` stays fast
    from workflows.study.loader import load_study

    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "skips.toml"
        p.write_text(text, encoding="utf-8")
        return load_study(p, [])


def skip_packing_reuse(n: int, reps: int, preparation: str = "lattice") -> dict[str, Any]:
    """Shared stages vs a preparation per case, through ``execution.tasks`` (module docstring).

    Per repeat, case by case and interleaved: with the skip, the case's stage is prepared only
    if no earlier case of the repeat prepared it; without, it is prepared for the case.
    """
    from workflows.execution.tasks import run_case, run_stage  # as in _load

    study = _load(STUDY.format(n=n, structure="false", preparation=preparation))
    cases = list(study.cases)
    c0 = cases[0]  # warm up (imports, kernels) outside the timings
    run_case(c0.spec, c0.case_id, run_stage(c0.spec, c0.stage_id))
    on_tot, off_tot, prep_t, case_t = [], [], [], []
    same_pack, same_theta = True, True
    theta_on: dict[str, float] = {}
    n_stages = 0
    for _ in range(reps):
        stages: dict[str, Any] = {}
        on = off = 0.0
        for c in cases:
            with cpu_timer() as t:
                if c.stage_id not in stages:
                    with cpu_timer() as tp:
                        stages[c.stage_id] = run_stage(c.spec, c.stage_id)
                    prep_t.append(tp["cpu"])
                with cpu_timer() as tc:
                    rec = run_case(c.spec, c.case_id, stages[c.stage_id])
                case_t.append(tc["cpu"])
            on += t["cpu"]
            theta_on[c.case_id] = rec.values.get("theta_s", math.nan)
            with cpu_timer() as t:
                st = run_stage(c.spec, c.stage_id)
                rec = run_case(c.spec, c.case_id, st)
            off += t["cpu"]
            shared = stages[c.stage_id].arrays or {}
            fresh = st.arrays or {}
            same_pack &= shared.keys() == fresh.keys() and all(
                np.array_equal(np.asarray(shared[k]), np.asarray(fresh[k])) for k in shared
                if not k.endswith("wall_time"))
            same_theta &= _same(rec.values.get("theta_s", math.nan), theta_on[c.case_id])
        on_tot.append(on)
        off_tot.append(off)
        n_stages = len(stages)
    return {"cases": len(cases), "stages": n_stages, "n_elements": n, "reps": reps,
            "preparation": preparation,
            "cpu_s_skip": median(on_tot), "cpu_s_no_skip": median(off_tot),
            "speedup": median(off_tot) / median(on_tot),
            "cpu_s_preparation_per_stage": median(prep_t),
            "cpu_s_protocol_per_case": median(case_t),
            "expected_speedup": (len(cases) * (median(prep_t) + median(case_t)))
            / (n_stages * median(prep_t) + len(cases) * median(case_t)),
            "packings_bit_identical": bool(same_pack), "theta_s_identical": bool(same_theta),
            "theta_s": list(theta_on.values())}


def skip_structure(n: int, reps: int) -> dict[str, Any]:
    """Delaunay analysis only when asked (outputs.structure) vs always."""
    from workflows.execution.tasks import run_case, run_stage  # as in _load

    s_off = _load(STUDY.format(n=n, structure="false", preparation="lattice"))
    s_on = _load(STUDY.format(n=n, structure="true", preparation="lattice"))
    c_off, c_on = s_off.cases[0], s_on.cases[0]
    stage = run_stage(c_off.spec, c_off.stage_id)
    t_on, t_off = [], []
    r_on = r_off = None
    for k in range(reps + 1):  # the first pair warms up (imports, caches) and is not counted
        with cpu_timer() as t1:
            r_off = run_case(c_off.spec, c_off.case_id, stage)
        with cpu_timer() as t2:
            r_on = run_case(c_on.spec, c_on.case_id, stage)
        if k:
            t_on.append(t1["cpu"])
            t_off.append(t2["cpu"])
    assert r_on is not None and r_off is not None
    return {"cpu_s_skip": median(t_on), "cpu_s_no_skip": median(t_off),
            "speedup": median(t_off) / median(t_on),
            "structure_cpu_s": median(t_off) - median(t_on),
            "theta_s_identical": _same(r_off.values.get("theta_s", math.nan),
                                       r_on.values.get("theta_s", math.nan)),
            "p_d": r_on.values.get("p_d")}


def bench_skips(quick: bool = False, reps: int | None = None,
                log: Callable[[str], None] = log_stderr) -> dict[str, Any]:
    """Run every skip measurement; return a JSON-ready dict (module docstring)."""
    reps = reps or (1 if quick else 3)
    res: dict[str, Any] = {"command": "repose bench skips" + (" --quick" if quick else ""),
                           **provenance(), "reps": reps, "cost": "process CPU time [s]"}
    t0 = time.perf_counter()
    res["rebuild"] = skip_rebuild(2000 if quick else 100_000, reps)
    log("skips: rebuild done")
    res["rotation"] = skip_rotation(2000 if quick else 100_000, reps)
    log("skips: rotation done")
    res["tilt_stop"] = skip_tilt_stop(reps, 1.0 if quick else 0.5, 40.0 if quick else 60.0)
    log("skips: tilt_stop done")
    if not quick:
        res["settle_stop"] = skip_settle_stop(reps)
        log("skips: settle_stop done")
    res["packing_reuse"] = skip_packing_reuse(40 if quick else 150, reps)
    if not quick:
        res["packing_reuse_drop"] = skip_packing_reuse(150, reps, "drop")
    log("skips: packing_reuse done")
    res["structure"] = skip_structure(40 if quick else 150, reps)
    res["seconds"] = time.perf_counter() - t0
    return res


def format_report(res: dict[str, Any]) -> str:
    """Markdown table of a bench_skips result."""
    rows = ["| skip | scene | CPU s with skip | CPU s without | speed-up | result unchanged |",
            "|---|---|---|---|---|---|"]
    for name, d in res["rebuild"].items():
        rows.append(f"| rebuild when needed, skin {d['skin_skip']:g} vs {d['skin_no_skip']:g} "
                    f"(rebuilds/1000 steps {d['rebuilds_per_1000_skip']:.2f} vs "
                    f"{d['rebuilds_per_1000_no_skip']:.0f}) | {name}, {d['steps']} steps | "
                    f"{d['cpu_s_skip']:.3f} | {d['cpu_s_no_skip']:.3f} | {d['speedup']:.2f} | "
                    f"max dpos {d['max_position_difference']:.1e} |")
    r = res["rotation"]
    for name in ("settled_150_monomers", "collapse_100_monomers"):
        if name in r:
            d = r[name]
            rows.append(f"| all-monomer loop (vs general loop: + 1 distant dimer) | {name}, "
                        f"{r['steps']} steps | {d['cpu_s_skip']:.3f} | {d['cpu_s_no_skip']:.3f} "
                        f"| {d['speedup']:.2f} | max dpos {d['max_position_difference']:.1e} |")
    rows.append(f"| (indicative) monomers vs dimers, ns/el-step, no switch | 150 elements, "
                f"settled | {r['ns_per_element_step_monomer']:.1f} | "
                f"{r['ns_per_element_step_dimer']:.1f} | ({r['dimer_over_monomer']:.2f}) | n/a |")
    t = res["tilt_stop"]
    rows.append(f"| tilt stops at avalanche (Theta_s {t['theta_s']:g}) | 150 monomers, "
                f"steps {t['dtheta']:g} deg to {t['max_angle']:g} | {t['cpu_s_skip']:.2f} | "
                f"{t['cpu_s_no_skip']:.2f} | {t['speedup']:.2f} | history identical: "
                f"{t['history_identical_before_avalanche']} |")
    for shape, d in res.get("settle_stop", {}).items():
        rows.append(f"| settling stops at rest ({d['settle_time_skip']:g} vs "
                    f"{d['settle_time_no_skip']:g} time) | 150 {shape}s lattice | "
                    f"{d['cpu_s_skip']:.2f} | {d['cpu_s_no_skip']:.2f} | {d['speedup']:.2f} | "
                    f"max dpos {d['max_position_difference']:.1e}, Theta_s "
                    f"{d['theta_s_skip']:g} vs {d['theta_s_no_skip']:g} |")
    for key in ("packing_reuse", "packing_reuse_drop"):
        if key not in res:
            continue
        p = res[key]
        rows.append(f"| packing reused by the cases of a stage | {p['cases']} cases, "
                    f"{p['stages']} stages, {p['n_elements']} el., {p.get('preparation', '')} | "
                    f"{p['cpu_s_skip']:.2f} | {p['cpu_s_no_skip']:.2f} | {p['speedup']:.2f} | "
                    f"packings identical {p['packings_bit_identical']}, Theta_s identical "
                    f"{p['theta_s_identical']} |")
    s = res["structure"]
    rows.append(f"| Delaunay only when asked | one case | {s['cpu_s_skip']:.2f} | "
                f"{s['cpu_s_no_skip']:.2f} | {s['speedup']:.2f} | Theta_s identical "
                f"{s['theta_s_identical']} |")
    head = (f"# {res['command']}  (git {res['git_commit']}, engine {res['engine_digest']}"
            f"{', uncommitted engine changes' if res['engine_uncommitted_changes'] else ''})")
    return "\n".join([head, "", *rows])



def add_arguments(p: argparse.ArgumentParser) -> None:
    """The options of ``repose bench skips`` (registered by ``bench.cli``)."""
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--quick", action="store_true", help="tiny workloads (seconds)")
    p.add_argument("--reps", type=int, default=None, help="timing repeats (median; default 3)")
    p.add_argument("--out", default=None, help="also write the JSON object to this file")


def run(args: argparse.Namespace) -> int:
    """Entry point of ``repose bench skips``."""
    res = jsonable(bench_skips(args.quick, args.reps))
    res["command"] = " ".join(["repose bench skips"] + (["--json"] if args.json else [])
                              + (["--quick"] if args.quick else [])
                              + ([f"--reps {args.reps}"] if args.reps else []))
    return emit(res, args.out, args.json, format_report)
