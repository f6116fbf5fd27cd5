"""Determinism and equivalence of the execution paths (style §3.7, §5.4).

* The parallel force loop gathers over a full list with one writer per row in a fixed order,
  so results are bit-identical for any thread count and equal the serial full-list gather.
* The serial half list with Newton's third law sums the same pair terms in another order:
  trajectories agree to rounding. The dense damped cluster used here does not amplify rounding
  (measured ≤ 4e-15 after 1000 steps); we allow 1e-11 [length], while one missed or doubled
  force evaluation would move elements by ~F dt²/m ~ 1e-5.
* The Verlet step is split at a neighbour rebuild (drift, rebuild, then the force and kick are
  resumed): a run with a tiny skin (a rebuild every few steps) must follow the same trajectory
  as one whose list never goes stale, to the same rounding tolerance.
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from scenes import DIMER, MONOMER, grains, triangular_patch

import engine
from engine import INTEGRATORS, ContactParams, RunParams, Simulation

FIELDS = ("pos", "vel", "com", "angle", "com_vel", "omega")
ROUNDING = 1e-11  # [length] and [length/time]; see module docstring


def _cluster(seed: int = 5):
    """A 4 × 5 triangular patch pressed 2.5 % below contact spacing in a lined box, one grain in
    four a dimer, random velocities and spins; SPEC default forces (gravity and drag on)."""
    rng = np.random.default_rng(seed)
    centres, walls = triangular_patch(4, 5, 0.78, rng, jitter=0.01)
    shapes, coms = [], []
    k = 0
    while k < len(centres):
        if k % 4 == 1 and (k + 1) % 5 != 0:
            shapes.append(DIMER)
            coms.append(0.5 * (centres[k] + centres[k + 1]))
            k += 2
        else:
            shapes.append(MONOMER)
            coms.append(centres[k])
            k += 1
    n = len(shapes)
    st = grains(shapes, coms, walls=walls, com_vel=rng.normal(0, 0.3, (n, 2)),
                omega=rng.normal(0, 0.3, n))
    return st, ContactParams()


def _run(st, integrator: str, steps: int = 400, **run):
    sim = Simulation(st, ContactParams(), RunParams(integrator=integrator, **run))
    sim.run(steps)
    return sim


def _max_diff(a, b) -> float:
    return max(float(np.max(np.abs(getattr(a, f) - getattr(b, f)))) for f in FIELDS)


def _identical(a, b) -> bool:
    return all(np.array_equal(getattr(a, f), getattr(b, f)) for f in FIELDS)


_SCRIPT = textwrap.dedent(
    """
    import sys
    import numba
    import numpy as np
    from engine import RunParams, Simulation
    from test_determinism import FIELDS, _cluster

    integrator, out = sys.argv[1], sys.argv[2]
    st, contact = _cluster()
    sim = Simulation(st, contact, RunParams(integrator=integrator, parallel=True))
    sim.run(300)
    np.savez(out, threads=numba.get_num_threads(), **{f: getattr(st, f) for f in FIELDS})
    """
)


@pytest.mark.parametrize("integrator", INTEGRATORS)
def test_parallel_path_independent_of_thread_count(integrator, tmp_path):
    """RunParams(parallel=True) with NUMBA_NUM_THREADS = 1 and 2, in fresh processes: the final
    states are bit-identical."""
    script = tmp_path / "run.py"
    script.write_text(_SCRIPT)
    here = Path(__file__).resolve().parent
    engine_root = Path(engine.__file__).resolve().parent.parent
    path = os.pathsep.join([str(engine_root), str(here), str(here.parent)])
    results = {}
    for threads in (1, 2):
        env = dict(os.environ, NUMBA_NUM_THREADS=str(threads), PYTHONPATH=path)
        out = tmp_path / f"state_{threads}.npz"
        proc = subprocess.run(
            [sys.executable, str(script), integrator, str(out)],
            cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300,
        )
        assert proc.returncode == 0, proc.stderr[-3000:]
        results[threads] = np.load(out)
    assert int(results[1]["threads"]) == 1
    assert int(results[2]["threads"]) == 2
    for f in FIELDS:
        assert np.array_equal(results[1][f], results[2][f]), f
    assert np.all(np.isfinite(results[1]["pos"]))


@pytest.mark.parametrize("integrator", INTEGRATORS)
def test_serial_full_list_equals_parallel_bitwise(integrator):
    st, _ = _cluster()
    a = _run(st.copy(), integrator, parallel=False, newton3=False).state
    b = _run(st.copy(), integrator, parallel=True).state
    assert _identical(a, b)


@pytest.mark.parametrize("integrator", INTEGRATORS)
def test_half_list_differs_from_full_only_by_rounding(integrator):
    st, _ = _cluster()
    a = _run(st.copy(), integrator, 1000, newton3=True).state
    b = _run(st.copy(), integrator, 1000, newton3=False).state
    assert _max_diff(a, b) <= ROUNDING
    # the runs did something: elements moved well beyond the tolerance
    assert float(np.max(np.abs(a.pos - st.pos))) > 0.05


@pytest.mark.parametrize("mode", [{"newton3": True}, {"newton3": False}, {"parallel": True}],
                         ids=["half", "full", "parallel"])
@pytest.mark.parametrize("integrator", INTEGRATORS)
def test_same_initial_state_gives_identical_run(integrator, mode):
    st, _ = _cluster()
    a = _run(st.copy(), integrator, **mode).state
    b = _run(st.copy(), integrator, **mode).state
    assert _identical(a, b)
    assert a.step == b.step == 400 and a.time == b.time


@pytest.mark.parametrize("newton3", [True, False], ids=["half", "full"])
@pytest.mark.parametrize("integrator", INTEGRATORS)
def test_rebuilds_do_not_change_the_trajectory(integrator, newton3):
    """Skin 0.01 (a rebuild whenever an element moved 0.005, > 100 rebuilds in 1000 steps,
    each 'verlet' one resumed mid-step) against skin 20 (the list never goes stale)."""
    st, _ = _cluster()
    small = _run(st.copy(), integrator, 1000, skin=0.01, newton3=newton3)
    huge = _run(st.copy(), integrator, 1000, skin=20.0, newton3=newton3)
    assert small.counters.rebuilds > 100
    assert huge.counters.rebuilds == 1
    assert _max_diff(small.state, huge.state) <= ROUNDING
    assert small.state.step == huge.state.step == 1000


@pytest.mark.parametrize("integrator", INTEGRATORS)
def test_chunked_run_equals_single_run(integrator):
    """run(1000) and ten run(100) calls (and recorders every 7 steps) give the same state:
    the chunking of the run loop is invisible."""

    class Nothing:
        every = 7

        def record(self, sim):
            pass

    st, _ = _cluster()
    a = _run(st.copy(), integrator, 1000).state
    sim = Simulation(st.copy(), ContactParams(), RunParams(integrator=integrator))
    for _ in range(10):
        sim.run(100, recorders=[Nothing()])
    assert _identical(a, sim.state)
