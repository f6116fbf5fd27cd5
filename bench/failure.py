"""What the tilt's failure outputs cost: ``engine.failure_measures`` against the tilt itself.

Every tilt case also says how its pile failed (``engine.tilt_failure``: the depth, coherence and
lattice alignment of the failing step's moving region, one triangulation of the pile before the
step). This benchmark prepares piles of the paper's scene (705 elements, 20 x 36, lattice and
stream drop, three shapes), tilts each by the default 'aqs' tilt (``engine.tilt_run``), then
times ``failure_measures`` on its states, and reports both CPU times and their ratio per pile
and the median ratio. Why it matters: the outputs are on by default, so they must not slow a
tilt noticeably.
"""

from __future__ import annotations

import argparse
from typing import Any

from .common import cpu_timer, emit, jsonable, median, provenance


def bench_failure(seeds: int = 2, n_elements: int = 705, reps: int = 3) -> dict[str, Any]:
    """Time the tilt and its failure measures on 3 shapes x 2 preparations x ``seeds``."""
    from engine import (
        Box,
        PrepareSettings,
        TiltSettings,
        failure_measures,
        linear_nmer,
        prepare,
        tilt_run,
    )

    settings = TiltSettings()
    piles: list[dict[str, Any]] = []
    for n in (1, 2, 3):
        for method in ("lattice", "drop"):
            for seed in range(seeds):
                pk = prepare(Box(20.0, 36.0), linear_nmer(n, 0.8),
                             settings=PrepareSettings(method=method, n_elements=n_elements),
                             seed=seed)
                with cpu_timer() as t_tilt:
                    result, states = tilt_run(pk, settings=settings)
                times = []
                for _ in range(reps):
                    with cpu_timer() as t_meas:
                        r = pk.radius  # the pile's own, not a default
                        m = failure_measures(states, r, settings.detector.displacement * r)
                    times.append(t_meas["cpu"])
                piles.append({"aspect": n, "preparation": method, "seed": seed,
                              "theta_s": result.theta_s, "fail_style": m["fail_style"],
                              "tilt_cpu_s": t_tilt["cpu"], "measures_cpu_s": median(times),
                              "ratio": median(times) / max(t_tilt["cpu"], 1e-12)})
    ratios = [float(p["ratio"]) for p in piles]
    return {**provenance(), "n_elements": n_elements, "piles": piles,
            "median_ratio": median(ratios), "largest_ratio": max(ratios),
            "median_measures_cpu_s": median([float(p["measures_cpu_s"]) for p in piles])}


def format_report(res: dict[str, Any]) -> str:
    rows = ["| aspect | preparation | seed | Θs | style | tilt CPU [s] | measures CPU [ms] | "
            "ratio |", "|---|---|---|---|---|---|---|---|"]
    for p in res["piles"]:
        th = p["theta_s"] if p["theta_s"] is not None else float("nan")
        rows.append(f"| {p['aspect']} | {p['preparation']} | {p['seed']} | {th:.2f} | "
                    f"{p['fail_style']} | {p['tilt_cpu_s']:.2f} | "
                    f"{1e3 * p['measures_cpu_s']:.1f} | {p['ratio']:.4f} |")
    return "\n".join([
        f"# {res['command']}  (git {res['git_commit']}, engine {res['engine_digest']}, "
        f"load {res['load_average_1_5_15']})", "", *rows, "",
        f"median ratio {res['median_ratio']:.4f}, largest {res['largest_ratio']:.4f}; "
        f"median measures {1e3 * res['median_measures_cpu_s']:.1f} ms"])


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The options of ``repose bench failure`` (registered by ``bench.cli``)."""
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--seeds", type=int, default=2, help="piles per shape and preparation (2)")
    p.add_argument("--n-elements", type=int, default=705, help="elements per pile (705)")
    p.add_argument("--reps", type=int, default=3, help="timing repeats of the measures (3)")
    p.add_argument("--out", default=None, help="also write the JSON object to this file")


def run(args: argparse.Namespace) -> int:
    """Entry point of ``repose bench failure``."""
    res = jsonable(bench_failure(args.seeds, args.n_elements, args.reps))
    res["command"] = " ".join(["repose bench failure"] + (["--json"] if args.json else [])
                              + [f"--seeds {args.seeds}", f"--n-elements {args.n_elements}"])
    return emit(res, args.out, args.json, format_report)
