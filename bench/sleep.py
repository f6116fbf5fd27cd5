"""`repose bench sleep`: a collapse with sleeping grains against the awake one (results, cost).

The collapse scene of ``studies/collapse.toml`` (705 elements prepared in a 20-wide start of a
120 × 36 box, the wall moved out at t = 0, 3000 time units at most, the model's Euler at
dt = 0.01) for monomers, dimers and trimers × ``--seeds`` seeds × ``--preparations``; every pile
collapses twice, side by side in one process: with every grain awake (``CollapseSettings()``)
and with sleeping grains (``CollapseSettings(sleep=True)``, the RunParams thresholds). Per pile:
the process CPU time of each collapse [s], its steps, V_x's standard deviation, pulse amplitude
and peak frequency, the final slope and the time to rest. Per shape: mean ± sd of each, the
difference of means with Welch's t-test and its resolution (``bench.prepare.compare``, at the
Bonferroni level over the shapes × metrics), and the CPU ratio awake / asleep (medians).

A collapse that comes to rest sooner with sleepers (they stop creeping) is the saving: the
comparison of ``collapse_time`` shows it. The drops are ``repose bench prepare``'s
(``--schemes euler_0.45,euler_0.45_sleep --reference euler_0.45``).

Usage: ``repose bench sleep [--seeds 3] [--shapes 1,2,3] [--preparations lattice,drop]
[--json] [--out FILE]``.
"""

from __future__ import annotations

import argparse
import os
from typing import TYPE_CHECKING, Any, cast

if TYPE_CHECKING:  # the engine is imported where it runs: `repose --help` stays light
    from engine.preparation import Method

from .common import DIAMETER, cpu_timer, emit, jsonable, log_stderr, median, provenance
from .prepare import compare

METRICS = ("vx_std", "vx_pulse", "vx_peak_frequency", "slope_deg", "collapse_time")
LABELS = ("awake", "asleep")


def one_pile(n: int, method: str, seed: int) -> dict[str, Any]:
    """Prepare one collapse pile and collapse it awake and with sleepers."""
    from engine import Box, CollapseSettings, PrepareSettings, collapse, linear_nmer, prepare

    box = Box(width=120.0, height=36.0, inner_width=20.0)
    settings = PrepareSettings(method=cast("Method", method), n_elements=705)
    pk = prepare(box, linear_nmer(n, DIAMETER), settings=settings, seed=seed)
    rec: dict[str, Any] = {"n": n, "preparation": method, "seed": seed}
    for label in LABELS:
        with cpu_timer() as t:
            res = collapse(pk, settings=CollapseSettings(sleep=label == "asleep"))
        rec[label] = {"cpu_s": t["cpu"], "steps": res.collapse_steps, "at_rest": res.at_rest,
                      **{m: float(getattr(res, m)) for m in METRICS}}
    return rec


def summarise(piles: list[dict[str, Any]], shapes: list[int]) -> dict[str, Any]:
    m_tests = len(shapes) * len(METRICS)
    out: dict[str, Any] = {}
    for n in shapes:
        rs = [p for p in piles if p["n"] == n]
        if not rs:
            continue
        entry: dict[str, Any] = {
            "piles": len(rs),
            "cpu_ratio_median": median([p["awake"]["cpu_s"] / max(p["asleep"]["cpu_s"], 1e-9)
                                        for p in rs]),
            "cpu_s_median": {lab: median([p[lab]["cpu_s"] for p in rs]) for lab in LABELS},
            "tests": {m: compare([p["awake"][m] for p in rs], [p["asleep"][m] for p in rs],
                                 m_tests) for m in METRICS},
        }
        level = 0.05 / m_tests
        entry["fails"] = [m for m in METRICS if entry["tests"][m]["welch_p"] < level]
        out[str(n)] = entry
    return out


def bench_sleep(seeds: int, shapes: list[int], preparations: list[str]) -> dict[str, Any]:
    from engine import Box, CollapseSettings, PrepareSettings, collapse, linear_nmer, prepare

    prov = provenance()
    # compile both paths on a small collapse: no pile's CPU time holds a compile
    small = prepare(Box(width=30.0, height=12.0, inner_width=6.0), linear_nmer(2, DIAMETER),
                    settings=PrepareSettings(method="lattice", n_elements=40), seed=0)
    for sleep in (False, True):
        collapse(small, settings=CollapseSettings(duration=50.0, windows=(), sleep=sleep))
    piles = []
    for seed in range(seeds):
        for n in shapes:
            for m in preparations:
                r = one_pile(n, m, seed)
                log_stderr(f"n{n}/{m}/s{seed}: " + ", ".join(
                    f"{lab} {r[lab]['cpu_s']:.1f} s slope {r[lab]['slope_deg']:.1f} vx_std "
                    f"{r[lab]['vx_std']:.3g} t {r[lab]['collapse_time']:.0f}" for lab in LABELS))
                piles.append(r)
    return {"provenance": prov, "load_average_end_1_5_15": list(os.getloadavg()),
            "scene": "studies/collapse.toml: Box(120, 36, inner_width=20), 705 elements",
            "summary": summarise(piles, shapes), "piles": piles}


def format_report(res: dict[str, Any]) -> str:
    lines = [f"bench sleep (collapse): load at start "
             f"{res['provenance']['load_average_1_5_15'][0]:.2f}, end "
             f"{res['load_average_end_1_5_15'][0]:.2f}"]
    for n, e in res["summary"].items():
        lines.append(f"  n={n} piles {e['piles']} CPU awake/asleep {e['cpu_ratio_median']:.2f} "
                     f"fails {e['fails']}")
        for m, t in e["tests"].items():
            lines.append(f"    {m}: d={t['delta_mean']:+.3g} p={t['welch_p']:.2g} "
                         f"resolution {t['resolution']:.3g}")
    return "\n".join(lines)



def add_arguments(p: argparse.ArgumentParser) -> None:
    """The options of ``repose bench sleep`` (registered by ``bench.cli``)."""
    p.add_argument("--seeds", type=int, default=3, help="seeds per shape and preparation (3)")
    p.add_argument("--shapes", default="1,2,3", help="elements per grain, comma-separated")
    p.add_argument("--preparations", default="lattice,drop", help="comma-separated")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--out", default=None, help="also write the JSON object to this file")


def run(args: argparse.Namespace) -> int:
    """Entry point of ``repose bench sleep``."""
    shapes = [int(s) for s in args.shapes.split(",") if s]
    preps = [s for s in args.preparations.split(",") if s]
    res = jsonable(bench_sleep(args.seeds, shapes, preps))
    res["command"] = (f"repose bench sleep --seeds {args.seeds} --shapes {args.shapes} "
                      f"--preparations {args.preparations}")
    return emit(res, args.out, args.json, format_report)
