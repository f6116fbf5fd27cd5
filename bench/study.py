"""`repose bench study`: a whole study on dask workers, timed end to end (issue 6, "Scale").

Every timed run is the project's own command, ``repose run STUDY -o FRESH/a.nc --workers N``
(``python -m workflows.cli run``), in a subprocess, with a fresh output directory (so a fresh
store: no case and no packing is reused; the run's own summary line is checked for
"0 reused") and a private ``NUMBA_CACHE_DIR`` (so nobody else's edit of the engine, or cache,
changes what is compiled and what is loaded). Wall time is the subprocess' life, from launch
to exit: Python start, imports, the Numba warm-up in the parent, the LocalCluster start, every
case, the archive, the summary plot and the cluster shut-down.

Parts:

1. ``parallel``: the same study with 1 and with 2 workers (LocalCluster, one thread per
   worker), runs interleaved, medians over ``reps``; speed-up T1/T2 and parallel efficiency
   T1/(2 T2).
2. ``cold_warm``: the 2-worker run with an empty Numba cache ("cold": the parent compiles the
   entry points the cases reach before the workers start, execute.warm_cache; the workers then
   load the cache) beside the same run with the cache present ("warm", the 2-worker runs of
   part 1); and the compile cost of one process, that warm-up (of the benchmark's study; Table
   I with ``table1_only``) in a fresh process with an empty cache vs with the cache present
   (probe).
3. ``table1``: the committed Table I archive (``results/table1.nc``) and, where present, the
   store that ran it (``runs/store``: per-task start and end times): its wall time on 2 workers
   and the split below; cold Table I = its warm time + the measured cold-minus-warm difference.
   With ``table1_seeds`` > 0, also a fresh timed run of Table I with that many seeds, beside the
   recorded per-case times of the same cases.

Split of a run (``split``), in core-seconds (workers x wall), adding up exactly:
``preparation`` (sum of prep_wall_time, engine.prepare), ``protocol`` (sum of tilt_wall_time or
collapse_wall_time), ``analysis`` (run_time - protocol time: the Delaunay structure analysis
plus unpacking the packing), ``task_other`` (rest of each task's span: records, packing
arrays), ``idle_between_tasks`` (workers x span of the tasks - busy: scheduler latency, packing
transfer, waiting for a stage, the tail where one worker has nothing left: reported apart as
``idle_start_of_worker`` and ``idle_end_of_worker``), ``before_tasks``
and ``after_tasks`` (x workers: process start, imports, Numba warm-up, cluster start; archive,
plot, cluster close). Overhead = the last four.

The machine's load average (1, 5, 15 min) is recorded before and after every timed run: on a
shared machine a run under load is not an efficiency measurement (``machine_idle`` is load < 0.5
before every run).

Usage: ``repose bench study [--json] [--quick] [--reps N] [--out FILE] [--study S --set K=V]
[--no-cold] [--table1-seeds N] [--table1-only] [--wait-idle SECONDS]``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from workflows.archive.dataset import MISSING
from workflows.execution.packings import load_packing
from workflows.execution.store import Store, default_store

from .common import REPO, emit, jsonable, log_stderr, median, provenance

QUICK_STUDY = REPO / "studies" / "quick.toml"
# the quick workload: studies/quick.toml shrunk to 4 cases of 40 elements (about 1 s each)
QUICK_OVERRIDES = ("scene.n_elements=40", "scene.width=10.0", "scene.height=6.0",
                   "grid.aspect=[1,2]", 'grid.preparation=["lattice"]', "grid.seed=2")
TABLE1_STUDY = REPO / "studies" / "table1.toml"
TABLE1_ARCHIVE = REPO / "results" / "table1.nc"
TABLE1_STORE = REPO / "runs" / "store"
IDLE_LOAD = 0.5  # 1-min load average below which the machine counts as idle (2 cores)
RUN_TIMEOUT = 6 * 3600.0  # [s] one timed run

_SUMMARY = re.compile(r"(\d+) cases: (\d+) reused, (\d+) run now \((\d+) ok, (\d+) failed, "
                      r"(\d+) unstable\); (\d+) packings prepared, (\d+) reused; ([\d.]+) s")
_WARM = re.compile(r"numba cache warm \(([\d.]+) s\)")

# the parent's warm-up of a run of the study (argv: the study file, then --set overrides)
_PROBE = """
import json, sys, time
t0 = time.perf_counter()
import engine
from workflows import api
from workflows.execution import execute
t1 = time.perf_counter()
use = execute.kernel_use(c.spec for c in api.load_study(sys.argv[1], sys.argv[2:]).cases)
t2 = time.perf_counter()
engine.warm_up(use)
print(json.dumps({"import_s": t1 - t0, "warm_up_s": time.perf_counter() - t2}))
"""


def load_average() -> list[float]:
    """The 1, 5 and 15 min load averages (NaN where the platform has none)."""
    try:
        return [float(x) for x in os.getloadavg()]
    except OSError:  # pragma: no cover
        return [math.nan] * 3


def wait_for_idle(max_wait: float, log: Any = None) -> dict[str, Any]:
    """Wait up to ``max_wait`` seconds for a 1-min load below IDLE_LOAD; what was seen."""
    t0 = time.monotonic()
    load = load_average()
    while load[0] >= IDLE_LOAD and time.monotonic() - t0 < max_wait:
        if log:
            log(f"load {load[0]:.2f} >= {IDLE_LOAD}: waiting for a quiet machine")
        time.sleep(min(30.0, max(1.0, max_wait - (time.monotonic() - t0))))
        load = load_average()
    return {"waited_s": time.monotonic() - t0, "load_average_1_5_15": load,
            "idle": bool(load[0] < IDLE_LOAD)}


def _timestamp(iso: str) -> float:
    return datetime.fromisoformat(iso).timestamp()


# ----------------------------------------------------------------------------- the split
def read_tasks(archive: str | Path, store: str | Path | None) -> dict[str, Any]:
    """Per-case values of an archive and, from its store, every task's span and worker.

    Args:
        archive: a study archive (netCDF).
        store: its store directory (None or missing: only the archive's per-case values).

    Returns:
        {'cases': [{values, start, end, pid}], 'stages': [{values, start, end, pid}],
        'started', 'finished' (archive attrs, POSIX seconds), 'n_cases', 'code_version'}.
    """
    import numpy as np
    import xarray as xr

    with xr.open_dataset(archive) as ds:
        ds.load()
    flat = {str(v): np.asarray(ds[v].values).ravel() for v in ds.data_vars
            if set(ds[v].dims) == set(ds["case_id"].dims)}
    n = flat["case_id"].size
    rows = [{k: (a[i].item() if hasattr(a[i], "item") else a[i]) for k, a in flat.items()}
            for i in range(n)]
    st = Store.at(store) if store is not None else None
    cases, stages, seen = [], [], set()
    for row in rows:
        if str(row.get("status")) == MISSING:
            continue
        case = {"values": row, "start": math.nan, "end": math.nan, "pid": 0}
        if st is not None:
            f = st.path(str(row["case_id"]))
            if f.exists():
                rec = json.loads(f.read_text(encoding="utf-8"))
                case.update(start=_timestamp(rec["started"]), end=_timestamp(rec["finished"]),
                            pid=int(rec["pid"]))
        cases.append(case)
        sid = str(row.get("stage_id", ""))
        if sid and sid not in seen:
            seen.add(sid)
            stage = {"values": {k: v for k, v in row.items() if k.startswith("prep_")},
                     "start": math.nan, "end": math.nan, "pid": 0}
            p = st.packing_path(sid) if st is not None else None
            if p is not None and p.exists():
                rec = load_packing(p)
                stage.update(start=_timestamp(rec.started), end=_timestamp(rec.finished),
                             pid=int(rec.pid), values=dict(rec.values))
            stages.append(stage)
    return {"cases": cases, "stages": stages, "n_cases": n,
            "started": _timestamp(ds.attrs["started"]),
            "finished": _timestamp(ds.attrs["finished"]),
            "code_version": str(ds.attrs.get("code_version", ""))}


def _protocol_time(values: dict[str, Any]) -> float:
    """The protocol's own wall time of a case (tilt_wall_time, collapse_wall_time; 0 if none)."""
    for k, v in values.items():
        if k.endswith("_wall_time") and not k.startswith("prep_") and _finite(v):
            return float(v)
    return 0.0


def _finite(v: Any) -> bool:
    return isinstance(v, int | float) and math.isfinite(v)


def split_run(tasks: dict[str, Any], workers: int, window: tuple[float, float] | None = None,
              numba_warm_s: float | None = None) -> dict[str, Any]:
    """Where the core-seconds of a study run went (see the module docstring).

    Args:
        tasks: ``read_tasks`` output.
        workers: dask workers of the run.
        window: (launch, exit) of the run [POSIX s]; default the archive's started/finished
            (run_study only: no process start, second resolution).
        numba_warm_s: the parent's Numba warm-up [s] (inside before_tasks), when known.

    Returns:
        dict of core-seconds per part, their fractions of workers x wall, wall_s, and the
        engine throughput (element-steps per second of engine time).
    """
    t0, t1 = window if window is not None else (tasks["started"], tasks["finished"])
    wall = t1 - t0
    cases, stages = tasks["cases"], tasks["stages"]
    prep = sum(float(s["values"].get("prep_wall_time", 0.0)) for s in stages
               if _finite(s["values"].get("prep_wall_time")))
    proto = sum(_protocol_time(c["values"]) for c in cases)
    run_time = sum(float(c["values"]["run_time"]) for c in cases
                   if _finite(c["values"].get("run_time")))
    analysis = max(0.0, run_time - proto)
    spans = [t for t in cases + stages if math.isfinite(t["start"])]
    out: dict[str, Any] = {"workers": workers, "wall_s": wall, "core_s": workers * wall,
                           "cases": len(cases), "stages": len(stages),
                           "preparation": prep, "protocol": proto, "analysis": analysis}
    steps = sum(float(c["values"].get("element_steps", 0.0)) for c in cases
                if _finite(c["values"].get("element_steps")))
    steps += sum(float(s["values"].get("prep_element_steps", 0.0)) for s in stages
                 if _finite(s["values"].get("prep_element_steps")))
    out["element_steps"] = steps
    out["element_steps_per_engine_s"] = steps / (prep + proto) if prep + proto > 0 else math.nan
    if len(spans) == len(cases) + len(stages) and spans:
        first = min(t["start"] for t in spans)
        last = max(t["end"] for t in spans)
        busy = sum(t["end"] - t["start"] for t in spans)
        out["task_other"] = max(0.0, busy - prep - run_time)
        out["idle_between_tasks"] = workers * (last - first) - busy
        out["before_tasks"] = workers * (first - t0)
        out["after_tasks"] = workers * (t1 - last)
        out["worker_pids"] = len({t["pid"] for t in spans})
        by_pid: dict[int, list[dict[str, Any]]] = {}
        for t in spans:
            by_pid.setdefault(t["pid"], []).append(t)
        if len(by_pid) == workers:  # of the idle time: workers waiting at the start and end
            out["idle_start_of_worker"] = sum(min(t["start"] for t in ts) - first
                                              for ts in by_pid.values())
            out["idle_end_of_worker"] = sum(last - max(t["end"] for t in ts)
                                            for ts in by_pid.values())
        out["utilisation_during_tasks"] = busy / (workers * (last - first))
    else:  # no per-task times: everything but the engine's own times is overhead
        out["overhead_unsplit"] = workers * wall - prep - run_time
    if numba_warm_s is not None:
        out["numba_warm_s"] = numba_warm_s
    parts = [k for k in ("preparation", "protocol", "analysis", "task_other",
                         "idle_between_tasks", "before_tasks", "after_tasks",
                         "overhead_unsplit") if k in out]
    out["parts"] = parts
    out["overhead"] = sum(out[k] for k in parts[3:])
    out["fractions"] = {k: out[k] / out["core_s"] for k in [*parts, "overhead"]}
    return out


# ----------------------------------------------------------------------------- timed runs
def _sets(overrides: Sequence[str]) -> list[str]:
    return [a for o in overrides for a in ("--set", o)]


def timed_run(study: str | Path, overrides: Sequence[str], workers: int, root: Path,
              cache_dir: Path | None, label: str) -> dict[str, Any]:
    """``repose run`` of a study in a subprocess, fresh output directory; timed and split.

    Args:
        study: study file.
        overrides: ``--set`` values.
        workers: LocalCluster workers.
        root: a directory that does not exist yet (archive root/a.nc, store root/store).
        cache_dir: the NUMBA_CACHE_DIR of the run (empty: a cold run; None: as inherited).
        label: for the log and the record.

    Raises:
        RuntimeError: the run failed, or reused a case or a packing (not a fresh run).
    """
    if root.exists():
        raise RuntimeError(f"timed_run: {root} exists; allowed: a fresh directory")
    root.mkdir(parents=True)
    archive = root / "a.nc"
    cmd = [sys.executable, "-m", "workflows.cli", "run", str(study), "-o", str(archive),
           "--workers", str(workers), *_sets(overrides)]
    env = _env(cache_dir)
    load_before = load_average()
    ru0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    launch = time.time()
    w0 = time.perf_counter()
    proc = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True,
                          timeout=RUN_TIMEOUT)
    wall = time.perf_counter() - w0
    end = time.time()
    ru1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    load_after = load_average()
    if proc.returncode != 0:
        raise RuntimeError(f"{label}: repose run exited {proc.returncode}: {proc.stderr[-800:]}")
    m = _SUMMARY.search(proc.stdout)
    if m is None:
        raise RuntimeError(f"{label}: no summary line in the output of repose run: "
                           f"{proc.stdout[-500:]}")
    n_cases, reused, n_run, ok = (int(m.group(i)) for i in (1, 2, 3, 4))
    stages_reused = int(m.group(8))
    if reused or stages_reused or n_run != n_cases:
        raise RuntimeError(f"{label}: {reused} cases and {stages_reused} packings reused, "
                           f"{n_run} of {n_cases} run; allowed: every case computed")
    warm = _WARM.search(proc.stderr)
    tasks = read_tasks(archive, default_store(archive))
    split = split_run(tasks, workers, window=(launch, end),
                      numba_warm_s=float(warm.group(1)) if warm else None)
    return {"label": label, "workers": workers, "wall_s": wall,
            "run_study_s": float(m.group(9)),
            "cpu_s": (ru1.ru_utime - ru0.ru_utime) + (ru1.ru_stime - ru0.ru_stime),
            "cases": n_cases, "ok": ok, "load_before": load_before, "load_after": load_after,
            "split": split}


