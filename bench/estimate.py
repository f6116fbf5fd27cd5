"""`repose bench estimate`: is `repose validate`'s expected time within 2x of the real run?

Two studies on one fresh store, each run by the project's own command in a subprocess
(``repose run STUDY -o DIR/X.nc --store DIR/store --workers N``, timed from launch to exit):

1. the **first** study (default ``studies/quick.toml``) on the empty store: its estimate is the
   uncalibrated bound (every preparation to max_time, every tilt to its end, at the assumed
   speed), reported beside its real time;
2. a **second**, similar study — the first with other seeds (default ``--second-set
   grid.seed=[4,5,6,7]``: new packings, new cases, nothing reusable) — estimated by
   ``study.estimate`` from the records the first run left in the store (what ``repose validate
   --store DIR/store`` prints as "expected time"), then run: the ratio estimate / real time.

The real time is given two ways: the whole run (``wall``: interpreter, Numba cache, dask
workers, cases, archive, plot) and its tasks only (``tasks``: first task start to last task end,
from the store's records and packings), since the estimate leaves start-up out (the records do
not hold it). The first run warms a private ``NUMBA_CACHE_DIR`` by a compile probe beforehand,
so neither timed run compiles. The 1/5/15-min load is recorded before and after each run.

Usage: ``repose bench estimate [--study S] [--set K=V] [--second-set K=V] [--workers N]
[--json] [--out FILE]``.
"""

from __future__ import annotations

import argparse
import math
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from .common import REPO, emit, jsonable, log_stderr, median, provenance
from .study import (
    _SUMMARY,
    QUICK_STUDY,
    RUN_TIMEOUT,
    _env,
    _sets,
    compile_probe,
    load_average,
    read_tasks,
    split_run,
)

SECOND_SET = ("grid.seed=[4,5,6,7]",)
RATIO_OK = 2.0  # the target: the estimate within a factor 2 of the real time


def expected(study_path: str | Path, overrides: Sequence[str], store: Path,
             workers: int) -> dict[str, Any]:
    """What ``repose validate`` expects of a study on this store, in seconds."""
    from workflows.execution.store import Store
    from workflows.study.estimate import DEFAULT_RATE, StoreState, estimate, from_store
    from workflows.study.loader import load_study

    study = load_study(str(study_path), list(overrides))
    state = StoreState()
    if Store.at(store).exists():
        state = from_store(Store.at(store), (c.case_id for c in study.cases), study.stage_ids)
    est = estimate([(c.case_id, c.stage_id, c.spec) for c in study.cases], state.calibration,
                   workers, DEFAULT_RATE, state.done, state.stages_done)
    seen: set[str] = set()
    bound = 0.0
    for c in study.cases:
        prep, proto = c.spec.element_steps()
        bound += proto + (prep if c.stage_id not in seen else 0.0)
        seen.add(c.stage_id)
    return {"cases": est.n_cases, "stages": est.n_stages, "expected_s": est.seconds,
            "cpu_s": est.cpu_seconds, "calibrated": list(est.calibrated),
            "uncalibrated": list(est.uncalibrated),
            "records": state.calibration.n_records,
            "calibration": state.calibration.describe(),
            "bound_s": bound / DEFAULT_RATE / workers}


def timed(study_path: str | Path, overrides: Sequence[str], archive: Path, store: Path,
          workers: int, cache_dir: Path | None) -> dict[str, Any]:
    """``repose run`` into ``store`` in a subprocess: wall time, task span, load."""
    cmd = [sys.executable, "-m", "workflows.cli", "run", str(study_path), "-o", str(archive),
           "--store", str(store), "--workers", str(workers), *_sets(overrides)]
    load_before = load_average()
    launch = time.time()
    proc = subprocess.run(cmd, cwd=REPO, env=_env(cache_dir), capture_output=True, text=True,
                          timeout=RUN_TIMEOUT)
    end = time.time()
    if proc.returncode != 0:
        raise RuntimeError(f"repose run exited {proc.returncode}: {proc.stderr[-800:]}")
    m = _SUMMARY.search(proc.stdout)
    if m is None or int(m.group(2)) or int(m.group(8)):
        raise RuntimeError(f"not a fresh run (cases or packings reused): {proc.stdout[-400:]}")
    split = split_run(read_tasks(archive, store), workers, window=(launch, end))
    tasks = split.get("wall_s", math.nan) - (split.get("before_tasks", math.nan)
                                             + split.get("after_tasks", math.nan)) / workers
    busy = sum(split.get(k, 0.0) for k in ("preparation", "protocol", "analysis"))
    return {"wall_s": end - launch, "tasks_s": tasks, "cases": int(m.group(1)),
            "busy_core_s": busy, "idle_core_s": split.get("idle_between_tasks", math.nan),
            "start_up_s": split.get("before_tasks", math.nan) / workers,
            "tail_s": split.get("after_tasks", math.nan) / workers,
            "load_before": load_before, "load_after": load_average(),
            "command": " ".join(["repose", *cmd[3:]])}


