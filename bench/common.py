"""Shared pieces of the ``repose bench accuracy`` and ``repose bench stability`` benchmarks.

Contract: small scenes built from the public engine API (``scene_packing``, ``pressed_patch``),
provenance of a benchmark run (``provenance``: git commit, whether ``engine/`` differs from it,
versions, machine load), CPU-time measurement (``cpu_timer``) and JSON helpers. Nothing here
reads a study file; nothing writes outside the paths it is given.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import platform
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from functools import lru_cache
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import numpy as np

if TYPE_CHECKING:  # the engine is imported where it is used (start-up time of `repose`)
    from engine.detection import DetectorSettings
    from engine.params import Integrator
    from engine.preparation import Method


REPO = Path(__file__).resolve().parent.parent
RADIUS = 0.4  # SPEC §1 element radius r_g [length]
DIAMETER = 2.0 * RADIUS

# small dense scenes: shape n -> (box width, box height) for ~100 elements on the lattice
SMALL_BOX = (8.0, 14.0)


def reference_detector(**overrides: Any) -> DetectorSettings:
    """The detector every committed benchmark result was made with: 'fraction' (2 % of the
    elements displaced by r_g/4), the tilt stopping at its answer. The surface detector is the
    default since issue 12 (engine.detection); the benchmarks keep measuring what they measured.
    """
    from engine import DetectorSettings

    return DetectorSettings(**{"kind": "fraction", "record_all": False, **overrides})


def log_stderr(msg: str) -> None:
    """Progress printer of the benchmarks (stderr, flushed)."""
    print(msg, file=sys.stderr, flush=True)


def _git(*args: str) -> str:
    try:
        return subprocess.run(["git", "-C", str(REPO), *args], capture_output=True, text=True,
                              timeout=20).stdout.strip()
    except OSError:
        return ""


def engine_digest() -> str:
    """sha256 (first 12 hex digits) of the engine's .py files as imported now."""
    import engine

    root = Path(engine.__file__).resolve().parent
    h = hashlib.sha256()
    for f in sorted(root.glob("*.py")):
        h.update(f.name.encode())
        h.update(f.read_bytes())
    return h.hexdigest()[:12]