def compile_probe(cache_dir: Path | None, study: Path = TABLE1_STUDY,
                  overrides: Sequence[str] = ()) -> dict[str, Any]:
    """The warm-up of a run of ``study`` (``engine.warm_up`` of ``execute.kernel_use`` of its
    cases, what the parent compiles) in a fresh process with ``cache_dir`` empty, then present.

    Leaves ``cache_dir`` populated (the warm cache of the timed runs). ``cache_dir=None``: only
    the second probe, with the cache this environment already uses (quick runs).
    """
    out: dict[str, Any] = {}
    env = _env(cache_dir)
    for label in ("cold", "warm") if cache_dir is not None else ("warm",):
        ru0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        t0 = time.perf_counter()
        proc = subprocess.run([sys.executable, "-c", _PROBE, str(study), *overrides], env=env,
                              cwd=REPO, capture_output=True, text=True, timeout=1800)
        ru1 = resource.getrusage(resource.RUSAGE_CHILDREN)
        if proc.returncode != 0:
            raise RuntimeError(f"compile probe ({label}) failed: {proc.stderr[-800:]}")
        rec = json.loads(proc.stdout.strip().splitlines()[-1])
        rec["process_s"] = time.perf_counter() - t0
        # CPU time of the process (user + sys): what the compile costs, whatever the load
        rec["process_cpu_s"] = (ru1.ru_utime - ru0.ru_utime) + (ru1.ru_stime - ru0.ru_stime)
        out[label] = rec
    out["load_s"] = out["warm"]["warm_up_s"]
    if "cold" in out:
        out["compile_s"] = out["cold"]["warm_up_s"] - out["warm"]["warm_up_s"]
        out["compile_cpu_s"] = out["cold"]["process_cpu_s"] - out["warm"]["process_cpu_s"]
    return out


