"""Engine-test configuration.

Warm-up order (engine bug, see test_cache_bug.py): with some on-disk Numba caches a process
whose *first* kernel call is ``kernels.compute_forces`` (Simulation.forces, or the Verlet
start-up) segfaults, while the same cache works once ``kernels.advance`` has run. A segfault
cannot be marked xfail, so the session runs one ``advance`` first; the bug itself is
reproduced in subprocesses with a private cache by test_cache_bug.py.
"""

from __future__ import annotations

import numpy as np
import pytest


@pytest.fixture(scope="session", autouse=True)
def _advance_first():
    from engine import RunParams, Simulation, build_state, linear_nmer

    m = linear_nmer(1, 0.8)
    st = build_state(
        [m, m], np.array([[0.0, 0.0], [0.7, 0.0]]), np.zeros(2), np.zeros((0, 2)),
        np.zeros(0, np.int64), 1.0, 0.4,
    )
    Simulation(st, run=RunParams()).run(1)
