"""The default step's two passes timed apart on a bench scene: the half-list forces
(``_forces_half``) and the Euler update (``_euler_all``; ``_euler_points`` too where every grain
is one element), CPU ns per element, 20,000 calls a repeat, 4 repeats (the first compiles).

    PYTHONPATH=. python3 benchmarks/pair_loop/step_parts.py mono_700_settled dimer_700_settled
"""

import sys
import time

import numpy as np
from numba import njit

from bench.engine import SCENES, load_scene, prepare_scene
from engine import ContactParams, RunParams, Simulation
from engine.kernels import JIT_FLAGS, _euler_all, _euler_points, _forces_half, _split_half


@njit(**JIT_FLAGS)
def loop_euler_all(n, dt, gs, bo, im, ii, f, pos, vel, com, ang, cv, om, acc, al, pr, ovl):
    s = 0
    for _ in range(n):
        a, _b, _c = _euler_all(dt, gs, bo, im, ii, f, pos, vel, com, ang, cv, om, acc, al, pr,
                               ovl, 1e9)
        s += a
    return s


@njit(**JIT_FLAGS)
def loop_euler_points(n, dt, im, f, pos, vel, com, cv, acc, pr):
    s = 0
    for _ in range(n):
        a, _b = _euler_points(dt, im, f, pos, vel, com, cv, acc, pr, 1e9)
        s += a
    return s


@njit(**JIT_FLAGS)
def loop_forces(n, pos, vel, mm, mw, nm, planes, p, force, ovl):
    s = 0.0
    for _ in range(n):
        s += _forces_half(pos, vel, mm, mw, nm, planes, p, 0.0, -1.0, False, force, ovl)
    return s


def main() -> None:
    reps = 20000
    for key in sys.argv[1:]:
        path, _ = prepare_scene(key)
        sim = Simulation(load_scene(path, SCENES[key][0]), ContactParams(), RunParams(dt=0.01))
        sim.run(200)
        s = sim.state
        start, idx = sim.neighbor_list()
        mm, mw = _split_half(start, idx, s.n_mobile)
        n = s.n_mobile
        f = np.zeros((n, 2))
        ovl = np.zeros(n)
        # dt = 0: the Euler passes do all their work and move nothing
        args = (s.grain_start, s.body_offset, 1.0 / s.mass, s.inertia, f, s.pos.copy(),
                s.vel.copy(), s.com.copy(), s.angle.copy(), s.com_vel.copy(), s.omega.copy(),
                np.zeros_like(s.com), np.zeros(len(s.mass)), s.pos.copy(), ovl)
        for _ in range(4):
            t0 = time.process_time()
            loop_forces(reps, s.pos, s.vel, mm, mw, n, s.planes, sim.kp, f, ovl)
            t1 = time.process_time()
            loop_euler_all(reps, 0.0, *args)
            t2 = time.process_time()
            out = (f"{key}: forces {1e9 * (t1 - t0) / reps / n:.2f} ns/el, "
                   f"euler_all {1e9 * (t2 - t1) / reps / n:.2f}")
            if len(s.mass) == n:
                loop_euler_points(reps, 0.0, 1.0 / s.mass, f, s.pos.copy(), s.vel.copy(),
                                  s.com.copy(), s.com_vel.copy(), np.zeros_like(s.com),
                                  s.pos.copy())
                out += f", euler_points {1e9 * (time.process_time() - t2) / reps / n:.2f}"
            print(out)


if __name__ == "__main__":
    main()