def _env(cache_dir: Path | None) -> dict[str, str]:
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    if cache_dir is not None:
        env["NUMBA_CACHE_DIR"] = str(cache_dir)
    return env


def _summary(runs: list[dict[str, Any]]) -> dict[str, Any]:
    return {"wall_s": median([r["wall_s"] for r in runs]),
            "cpu_s": median([r["cpu_s"] for r in runs]),
            "n": len(runs)}


def _median_split(runs: list[dict[str, Any]]) -> dict[str, float]:
    keys = [k for k in runs[0]["split"]["parts"]] + ["overhead"]
    return {k: median([r["split"][k] for r in runs]) for k in keys}


def table1_recorded(archive: Path, store: Path | None, workers: int = 2) -> dict[str, Any]:
    """The committed Table I run: wall time, split, worker count seen in its store."""
    tasks = read_tasks(archive, store if store is not None and store.is_dir() else None)
    pids = {t["pid"] for t in tasks["cases"] + tasks["stages"] if t["pid"]}
    if pids:
        workers = len(pids)
    split = split_run(tasks, workers)
    longest = max((float(c["values"].get("run_time", 0.0))
                   + float(c["values"].get("prep_wall_time", 0.0)) for c in tasks["cases"]),
                  default=math.nan)
    return {"archive": str(archive), "store": str(store) if pids else None,
            "code_version": tasks["code_version"],
            "started_utc": datetime.fromtimestamp(tasks["started"], UTC).isoformat(),
            "workers": workers, "wall_s": split["wall_s"], "split": split,
            "longest_case_with_preparation_s": longest,
            "ideal_wall_s": (split["preparation"] + split["protocol"] + split["analysis"])
            / workers,
            "by_group": _by_group(archive)}


