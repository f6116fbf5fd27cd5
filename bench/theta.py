"""`repose bench theta`: Θs by the athermal quasi-static tilt (``aqs``) against the reference.

The same prepared piles (shapes × preparations × seeds, the paper's 705 elements in a 20 × 36
box) are tilted twice, side by side in one run: by the reference protocol (dynamic quasi-static
steps of 0.5°, each relaxed by damped dynamics until rest or ``relax_max``, ``mode = "steps"``)
and by energy minimisation with bisection (``mode = "aqs"``, engine defaults). Per pile: both Θs,
both brackets, what moved (count, where) and the process CPU time of each tilt [s]; over all
piles:

- ``cost_ratio``: median over piles of reference tilt CPU-seconds / aqs tilt CPU-seconds;
- ``agreement_fraction``: piles whose Θs agree within the reference's increment (|ΔΘs| <= 0.5°,
  the resolution of the reference: its Θs is the first multiple of 0.5° at which it failed);
- ``max_disagreement_deg`` and the piles that disagree, with both tilt histories, for the write-up.

Piles are prepared once and kept in ``--cache`` (a netCDF file of ``Packing.to_arrays()`` per
pile, the store's packing format: ``workflows.execution.packings``, keyed by shape, preparation,
size and seed); each finished pile is appended to ``results.jsonl`` there, so an interrupted
run resumes. Nothing in the cache can run code when it is read (a pickle could: the cache was
pickles once, and a file planted in the folder, the current directory's ``runs/`` by default,
ran as the user); a cached file that does not read back as a packing is prepared again.
``--jobs 2`` runs piles in two processes: CPU times stay per tilt, but the machine must be
otherwise idle for them to mean anything (the load average is recorded at the start and the
end).

Other contact laws: ``--contact KEY=VALUE`` (repeatable) sets a field of ``engine.ContactParams``
for the preparation, both tilts and the checks, e.g. static friction (``--contact mu=0.3``,
``--contact plate_friction=stick --contact mu_p=0.2``: the frictional aqs against the damped
dynamics to true rest, which sticking contacts allow); its piles are cached apart (a folder of
the cache named by the settings). ``--detector surface`` reads Θs with the surface detector
(the studies' default) instead of the reference 'fraction' one.

Usage: ``repose bench theta [--seeds 5] [--shapes 1,2,3] [--preparations lattice,drop]
[--n-elements 705] [--jobs 1] [--cache DIR] [--contact KEY=VALUE ...] [--detector KIND]
[--json] [--out FILE]``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import numpy as np

if TYPE_CHECKING:  # the engine is imported where it runs: `repose --help` stays light
    from engine.preparation import Method

from .common import (
    DIAMETER,
    cpu_timer,
    emit,
    jsonable,
    log_stderr,
    median,
    provenance,
    reference_detector,
)

REFERENCE_STEP = 0.5  # [degree] the reference protocol's increment (and the agreement bound)
SHAPE_NAMES = {1: "monomer", 2: "dimer", 3: "trimer"}
# [time] damped dynamics of a disagreeing pile's checks: 8x the reference's relax_max (a
# dropped monomer pile held 1055 time units at the angle where it then failed)
CHECK_TIME = 4000.0


def _contact(contact: dict[str, Any]) -> Any:
    from engine import ContactParams

    return ContactParams(**contact)


def _tilt_detector(kind: str) -> Any:
    """The detector of both tilts: the reference ('fraction') or the surface one (its
    defaults), each stopping the tilt at its answer."""
    from engine import DetectorSettings

    return reference_detector() if kind == "fraction" else DetectorSettings(record_all=False)


def _packing(n: int, method: str, n_elements: int, seed: int, cache: Path,
             contact: dict[str, Any] | None = None) -> Any:
    """The prepared pile (from the cache, or prepared now and cached), and its CPU cost [s]."""
    from engine import Box, Packing, PrepareSettings, linear_nmer, prepare
    from workflows.execution.packings import load_packing, save_packing
    from workflows.execution.records import Record

    key = f"{SHAPE_NAMES.get(n, n)}_{method}_{n_elements}_{seed}"
    path = cache / "packings" / f"{key}.nc"
    if path.exists():
        try:
            rec = load_packing(path)
            return Packing.from_arrays(dict(rec.arrays or {})), float(rec.values["cpu_s"])
        except (OSError, ValueError, KeyError, TypeError) as e:  # not one of ours: made again
            log_stderr(f"bench theta: {path} is not a cached pile ({type(e).__name__}); "
                       "preparing it again")
    with cpu_timer() as t:
        settings = PrepareSettings(method=cast("Method", method), n_elements=n_elements)
        pk = prepare(Box(width=20.0, height=36.0), linear_nmer(n, DIAMETER),
                     _contact(contact or {}), settings=settings, seed=seed)
    path.parent.mkdir(parents=True, exist_ok=True)
    save_packing(path, Record(key, "stage", "ok", values={"cpu_s": t["cpu"]},
                              arrays=pk.to_arrays()))
    return pk, t["cpu"]


def _scalars(result: Any) -> dict[str, Any]:
    """The scalar fields of a TiltResult (every one, so new fields are recorded too)."""
    out = {}
    for f in dataclasses.fields(result):
        v = getattr(result, f.name)
        if not isinstance(v, np.ndarray):
            out[f.name] = v.item() if isinstance(v, np.generic) else v
    return out


def _history(result: Any) -> dict[str, list[float]]:
    return {f.name: np.asarray(getattr(result, f.name)).tolist()
            for f in dataclasses.fields(result) if f.name.startswith("history_")}


def dynamics_until_fired(before: Any, theta: float, duration: float,
                         contact_kw: dict[str, Any] | None = None) -> float:
    """Damped dynamics (the model's, RunParams defaults) of ``before`` held at ``theta``
    [degree]: the time [time] at which the reference detector fires on the displacement from
    ``before``, or NaN when it has not within ``duration`` [time] (checked every 5 time
    units, as the reference protocol checks)."""
    from engine import AvalancheDetector, RunParams, Simulation

    state = before.copy()
    state.gravity_angle = math.radians(theta)
    contact, run = _contact(contact_kw or {}), RunParams()
    sim = Simulation(state, contact, run)
    det = AvalancheDetector(reference_detector(), contact.radius, state.n_mobile)
    ref = state.pos[: state.n_mobile].copy()
    every = round(5.0 / run.dt)
    for k in range(1, int(duration / 5.0) + 1):
        sim.run(every)
        if det.displaced(state.pos, ref):
            return 5.0 * k
    return math.nan


def minimised_moves(before: Any, theta: float, contact_kw: dict[str, Any] | None = None) -> int:
    """Elements displaced beyond the detector's threshold when ``before`` is minimised at
    ``theta`` [degree] (is a state the reference protocol held a minimum?)."""
    from engine import AvalancheDetector, RunParams, Simulation, minimize

    state = before.copy()
    state.gravity_angle = math.radians(theta)
    contact = _contact(contact_kw or {})
    sim = Simulation(state, contact, RunParams())
    ref = state.pos[: state.n_mobile].copy()
    minimize(sim)
    det = AvalancheDetector(reference_detector(), contact.radius, state.n_mobile)
    det.displaced(state.pos, ref)
    return int(det.moved.sum())


def one_pile(n: int, method: str, n_elements: int, seed: int, cache: str,
             check_time: float, contact_kw: dict[str, Any] | None = None,
             detector: str = "fraction") -> dict[str, Any]:
    """Prepare (or load) one pile and tilt it by both protocols; the pile's record. Where the
    two disagree, the checks that say which is right (module docstring)."""
    from engine import AvalancheDetector, RunParams, TiltSettings, tilt_run

    pk, prep_cpu = _packing(n, method, n_elements, seed, Path(cache), contact_kw)
    contact, run = _contact(contact_kw or {}), RunParams()
    det = _tilt_detector(detector)
    rec: dict[str, Any] = {"shape": SHAPE_NAMES.get(n, str(n)), "aspect": n,
                           "preparation": method, "seed": seed,
                           "n_mobile": int(pk.state.n_mobile), "prep_cpu_s": prep_cpu,
                           "detector_elements": AvalancheDetector(
                               reference_detector(), contact.radius, pk.state.n_mobile).need}
    states = {}
    for label, settings in (("reference", TiltSettings(mode="steps", step=REFERENCE_STEP,
                                                       detector=det)),
                            ("aqs", TiltSettings(mode="aqs", detector=det))):
        with cpu_timer() as t:
            res, states[label] = tilt_run(pk, contact, run, settings)
        rec[label] = {"cpu_s": t["cpu"], "wall_s": t["wall"], **_scalars(res),
                      "history": _history(res)}
    ref, aqs = rec["reference"]["theta_s"], rec["aqs"]["theta_s"]
    rec["difference_deg"] = difference(ref, aqs)
    rec["cost_ratio"] = rec["reference"]["cpu_s"] / max(rec["aqs"]["cpu_s"], 1e-9)
    if not agrees(rec["difference_deg"]) and check_time > 0:
        a, r = rec["aqs"], rec["reference"]
        before_aqs, before_ref = states["aqs"].before, states["reference"].before
        rec["check"] = {
            "duration": check_time,
            # is the aqs bracket a property of the pile's dynamics, not of the minimiser?
            "aqs_stable_dynamics_fires_at": dynamics_until_fired(
                before_aqs, a["theta_stable"], check_time, contact_kw),
            "aqs_fail_dynamics_fires_at": dynamics_until_fired(
                before_aqs, a["theta_fail"], check_time, contact_kw),
            # was the last state the reference held a minimum at its angle?
            "reference_held_minimised_moves": minimised_moves(before_ref, r["theta_stable"],
                                                              contact_kw)
            if math.isfinite(r["theta_stable"]) else -1,
        }
    return rec


def difference(reference: float, aqs: float) -> float:
    """aqs - reference [degree]; 0 when neither found an avalanche below max_angle (they
    agree), NaN when only one did (they disagree by more than any bound)."""
    if math.isnan(reference) and math.isnan(aqs):
        return 0.0
    return aqs - reference if math.isfinite(reference) and math.isfinite(aqs) else math.nan


def agrees(d: float) -> bool:
    """Within the reference's resolution, one increment."""
    return math.isfinite(d) and abs(d) <= REFERENCE_STEP + 1e-9


def summarise(piles: list[dict[str, Any]]) -> dict[str, Any]:
    """The benchmark's figures over the piles (module docstring)."""
    diffs = [p["difference_deg"] for p in piles]
    # a pile where one protocol found an avalanche and the other did not disagrees
    agree = [agrees(d) for d in diffs]
    finite = [abs(d) for d in diffs if math.isfinite(d)]
    groups: dict[str, dict[str, Any]] = {}
    for p in piles:
        g = groups.setdefault(f"{p['shape']}/{p['preparation']}", {"piles": 0, "agree": 0,
                                                                 "ratios": [], "ref": [],
                                                                 "aqs": []})
        g["piles"] += 1
        g["agree"] += int(agrees(p["difference_deg"]))
        g["ratios"].append(p["cost_ratio"])
        g["ref"].append(p["reference"]["theta_s"])
        g["aqs"].append(p["aqs"]["theta_s"])
    per_group = {}
    for k, g in groups.items():
        ref_mean, ref_sd = _mean_sd(g["ref"])
        aqs_mean, aqs_sd = _mean_sd(g["aqs"])
        per_group[k] = {"piles": g["piles"], "agree": g["agree"],
                        "cost_ratio_median": median(g["ratios"]),
                        "theta_s_reference_mean": ref_mean, "theta_s_reference_sd": ref_sd,
                        "theta_s_aqs_mean": aqs_mean, "theta_s_aqs_sd": aqs_sd}
    return {
        "piles": len(piles),
        "cost_ratio": median([p["cost_ratio"] for p in piles]),
        "cost_ratio_total": (sum(p["reference"]["cpu_s"] for p in piles)
                             / max(sum(p["aqs"]["cpu_s"] for p in piles), 1e-9)),
        "reference_tilt_cpu_s_median": median([p["reference"]["cpu_s"] for p in piles]),
        "aqs_tilt_cpu_s_median": median([p["aqs"]["cpu_s"] for p in piles]),
        "agreement_fraction": sum(agree) / max(1, len(agree)),
        "max_disagreement_deg": max(finite) if finite else math.nan,
        "disagreements": [f"{p['shape']}/{p['preparation']}/seed {p['seed']}: reference "
                          f"{p['reference']['theta_s']:.2f}, aqs {p['aqs']['theta_s']:.2f}"
                          for p, ok in zip(piles, agree, strict=True) if not ok],
        "per_group": per_group,
    }


def settings_tag(contact: dict[str, Any], detector: str) -> str:
    """The cache folder of a contact law and detector ('' for the reference ones)."""
    parts = [f"{k}={contact[k]}" for k in sorted(contact)]
    if detector != "fraction":
        parts.append(f"detector={detector}")
    return ",".join(parts)


def bench_theta(seeds: int, shapes: list[int], preparations: list[str], n_elements: int,
                jobs: int, cache: Path, check_time: float = CHECK_TIME,
                contact: dict[str, Any] | None = None,
                detector: str = "fraction") -> dict[str, Any]:
    """Run (or resume) every pile; the figures and the per-pile records."""
    contact = contact or {}
    tag = settings_tag(contact, detector)
    if tag:
        cache = cache / tag
    cache.mkdir(parents=True, exist_ok=True)
    journal = cache / "results.jsonl"
    done: dict[tuple[str, str, int, int], dict[str, Any]] = {}
    if journal.exists():
        for line in journal.read_text().splitlines():
            if line.strip():
                r = json.loads(line)
                done[(r["shape"], r["preparation"], r["seed"], r["n_mobile_wanted"])] = r
    todo = [(n, m, s) for n in shapes for m in preparations for s in range(seeds)
            if (SHAPE_NAMES.get(n, str(n)), m, s, n_elements) not in done]
    prov = provenance()
    log_stderr(f"bench theta: {len(done)} piles from {journal}, {len(todo)} to run, "
               f"{jobs} process(es)")

    def record(r: dict[str, Any]) -> None:
        r["n_mobile_wanted"] = n_elements
        with open(journal, "a") as f:
            f.write(json.dumps(r) + "\n")  # NaN kept (Python's JSON): the journal is ours
        done[(r["shape"], r["preparation"], r["seed"], n_elements)] = r
        log_stderr(f"  {r['shape']}/{r['preparation']}/seed {r['seed']}: reference "
                   f"{r['reference']['theta_s']} ({r['reference']['cpu_s']:.1f} s), aqs "
                   f"{r['aqs']['theta_s']} ({r['aqs']['cpu_s']:.2f} s)")

    if jobs > 1 and todo:
        with ProcessPoolExecutor(max_workers=jobs) as ex:
            futs = [ex.submit(one_pile, n, m, n_elements, s, str(cache), check_time, contact,
                              detector)
                    for n, m, s in todo]
            for fut in futs:
                record(fut.result())
    else:
        for n, m, s in todo:
            record(one_pile(n, m, n_elements, s, str(cache), check_time, contact, detector))
    piles = [done[(SHAPE_NAMES.get(n, str(n)), m, s, n_elements)]
             for n in shapes for m in preparations for s in range(seeds)]
    load_end = list(os.getloadavg())
    return {"provenance": prov, "load_average_end_1_5_15": load_end,
            "n_elements": n_elements, "seeds": seeds, "reference_step_deg": REFERENCE_STEP,
            "contact": contact, "detector": detector,
            **summarise(piles), "per_pile": piles}


def _num(x: float | None, width: int) -> str:
    """x to 2 decimals, or '-' where JSON carries None (no value: NaN, nothing found)."""
    return f"{x:{width}.2f}" if x is not None and math.isfinite(x) else "-".rjust(width)


def _mean_sd(values: list[float]) -> tuple[float, float]:
    """Mean and sample sd of the finite values (NaN where there are too few)."""
    v = np.array([x for x in values if math.isfinite(x)])
    mean = float(v.mean()) if v.size else math.nan
    return mean, float(v.std(ddof=1)) if v.size > 1 else math.nan


def format_report(res: dict[str, Any]) -> str:
    lines = [f"bench theta: {res['piles']} piles of {res['n_elements']} elements "
             f"(load at start {res['provenance']['load_average_1_5_15'][0]:.2f}, "
             f"end {res['load_average_end_1_5_15'][0]:.2f})",
             f"  cost_ratio {res['cost_ratio']:.1f} (median over piles of reference / aqs tilt "
             f"CPU-s; totals {res['cost_ratio_total']:.1f}); reference "
             f"{res['reference_tilt_cpu_s_median']:.1f} s, aqs "
             f"{res['aqs_tilt_cpu_s_median']:.2f} s per tilt (medians)",
             f"  agreement_fraction {res['agreement_fraction']:.3f} (|dTheta_s| <= "
             f"{res['reference_step_deg']} deg), max_disagreement_deg "
             f"{_num(res['max_disagreement_deg'], 1)}",
             "  group               piles agree ratio  Theta_s ref        Theta_s aqs"]
    for k, g in res["per_group"].items():
        lines.append(f"  {k:<18} {g['piles']:>5} {g['agree']:>5} {g['cost_ratio_median']:>5.1f}"
                     f"  {_num(g['theta_s_reference_mean'], 6)} ± "
                     f"{_num(g['theta_s_reference_sd'], 5)}"
                     f"    {_num(g['theta_s_aqs_mean'], 6)} ± {_num(g['theta_s_aqs_sd'], 5)}")
    lines += [f"  disagrees: {d}" for d in res["disagreements"]]
    return "\n".join(lines)


def parse_contact(items: list[str]) -> dict[str, Any]:
    """``KEY=VALUE`` items as ContactParams fields: numbers, true/false, or names."""
    out: dict[str, Any] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise SystemExit(f"repose bench theta: --contact {item!r}; allowed: KEY=VALUE")
        low = value.lower()
        if low in ("true", "false"):
            out[key] = low == "true"
            continue
        try:
            out[key] = float(value)
        except ValueError:
            out[key] = value
    try:
        _contact(out)
    except TypeError:
        from engine import ContactParams

        names = ", ".join(f.name for f in dataclasses.fields(ContactParams))
        raise SystemExit(f"repose bench theta: --contact {items}; allowed keys: {names}"
                         ) from None
    except ValueError as e:  # ParameterError: the field, its value and what is allowed
        raise SystemExit(f"repose bench theta: --contact: {e}") from None
    return out



def add_arguments(p: argparse.ArgumentParser) -> None:
    """The options of ``repose bench theta`` (registered by ``bench.cli``)."""
    p.add_argument("--seeds", type=int, default=5, help="seeds per shape and preparation (5)")
    p.add_argument("--shapes", default="1,2,3", help="elements per grain, comma-separated")
    p.add_argument("--preparations", default="lattice,drop", help="comma-separated")
    p.add_argument("--n-elements", type=int, default=705, help="mobile elements (705)")
    p.add_argument("--jobs", type=int, default=1, help="processes (1)")
    p.add_argument("--check-time", type=float, default=CHECK_TIME,
                   help=f"dynamics of a disagreement's checks [time] ({CHECK_TIME:g}; 0: none)")
    p.add_argument("--cache", default="runs/bench_theta", help="prepared piles and the journal")
    p.add_argument("--contact", action="append", default=[], metavar="KEY=VALUE",
                   help="a field of engine.ContactParams (repeatable), e.g. mu=0.3")
    p.add_argument("--detector", choices=("fraction", "surface"), default="fraction",
                   help="the detector of both tilts (fraction: the reference)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--out", default=None, help="also write the JSON object to this file")


def run(args: argparse.Namespace) -> int:
    """Entry point of ``repose bench theta``."""
    shapes = [int(s) for s in args.shapes.split(",") if s]
    preps = [s for s in args.preparations.split(",") if s]
    contact = parse_contact(args.contact)
    res = jsonable(bench_theta(args.seeds, shapes, preps, args.n_elements, args.jobs,
                               Path(args.cache), args.check_time, contact, args.detector))
    res["command"] = (f"repose bench theta --seeds {args.seeds} --shapes {args.shapes} "
                      f"--preparations {args.preparations} --n-elements {args.n_elements} "
                      f"--jobs {args.jobs} --check-time {args.check_time:g}"
                      + "".join(f" --contact {c}" for c in args.contact)
                      + f" --detector {args.detector}")
    return emit(res, args.out, args.json, format_report)
