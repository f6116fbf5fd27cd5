"""`repose bench minimizer`: what the 'aqs' tilt of Table I's piles costs, three ways.

Table I's piles (705 elements in the 20 × 36 box, monomers, dimers and trimers, placed on the
lattice and dropped, ``--seeds`` seeds; prepared once and cached as ``repose bench theta``
caches them) are tilted by ``mode = "aqs"`` with the default surface detector, side by side in
one run:

- ``fire_all``: FIRE with ``record_all = true`` (the tilt goes on after Θs until the 'fraction'
  detector has fired too: the default before issue 21);
- ``fire``: FIRE, the tilt stopping at Θs (``record_all = false``);
- ``lbfgs``: L-BFGS (``MinimizeSettings(method="lbfgs")``, kernels section 9), stopping at Θs.

Per pile: Θs of each, the force evaluations, minimisations and the process CPU time of each tilt
[s]. Over all piles: ``record_all`` (the cost of fire_all over fire's: median over piles and of
the totals, CPU and force evaluations), whether the
surface Θs is the same with and without ``record_all`` (it need not be: with it, a coarse
increment that fires the 'fraction' detector alone is halved, so the path differs), and
``lbfgs``: the fraction of piles whose Θs agrees with FIRE's within the aqs bracket
(``bisection_tolerance``, 0.1°), the largest difference and the cost of fire over lbfgs's
(median over piles and of the totals). Every variant is compiled on a small pile first. A
minimiser finds "the same Θs" on a pile when |ΔΘs| <= the bracket (or neither finds one by
max_angle).

CPU times are per tilt in one process; the load average at the start and the end is recorded
(on a loaded machine CPU time is inflated much less than wall time, but not at all times equally:
the three tilts of a pile run back to back, so their ratio is the figure to read). Force
evaluations, the machine-independent measure, are recorded beside them.

Usage: ``repose bench minimizer [--seeds 5] [--shapes 1,2,3] [--preparations lattice,drop]
[--cache DIR] [--variants fire_all,fire,lbfgs] [--json] [--out FILE]``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
from pathlib import Path
from typing import Any

from .common import cpu_timer, emit, jsonable, log_stderr, median, provenance
from .theta import SHAPE_NAMES, _packing

N_ELEMENTS = 705
VARIANTS = ("fire_all", "fire", "lbfgs")
BRACKET = 0.1  # [degree] TiltSettings.bisection_tolerance: the agreement bound


def tilt_settings(variant: str) -> Any:
    """The TiltSettings of a variant (module docstring)."""
    from engine import DetectorSettings, MinimizeSettings, TiltSettings

    if variant == "fire_all":
        return TiltSettings(mode="aqs", detector=DetectorSettings(record_all=True))
    return TiltSettings(mode="aqs", detector=DetectorSettings(record_all=False),
                        minimize=MinimizeSettings(method="lbfgs" if variant == "lbfgs"
                                                  else "fire"))


def warm_up(variants: tuple[str, ...]) -> None:
    """Compile every variant's kernels on a small pile, so no pile's CPU time holds a compile."""
    from engine import Box, PrepareSettings, linear_nmer, prepare, tilt

    pk = prepare(Box(width=8.0, height=14.0), linear_nmer(2, 0.8),
                 settings=PrepareSettings(method="lattice", n_elements=100), seed=0)
    for v in variants:
        tilt(pk, settings=tilt_settings(v))


def one_pile(n: int, method: str, seed: int, cache: str, variants: tuple[str, ...]
             ) -> dict[str, Any]:
    """Tilt one pile by every variant; its record."""
    from engine import ContactParams, RunParams, tilt

    pk, prep_cpu = _packing(n, method, N_ELEMENTS, seed, Path(cache))
    rec: dict[str, Any] = {"shape": SHAPE_NAMES.get(n, str(n)), "preparation": method,
                           "seed": seed, "prep_cpu_s": prep_cpu}
    for v in variants:
        with cpu_timer() as t:
            res = tilt(pk, ContactParams(), RunParams(), tilt_settings(v))
        rec[v] = {"cpu_s": t["cpu"], "wall_s": t["wall"], "theta_s": res.theta_s,
                  "theta_stable": res.theta_stable, "theta_fraction": res.theta_fraction,
                  "force_evaluations": res.force_evaluations,
                  "n_minimizations": res.n_minimizations,
                  "n_not_converged": res.n_not_converged, "reason": res.reason}
    return rec


def difference(a: float, b: float) -> float:
    """b - a [degree]; 0 when neither found Θs, NaN when only one did."""
    if math.isnan(a) and math.isnan(b):
        return 0.0
    return b - a if math.isfinite(a) and math.isfinite(b) else math.nan


def same(d: float) -> bool:
    return math.isfinite(d) and abs(d) <= BRACKET + 1e-9


def _pair(piles: list[dict[str, Any]], a: str, b: str) -> dict[str, Any]:
    """How variant b compares with a over the piles: Θs agreement, and the cost of a over the
    cost of b (CPU and force evaluations; > 1: b is cheaper)."""
    diffs = [difference(p[a]["theta_s"], p[b]["theta_s"]) for p in piles]
    finite = [abs(d) for d in diffs if math.isfinite(d)]
    cpu_a = sum(p[a]["cpu_s"] for p in piles)
    cpu_b = sum(p[b]["cpu_s"] for p in piles)
    ev_a = sum(p[a]["force_evaluations"] for p in piles)
    ev_b = sum(p[b]["force_evaluations"] for p in piles)
    groups: dict[str, dict[str, Any]] = {}
    for p, d in zip(piles, diffs, strict=True):
        g = groups.setdefault(f"{p['shape']}/{p['preparation']}",
                              {"piles": 0, "same": 0, "ratios": [], "evaluation_ratios": []})
        g["piles"] += 1
        g["same"] += int(same(d))
        g["ratios"].append(p[a]["cpu_s"] / max(p[b]["cpu_s"], 1e-9))
        g["evaluation_ratios"].append(p[a]["force_evaluations"]
                                      / max(p[b]["force_evaluations"], 1))
    return {
        "same_theta_fraction": sum(same(d) for d in diffs) / max(1, len(diffs)),
        "max_difference_deg": max(finite) if finite else math.nan,
        "differences": [f"{p['shape']}/{p['preparation']}/seed {p['seed']}: {a} "
                        f"{p[a]['theta_s']}, {b} {p[b]['theta_s']}"
                        for p, d in zip(piles, diffs, strict=True) if not same(d)],
        "cpu_ratio_median": median([p[a]["cpu_s"] / max(p[b]["cpu_s"], 1e-9) for p in piles]),
        "cpu_ratio_total": cpu_a / max(cpu_b, 1e-9),
        "evaluation_ratio_total": ev_a / max(ev_b, 1),
        "cpu_s_total": {a: cpu_a, b: cpu_b},
        "per_group": {k: {"piles": g["piles"], "same": g["same"],
                          "cpu_ratio_median": median(g["ratios"]),
                          "evaluation_ratio_median": median(g["evaluation_ratios"])}
                      for k, g in groups.items()},
    }


def summarise(piles: list[dict[str, Any]], variants: tuple[str, ...]) -> dict[str, Any]:
    out: dict[str, Any] = {"piles": len(piles)}
    if "fire_all" in variants and "fire" in variants:
        out["record_all"] = _pair(piles, "fire_all", "fire")
    if "fire" in variants and "lbfgs" in variants:
        out["lbfgs"] = _pair(piles, "fire", "lbfgs")
    return out


def bench_minimizer(seeds: int, shapes: list[int], preparations: list[str], cache: Path,
                    variants: tuple[str, ...]) -> dict[str, Any]:
    """Run (or resume from the journal in ``cache``) every pile; figures and records."""
    cache.mkdir(parents=True, exist_ok=True)
    journal = cache / f"minimizer_{'_'.join(variants)}.jsonl"
    done: dict[tuple[str, str, int], dict[str, Any]] = {}
    if journal.exists():
        for line in journal.read_text().splitlines():
            if line.strip():
                r = json.loads(line)
                done[(r["shape"], r["preparation"], r["seed"])] = r
    prov = provenance()
    warm_up(variants)
    keys = [(n, m, s) for s in range(seeds) for n in shapes for m in preparations]
    for n, m, s in keys:
        key = (SHAPE_NAMES.get(n, str(n)), m, s)
        if key in done:
            continue
        r = one_pile(n, m, s, str(cache), variants)
        with open(journal, "a") as f:
            f.write(json.dumps(r) + "\n")
        done[key] = r
        log_stderr(f"  {key[0]}/{m}/seed {s}: " + ", ".join(
            f"{v} {r[v]['theta_s']} ({r[v]['cpu_s']:.2f} s, {r[v]['force_evaluations']} ev)"
            for v in variants))
    piles = [done[(SHAPE_NAMES.get(n, str(n)), m, s)] for n, m, s in keys]
    return {"provenance": prov, "load_average_end_1_5_15": list(os.getloadavg()),
            "n_elements": N_ELEMENTS, "seeds": seeds, "bracket_deg": BRACKET,
            "variants": list(variants), **summarise(piles, variants), "per_pile": piles}


def format_report(res: dict[str, Any]) -> str:
    lines = [f"bench minimizer: {res['piles']} piles of {res['n_elements']} elements (load at "
             f"start {res['provenance']['load_average_1_5_15'][0]:.2f}, end "
             f"{res['load_average_end_1_5_15'][0]:.2f})"]
    for key, label in (("record_all", "record_all: cost fire_all / fire"),
                       ("lbfgs", "L-BFGS: cost fire / lbfgs")):
        if key not in res:
            continue
        c = res[key]
        lines.append(f"  {label}: CPU ratio median {c['cpu_ratio_median']:.2f}, total "
                     f"{c['cpu_ratio_total']:.2f}; evaluations total "
                     f"{c['evaluation_ratio_total']:.2f}; same Theta_s (|d| <= "
                     f"{res['bracket_deg']} deg) {c['same_theta_fraction']:.3f}, max |d| "
                     f"{c['max_difference_deg']}")
        for g, e in c["per_group"].items():
            lines.append(f"    {g:<16} piles {e['piles']:>3} same {e['same']:>3} CPU ratio "
                         f"{e['cpu_ratio_median']:.2f} evaluations "
                         f"{e['evaluation_ratio_median']:.2f}")
        lines += [f"    differs: {d}" for d in c["differences"]]
    return "\n".join(lines)



def add_arguments(p: argparse.ArgumentParser) -> None:
    """The options of ``repose bench minimizer`` (registered by ``bench.cli``)."""
    p.add_argument("--seeds", type=int, default=5, help="seeds per shape and preparation (5)")
    p.add_argument("--shapes", default="1,2,3", help="elements per grain, comma-separated")
    p.add_argument("--preparations", default="lattice,drop", help="comma-separated")
    p.add_argument("--variants", default=",".join(VARIANTS),
                   help=f"comma-separated, from {', '.join(VARIANTS)}")
    p.add_argument("--cache", default="runs/bench_minimizer",
                   help="prepared piles and the journal")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--out", default=None, help="also write the JSON object to this file")


def run(args: argparse.Namespace) -> int:
    """Entry point of ``repose bench minimizer``."""
    variants = tuple(v for v in args.variants.split(",") if v)
    bad = [v for v in variants if v not in VARIANTS]
    if bad:
        raise SystemExit(f"repose bench minimizer: --variants {args.variants!r}; allowed: "
                         f"a list of {', '.join(VARIANTS)}")
    shapes = [int(s) for s in args.shapes.split(",") if s]
    preps = [s for s in args.preparations.split(",") if s]
    res = jsonable(bench_minimizer(args.seeds, shapes, preps, Path(args.cache), variants))
    res["command"] = (f"repose bench minimizer --seeds {args.seeds} --shapes {args.shapes} "
                      f"--preparations {args.preparations} --variants {args.variants}")
    return emit(res, args.out, args.json, format_report)