def _by_group(archive: Path) -> dict[str, dict[str, float]]:
    """Engine seconds summed over the seed axis, per 'aspect=A preparation=P' (when the
    archive has those axes): preparation, protocol (tilt), analysis."""
    import numpy as np
    import xarray as xr

    with xr.open_dataset(archive) as ds:
        if not {"aspect", "preparation", "seed"} <= set(ds.dims):
            return {}
        proto = next((v for v in ds.data_vars if str(v).endswith("_wall_time")
                      and not str(v).startswith("prep_")), None)
        out = {}
        for a in ds.aspect.values:
            for p in ds.preparation.values:
                c = ds.sel(aspect=a, preparation=p)
                t = float(np.nansum(c[proto].values)) if proto else 0.0
                out[f"aspect={a} preparation={p}"] = {
                    "preparation": float(np.nansum(c.prep_wall_time.values)),
                    "protocol": t,
                    "analysis": float(np.nansum(c.run_time.values)) - t,
                    "cases": int(c.sizes["seed"]),
                }
    return out


def table1_retime(seeds: int, root: Path, cache_dir: Path | None, recorded: Path) -> dict[str, Any]:
    """Table I with ``seeds`` seeds on 2 workers now, beside the recorded times of those cases
    (matched by grid point: aspect, preparation, seed)."""
    import xarray as xr

    run = timed_run(TABLE1_STUDY, [f"grid.seed={seeds}"], 2, root, cache_dir, "table1_subset")
    with xr.open_dataset(root / "a.nc") as now, xr.open_dataset(recorded) as rec:
        rec = rec.sel(seed=now.seed.values)
        t_now = now.prep_wall_time + now.run_time
        t_rec = rec.prep_wall_time + rec.run_time
        ratio = (t_rec / t_now).values.ravel()
    run["recorded_over_now_per_case"] = {"median": median(list(ratio)),
                                         "min": float(ratio.min()), "max": float(ratio.max())}
    return run