def provenance() -> dict[str, Any]:
    """Commit, engine state and machine of a benchmark run (JSON-ready)."""
    import numba

    import engine

    dirty = _git("status", "--porcelain", "--", "engine")
    try:
        load = os.getloadavg()
    except OSError:  # pragma: no cover - platforms without getloadavg
        load = (math.nan, math.nan, math.nan)
    return {
        "git_commit": _git("rev-parse", "--short", "HEAD") or "unknown",
        "engine_path": str(Path(engine.__file__).resolve().parent),
        "engine_uncommitted_changes": bool(dirty),
        "engine_digest": engine_digest(),
        "python": platform.python_version(),
        "numba": numba.__version__,
        "numpy": np.__version__,
        "cpu_count": os.cpu_count(),
        "load_average_1_5_15": [float(x) for x in load],
        "started_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }


@contextmanager
def cpu_timer() -> Iterator[dict[str, float]]:
    """Measure the process CPU time [s] and wall time [s] of a block (keys 'cpu', 'wall').

    CPU time is what the work-precision figures use: on a shared machine the wall time of a
    single-threaded run grows with the load, its CPU time much less.
    """
    out: dict[str, float] = {}
    c0, w0 = time.process_time(), time.perf_counter()
    try:
        yield out
    finally:
        out["cpu"] = time.process_time() - c0
        out["wall"] = time.perf_counter() - w0


@lru_cache(maxsize=32)
def _cached_packing(n: int, method: str, n_elements: int, width: float, height: float, seed: int,
                    dt: float, integrator: str, feed_rate: float) -> Any:
    from engine import Box, ContactParams, PrepareSettings, RunParams, linear_nmer, prepare

    return prepare(Box(width=width, height=height), linear_nmer(n, DIAMETER), ContactParams(),
                   RunParams(dt=dt, integrator=cast("Integrator", integrator)),
                   # 'model': the pile is prepared at (dt, integrator), as these benchmarks say
                   PrepareSettings(method=cast("Method", method), n_elements=n_elements,
                                   feed_rate=feed_rate, prep_integrator="model"),
                   seed=seed)


def scene_packing(n: int = 1, method: str = "lattice", n_elements: int = 100,
                  box: tuple[float, float] = SMALL_BOX, seed: int = 0, dt: float = 0.01,
                  integrator: str = "euler", feed_rate: float = 0.1) -> Any:
    """A small packing of n-mers at rest (SPEC defaults), prepared once per process.

    Args:
        n: elements per grain (1 monomer, 2 dimer, ...).
        method: 'lattice' or 'drop' (engine.prepare).
        n_elements: mobile elements wanted.
        box: (width, height) of the lined box [length].
        seed, dt [time], integrator, feed_rate [1/time]: of the preparation.

    Returns:
        engine.Packing (shared: copy its state before running it).
    """
    return _cached_packing(int(n), method, int(n_elements), float(box[0]), float(box[1]),
                           int(seed), float(dt), integrator, float(feed_rate))


def pressed_patch(rows: int = 5, cols: int = 6, spacing: float = 0.78, jitter: float = 0.005,
                  seed: int = 0) -> Any:
    """Monomers on a triangular patch pressed to ``spacing`` in a lined box (loaded patch).

    Spacing 0.78 is an overlap of 0.02 (2.5 % of a diameter) on every bond; a uniform jitter of
    ``jitter`` [length] per coordinate seeds every mode. The patch rests on a floor lining and
    is held by side linings at spacing 2 r_g (the scene that set engine.stability.VERLET_SAFETY).

    Returns:
        engine.State with rows x cols mobile monomers.
    """
    from engine import build_state, linear_nmer

    rng = np.random.default_rng(seed)
    h = spacing * math.sqrt(3.0) / 2.0
    pts = np.array([[RADIUS + c * spacing + 0.5 * spacing * (r % 2), RADIUS + r * h]
                    for r in range(rows) for c in range(cols)])
    pts = pts + rng.uniform(-jitter, jitter, pts.shape)
    width = (cols - 0.5) * spacing + DIAMETER
    height = (rows - 1) * h + DIAMETER
    floor = [[x, -RADIUS] for x in np.arange(-RADIUS, width + DIAMETER, DIAMETER)]
    left = [[-RADIUS, y] for y in np.arange(RADIUS, height + DIAMETER, DIAMETER)]
    right = [[width + RADIUS, y] for y in np.arange(RADIUS, height + DIAMETER, DIAMETER)]
    walls = np.array(floor + left + right)
    mono = linear_nmer(1, DIAMETER)
    return build_state([mono] * len(pts), pts, np.zeros(len(pts)), walls,
                       np.zeros(len(walls), dtype=np.int64), 1.0, RADIUS)


def median(values: list[float]) -> float:
    """Median of a non-empty list (float)."""
    return float(np.median(np.asarray(values, dtype=np.float64)))


def pareto_front(points: list[tuple[float, float, Any]]) -> list[Any]:
    """Labels of the points (cost, error, label) that no other point beats in both.

    A point is on the front when no other point has cost <= and error <= with one of them <.
    """
    out = []
    for c, e, lab in points:
        dominated = any((c2 <= c and e2 <= e) and (c2 < c or e2 < e) for c2, e2, _ in points)
        if not dominated:
            out.append(lab)
    return out


def finite_or(x: float, default: float = 0.0) -> float:
    """x if finite else default (keeps NaN/inf out of archives and JSON)."""
    return float(x) if math.isfinite(x) else float(default)



def jsonable(x: Any) -> Any:
    """Plain JSON values: str keys, lists for arrays and tuples, Python scalars, None for non-finite
    floats (JSON has no NaN)."""
    if isinstance(x, dict):
        return {str(k): jsonable(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return jsonable(x.tolist())
    if isinstance(x, np.generic):
        return jsonable(x.item())
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def emit(res: dict[str, Any], out: str | None, as_json: bool, report: Any) -> int:
    """The end of every ``repose bench`` command: write ``res`` to ``out`` (indented JSON) when
    given, print one JSON object (``as_json``) or ``report(res)``; exit code 0."""
    if out:
        Path(out).write_text(json.dumps(res, indent=1) + "\n")
    print(json.dumps(res) if as_json else report(res))
    return 0
