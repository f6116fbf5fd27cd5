"""Make awake.npz: piles of the engine before sleeping existed, to check that RunParams.sleep =
False is that engine bit for bit (tests/engine/test_sleeping.py).

Run with the code before sleeping (repose commit 05de40e):
    mkdir /tmp/before && git archive 05de40e | tar -x -C /tmp/before && PYTHONPATH=/tmp/before \
        python3 tests/reference/make_awake.py tests/reference/awake.npz
"""

from __future__ import annotations

import math
import sys

import numpy as np

from engine import Box, ContactParams, PrepareSettings, Simulation, linear_nmer, prepare


def piles() -> dict[str, np.ndarray]:
    """Dropped dimer piles (stream, the default Euler drop) without and with static friction
    (mu = 0.3), each then tilted 25° for 2000 steps of the model's default Euler half list."""
    out: dict[str, np.ndarray] = {}
    box = Box(8.0, 10.0)
    for label, contact in (("viscous", ContactParams()), ("mu", ContactParams(mu=0.3))):
        drop = prepare(box, linear_nmer(2, 0.8), contact,
                       settings=PrepareSettings(n_elements=40, max_time=3000.0), seed=3)
        out[f"{label}_drop_pos"] = drop.state.pos.copy()
        state = drop.state.copy()
        state.gravity_angle = math.radians(25.0)
        Simulation(state, contact).run(2000)
        out[f"{label}_tilted_pos"] = state.pos.copy()
        out[f"{label}_tilted_vel"] = state.vel.copy()
    return out


if __name__ == "__main__":
    np.savez(sys.argv[1], **piles())