# ----------------------------------------------------------------------------- driver
def _timed_runs(study: Path, overrides: Sequence[str], reps: int, cold: bool, tmp: Path,
                warm_cache: Path | None, runs: dict[str, list[dict[str, Any]]], log: Any) -> None:
    """The interleaved timed runs: 1 and 2 workers warm, 2 workers cold (order reversed on odd
    repeats); appended to ``runs``."""
    plan = [("w1", 1, False), ("w2", 2, False)] + ([("cold_w2", 2, True)] if cold else [])
    for rep in range(reps):
        order = plan if rep % 2 == 0 else plan[::-1]
        for key, n, is_cold in order:
            cache = tmp / f"numba-cold-{rep}" if is_cold else warm_cache
            label = f"{key}_rep{rep}"
            log(f"{label}: repose run {study} --workers {n} "
                f"({'empty' if is_cold else 'warm'} Numba cache), load {load_average()[0]:.2f}")
            r = timed_run(study, overrides, n, tmp / label, cache, label)
            log(f"{label}: {r['wall_s']:.1f} s wall, {r['cpu_s']:.1f} s CPU")
            runs[key].append(r)
            if is_cold and cache is not None:
                shutil.rmtree(cache, ignore_errors=True)


def _parallel_figures(runs: dict[str, list[dict[str, Any]]], cw: dict[str, Any]
                      ) -> dict[str, Any]:
    """'parallel' (speed-up, efficiency, splits) from the runs; fills the cold/warm dict."""
    t1, t2 = _summary(runs["w1"]), _summary(runs["w2"])
    parallel = {
        "t1_s": t1["wall_s"], "t2_s": t2["wall_s"], "speedup": t1["wall_s"] / t2["wall_s"],
        "efficiency": t1["wall_s"] / (2.0 * t2["wall_s"]),
        "cases": runs["w1"][0]["cases"],
        "split_w1": _median_split(runs["w1"]), "split_w2": _median_split(runs["w2"]),
        "utilisation_during_tasks_w2": median(
            [r["split"].get("utilisation_during_tasks", math.nan) for r in runs["w2"]]),
    }
    cw.update(warm_s=t2["wall_s"], parent_warm_up_warm_s=median(
        [r["split"].get("numba_warm_s", math.nan) for r in runs["w2"]]))
    if runs["cold_w2"]:
        c = _summary(runs["cold_w2"])
        cw.update(cold_s=c["wall_s"], cold_minus_warm_s=c["wall_s"] - t2["wall_s"],
                  parent_warm_up_cold_s=median([r["split"].get("numba_warm_s", math.nan)
                                                for r in runs["cold_w2"]]))
    return {"parallel": parallel}