def pair(study_path: str | Path, first_set: Sequence[str], second_set: Sequence[str],
         workers: int, root: Path, cache: Path | None) -> dict[str, Any]:
    """The first study on a fresh store, then the second estimated from it and run."""
    store = root / "store"
    out: dict[str, Any] = {}
    for label, sets in (("first", list(first_set)), ("second", [*first_set, *second_set])):
        est = expected(study_path, sets, store, workers)
        log_stderr(f"{label}: expected {est['expected_s']:.1f} s "
                   f"({'calibrated' if est['calibrated'] else 'uncalibrated bound'}); running")
        real = timed(study_path, sets, root / f"{label}.nc", store, workers, cache)
        out[label] = {"overrides": sets, "estimate": est, "real": real,
                      "ratio_wall": est["expected_s"] / real["wall_s"],
                      "ratio_tasks": est["expected_s"] / real["tasks_s"],
                      "ratio_busy": est["cpu_s"] / real["busy_core_s"]}
    return out


def bench_estimate(study_path: str | Path, first_set: Sequence[str],
                   second_set: Sequence[str], workers: int, reps: int = 1) -> dict[str, Any]:
    """``reps`` pairs of runs (module docstring), each on its own fresh store; medians."""
    with tempfile.TemporaryDirectory(prefix="repose-bench-estimate-") as tmp:
        cache = Path(tmp) / "numba-cache"
        cache.mkdir()
        log_stderr("compiling into a private Numba cache")
        compile_probe(cache)
        pairs = [pair(study_path, first_set, second_set, workers, Path(tmp) / f"rep{k}", cache)
                 for k in range(reps)]
    med = {f"{label}_{r}": median([p[label][r] for p in pairs])
           for label in ("first", "second") for r in ("ratio_wall", "ratio_tasks", "ratio_busy")}
    return {"provenance": provenance(), "workers": workers, "reps": reps, "pairs": pairs,
            "medians": med,
            "within_2x": bool(1 / RATIO_OK <= med["second_ratio_wall"] <= RATIO_OK)}


def format_report(res: dict[str, Any]) -> str:
    """The benchmark as text (the table of benchmarks/estimate.md)."""
    lines = [f"{'rep':>3} {'study':<7} {'estimate':<22} {'expected':>8} {'wall':>6} "
             f"{'tasks':>6} {'start':>6} {'est/wall':>8} {'est/tasks':>9} {'cpu est/real':>12}"
             "  load 1 min before→after", "    (seconds)"]
    for k, p in enumerate(res["pairs"]):
        for label in ("first", "second"):
            r = p[label]
            e, t = r["estimate"], r["real"]
            how = (f"calibrated, {e['records']} rec." if e["calibrated"]
                   else "uncalibrated bound")
            lines.append(
                f"{k:>3} {label:<7} {how:<22} {e['expected_s']:>8.1f} {t['wall_s']:>6.1f} "
                f"{t['tasks_s']:>6.1f} {t['start_up_s']:>6.1f} {r['ratio_wall']:>8.2f} "
                f"{r['ratio_tasks']:>9.2f} {r['ratio_busy']:>12.2f}  "
                f"{t['load_before'][0]:.2f}→{t['load_after'][0]:.2f}")
    m = res["medians"]
    lines.append(f"medians over {res['reps']}: second study est/wall {m['second_ratio_wall']:.2f}, "
                 f"est/tasks {m['second_ratio_tasks']:.2f}, cpu est/real "
                 f"{m['second_ratio_busy']:.2f}; first (bound) est/wall "
                 f"{m['first_ratio_wall']:.2f}")
    s = res["pairs"][-1]["second"]
    lines.append(f"second study's calibration (last rep): {s['estimate']['calibration']}")
    lines.append(f"second run: {s['real']['command']}")
    lines.append(f"within 2x of the real (wall) time: {'yes' if res['within_2x'] else 'no'}")
    return "\n".join(lines)


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The options of ``repose bench estimate`` (registered by ``bench.cli``)."""
    p.add_argument("--study", default=str(QUICK_STUDY), help="study file (studies/quick.toml)")
    p.add_argument("--set", dest="first_set", action="append", default=[], metavar="K=V",
                   help="override of both studies")
    p.add_argument("--second-set", action="append", metavar="K=V",
                   help=f"what makes the second study (default {' '.join(SECOND_SET)})")
    p.add_argument("--workers", type=int, default=2, help="LocalCluster workers (2)")
    p.add_argument("--reps", type=int, default=1, help="pairs of runs, each on a fresh store")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--out", default=None, help="also write the JSON object to this file")


def run(args: argparse.Namespace) -> int:
    """Entry point of ``repose bench estimate``."""
    res = jsonable(bench_estimate(args.study, args.first_set, args.second_set or SECOND_SET,
                                  args.workers, args.reps))
    return emit(res, args.out, args.json, format_report)
