"""Numba on-disk cache: the order in which processes fill it must not matter (style §3.4–3.8).

Regression test. ``kernels.compute_forces`` used to reach the ``parallel=True`` loop
``_forces_parallel`` through ``_forces``: when process A compiled ``advance`` alone and process B
loaded it from the cache and compiled ``compute_forces`` on top, a fresh process C whose first
kernel call was ``compute_forces`` (``Simulation.forces()``, or the Verlet start-up in
``Simulation.__init__``) died with a segmentation fault — the pattern of numba issue #8578
(a cached outer function calling a parallel inner one, failing only when loaded from the cache).
Fixed in 67e618f (compute_forces uses the serial gather only). Run in subprocesses with a private
NUMBA_CACHE_DIR, so the project's cache is not touched; it costs three cold compiles (~15 s).
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import engine

_SCRIPT = textwrap.dedent(
    """
    import sys
    import numpy as np
    from engine import ContactParams, RunParams, Simulation, build_state, linear_nmer

    m = linear_nmer(1, 0.8)
    st = build_state([m, m], np.array([[0.0, 0.0], [0.7, 0.0]]), np.zeros(2),
                     np.zeros((0, 2)), np.zeros(0, np.int64), 1.0, 0.4)
    sim = Simulation(st, ContactParams(), RunParams())
    for what in sys.argv[1:]:
        if what == "run":
            sim.run(5)
        else:
            f = sim.forces()
            assert np.all(np.isfinite(f))
    print("ok")
    """
)


def test_cache_fill_order_does_not_crash(tmp_path):
    script = tmp_path / "step.py"
    script.write_text(_SCRIPT)
    engine_root = Path(engine.__file__).resolve().parent.parent
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "cache"), PYTHONPATH=str(engine_root))

    def step(*what: str) -> subprocess.CompletedProcess:
        return subprocess.run(
            [sys.executable, str(script), *what], cwd=tmp_path, env=env,
            capture_output=True, text=True, timeout=600,
        )

    a = step("run")  # A: compiles advance alone
    assert a.returncode == 0, a.stderr[-2000:]
    b = step("run", "forces")  # B: advance from the cache, compute_forces compiled
    assert b.returncode == 0, b.stderr[-2000:]
    c = step("forces")  # C: compute_forces first, from the cache
    assert c.returncode == 0, f"process C died with return code {c.returncode}"