def bench_study(quick: bool = False, reps: int | None = None, study: str | Path | None = None,
                overrides: Sequence[str] | None = None, cold: bool | None = None,
                table1_seeds: int = 0, table1_archive: Path = TABLE1_ARCHIVE,
                table1_store: Path | None = TABLE1_STORE, wait_idle: float = 0.0,
                workdir: str | Path | None = None, table1_only: bool = False,
                log: Any = log_stderr) -> dict[str, Any]:
    """Run the study benchmark (see the module docstring); return one JSON-able dict.

    Args:
        quick: the tiny workload (QUICK_OVERRIDES on studies/quick.toml), no cold run.
        reps: repeats of each timed run (median; default 1).
        study, overrides: the workload (default studies/quick.toml as it is; quick: shrunk).
        cold: also the cold-cache run (default: not quick).
        table1_seeds: > 0: also re-time Table I with this many seeds on 2 workers.
        table1_archive, table1_store: the recorded Table I run.
        wait_idle: wait up to this many seconds for a quiet machine before the timed runs.
        workdir: where the fresh run directories go (default a temporary directory, removed).
        table1_only: no study runs: the compile probe and the recorded Table I split only.
    """
    reps = reps or 1
    cold = (not quick) if cold is None else cold
    study = Path(study) if study is not None else QUICK_STUDY
    if overrides is None:
        overrides = list(QUICK_OVERRIDES) if quick else []
    res: dict[str, Any] = {"benchmark": "study", "provenance": provenance(),
                           "workload": {"study": str(Path(study).resolve().relative_to(REPO))
                                        if Path(study).resolve().is_relative_to(REPO)
                                        else str(study), "overrides": list(overrides),
                                        "quick": quick, "reps": reps}}
    res["idle_wait"] = wait_for_idle(wait_idle, log) if wait_idle > 0 else None
    tmp = Path(workdir) if workdir else Path(tempfile.mkdtemp(prefix="repose-bench-study-"))
    tmp.mkdir(parents=True, exist_ok=True)
    try:
        # quick: the cache this environment uses (tests keep it warm); full: a private one,
        # filled by the probe, so that no one else's edit of engine/ recompiles mid-benchmark
        warm_cache = None if quick and not table1_only else tmp / "numba-warm"
        probed = TABLE1_STUDY if table1_only else study
        log(f"compile probe: the warm-up of {probed.name} in a fresh process"
            + ("" if warm_cache is None else " with an empty Numba cache, then with it present"))
        res["compile_probe"] = compile_probe(warm_cache, probed,
                                             () if table1_only else overrides)
        res["compile_probe"]["study"] = probed.name
        cw: dict[str, Any] = {
            "per_process_compile_s": res["compile_probe"].get("compile_s", math.nan),
            "per_process_compile_cpu_s": res["compile_probe"].get("compile_cpu_s", math.nan),
            "per_process_cache_load_s": res["compile_probe"]["load_s"]}
        runs: dict[str, list[dict[str, Any]]] = {"w1": [], "w2": [], "cold_w2": []}
        if not table1_only:
            _timed_runs(study, overrides, reps, cold, tmp, warm_cache, runs, log)
            res.update(_parallel_figures(runs, cw))
        res["cold_warm"] = cw
        if table1_archive is not None and Path(table1_archive).exists():
            t1rec = table1_recorded(Path(table1_archive), table1_store)
            extra = cw.get("cold_minus_warm_s", cw["per_process_compile_s"])
            t1rec["cold_estimate_s"] = t1rec["wall_s"] + extra  # NaN: nothing measured
            t1rec["cold_estimate_method"] = (
                "recorded warm wall time + " + ("the measured cold-minus-warm difference of the "
                                                "2-worker study run" if "cold_minus_warm_s" in cw
                                                else "the per-process compile time (probe)"))
            if table1_seeds > 0:
                log(f"table1 with {table1_seeds} seed(s) on 2 workers, load "
                    f"{load_average()[0]:.2f}")
                t1rec["retimed"] = table1_retime(table1_seeds, tmp / "table1_subset",
                                                 warm_cache, Path(table1_archive))
            res["table1"] = t1rec
        res["runs"] = [r for key in ("w1", "w2", "cold_w2") for r in runs[key]]
        timed = res["runs"] + ([res["table1"]["retimed"]] if "retimed" in res.get("table1", {})
                               else [])
        before = [r["load_before"][0] for r in timed] or [load_average()[0]]
        res["machine_idle"] = all(x < IDLE_LOAD for x in before)
        res["load_average_max_before_runs"] = max(before)
    finally:
        if workdir is None:
            shutil.rmtree(tmp, ignore_errors=True)
    return res


