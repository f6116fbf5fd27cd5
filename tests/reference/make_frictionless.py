"""Make frictionless.npz: piles of the frictionless model, to check that mu = 0 is that model
bit for bit after static friction was added (tests/engine/test_friction.py).

Run with the code before static friction (repose commit 78d725d):
    git worktree add /tmp/before 78d725d && PYTHONPATH=/tmp/before python3 \
        tests/reference/make_frictionless.py tests/reference/frictionless.npz
"""

from __future__ import annotations

import math
import sys

import numpy as np

from engine import Box, ContactParams, PrepareSettings, RunParams, Simulation, linear_nmer, prepare


def piles() -> dict[str, np.ndarray]:
    """A dropped dimer pile (stream, Euler half list), the same tilted 25° for 3000 steps by the
    model's Euler with the parallel full list, and a lattice trimer pile (FIRE)."""
    out: dict[str, np.ndarray] = {}
    box = Box(8.0, 10.0)
    drop = prepare(box, linear_nmer(2, 0.8), settings=PrepareSettings(n_elements=40,
                                                                     max_time=3000.0), seed=3)
    out["drop_pos"] = drop.state.pos.copy()
    state = drop.state.copy()
    state.gravity_angle = math.radians(25.0)
    sim = Simulation(state, ContactParams(), RunParams(parallel=True))
    sim.run(3000)
    out["tilted_pos"] = state.pos.copy()
    out["tilted_vel"] = state.vel.copy()
    lattice = prepare(box, linear_nmer(3, 0.8), settings=PrepareSettings(method="lattice",
                                                                        n_elements=48), seed=1)
    out["lattice_pos"] = lattice.state.pos.copy()
    return out


if __name__ == "__main__":
    np.savez(sys.argv[1], **piles())