def _num(x: Any, digits: int = 1) -> str:
    """x with ``digits`` decimals; 'n/a' for None or NaN (not measured)."""
    return "n/a" if x is None or (isinstance(x, float) and not math.isfinite(x)) \
        else f"{x:.{digits}f}"


def _split_line(s: dict[str, Any]) -> str:
    return ", ".join(f"{k} {s[k]:.1f} s ({100 * s['fractions'][k]:.2g} %)"
                     for k in [*s["parts"], "overhead"])


def format_report(res: dict[str, Any]) -> str:
    """A short text report of a bench_study result."""
    cw, w = res["cold_warm"], res["workload"]
    lines = [f"machine idle before every run: {res['machine_idle']} (max 1-min load "
             f"{res['load_average_max_before_runs']:.2f})"]
    p = res.get("parallel")
    if p:
        lines += [f"workload: {w['study']} {' '.join(w['overrides'])} ({p['cases']} cases), "
                  f"medians of {w['reps']} run(s)",
                  f"1 worker {p['t1_s']:.1f} s, 2 workers {p['t2_s']:.1f} s: speed-up "
                  f"{p['speedup']:.2f}, efficiency {p['efficiency']:.2f} (utilisation of 2 "
                  f"workers while tasks ran {_num(p['utilisation_during_tasks_w2'], 2)})"]
        for key in ("split_w1", "split_w2"):
            lines.append(f"  {key} [core-s]: "
                         + ", ".join(f"{k} {v:.1f}" for k, v in p[key].items()))
    lines.append(f"compile per process {_num(cw['per_process_compile_s'])} s wall, "
                 f"{_num(cw.get('per_process_compile_cpu_s'))} s CPU (cache load "
                 f"{_num(cw['per_process_cache_load_s'])} s)")
    if "cold_s" in cw:
        lines.append(f"cold {cw['cold_s']:.1f} s vs warm {cw['warm_s']:.1f} s (2 workers): "
                     f"+{cw['cold_minus_warm_s']:.1f} s; parent warm-up "
                     f"{cw['parent_warm_up_cold_s']:.1f} s cold, "
                     f"{cw['parent_warm_up_warm_s']:.1f} s warm")
    t = res.get("table1")
    if t:
        lines.append(f"Table I (recorded, started {t['started_utc']}, {t['workers']} workers): "
                     f"{t['wall_s']:.0f} s warm, cold about {_num(t['cold_estimate_s'], 0)} s")
        lines.append("  [core-s] " + _split_line(t["split"]))
        if "retimed" in t:
            r = t["retimed"]
            lines.append(f"  re-timed subset ({r['cases']} cases): {r['wall_s']:.0f} s; recorded/"
                         f"now per case median {r['recorded_over_now_per_case']['median']:.2f}")
            lines.append("  [core-s] " + _split_line(r["split"]))
    return "\n".join(lines)


# ----------------------------------------------------------------------------- CLI


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The options of ``repose bench study`` (registered by ``bench.cli``)."""
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--quick", action="store_true", help="tiny study (4 cases, < 30 s), no cold run")
    p.add_argument("--reps", type=int, default=None, help="repeats of each timed run (median; "
                   "default 1)")
    p.add_argument("--out", default=None, help="also write the JSON object to this file")
    p.add_argument("--study", default=None, help="workload study file (default "
                   "studies/quick.toml)")
    p.add_argument("--set", dest="overrides", action="append", default=None,
                   metavar="KEY=VALUE", help="override a value of the workload study")
    p.add_argument("--cold", action=argparse.BooleanOptionalAction, default=None,
                   help="also run the study with an empty Numba cache (default: not --quick)")
    p.add_argument("--table1-seeds", type=int, default=0, metavar="N",
                   help="also re-time Table I with N seeds on 2 workers (N=1: 6 cases)")
    p.add_argument("--table1-only", action="store_true",
                   help="no study runs: the compile probe and the recorded Table I split")
    p.add_argument("--wait-idle", type=float, default=0.0, metavar="SECONDS",
                   help="wait up to this long for a 1-min load < 0.5 before the timed runs")


def _command(args: argparse.Namespace) -> str:
    parts = ["repose bench study"]
    for flag in ("json", "quick"):
        if getattr(args, flag):
            parts.append(f"--{flag}")
    if args.reps:
        parts.append(f"--reps {args.reps}")
    if args.study:
        parts.append(f"--study {args.study}")
    parts += [f"--set {o}" for o in args.overrides or []]
    if args.cold is not None:
        parts.append("--cold" if args.cold else "--no-cold")
    if args.table1_seeds:
        parts.append(f"--table1-seeds {args.table1_seeds}")
    if args.table1_only:
        parts.append("--table1-only")
    if args.wait_idle:
        parts.append(f"--wait-idle {args.wait_idle:g}")
    if args.out:
        parts.append(f"--out {args.out}")
    return " ".join(parts)


def run(args: argparse.Namespace) -> int:
    """Entry point of ``repose bench study``."""
    res = jsonable(bench_study(args.quick, args.reps, args.study, args.overrides, args.cold,
                                args.table1_seeds, wait_idle=args.wait_idle,
                                table1_only=args.table1_only))
    res["command"] = _command(args)
    return emit(res, args.out, args.json, format_report)
