"""Sleeping grains (kernels section 10, RunParams.sleep): off is the engine before it, bit for
bit; a sleeping pile wakes when a falling grain hits it and then follows the awake run; gravity
turning beyond the threshold wakes it; thread-independent; refusals name their key."""

from __future__ import annotations

import math
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from engine import (
    Box,
    ContactParams,
    ParameterError,
    PrepareSettings,
    RunParams,
    Simulation,
    TiltSettings,
    build_state,
    linear_nmer,
    prepare,
    tilt,
    wall_elements,
)
from engine.scene import wall_planes

REFERENCE = Path(__file__).resolve().parent.parent / "reference" / "awake.npz"
R_G = 0.4
MONOMER = linear_nmer(1, 2 * R_G)
# a sleeping run (the default thresholds), with the engine's overlap and energy checks
SLEEP = RunParams(sleep=True)


def test_sleep_off_is_the_engine_before_it_bit_for_bit():
    """Piles made by the code before sleeping (tests/reference/make_awake.py), made again with
    sleep = False (the default): a drop without and with static friction and a tilted run."""
    ref = np.load(REFERENCE)
    box = Box(8.0, 10.0)
    for label, contact in (("viscous", ContactParams()), ("mu", ContactParams(mu=0.3))):
        drop = prepare(box, linear_nmer(2, 0.8), contact,
                       settings=PrepareSettings(n_elements=40, max_time=3000.0), seed=3)
        assert np.array_equal(drop.state.pos, ref[f"{label}_drop_pos"])
        state = drop.state.copy()
        state.gravity_angle = math.radians(25.0)
        Simulation(state, contact, RunParams(sleep=False)).run(2000)
        assert np.array_equal(state.pos, ref[f"{label}_tilted_pos"])
        assert np.array_equal(state.vel, ref[f"{label}_tilted_vel"])


def _crystal_and_a_falling_grain(mu: float = 0.0) -> tuple[object, ContactParams]:
    """A minimised monomer crystal (60 elements, residual forces <= 1e-4 of a weight) and one
    monomer 3 length units above its top, falling at rest."""
    contact = ContactParams(mu=mu)
    box = Box(8.0, 12.0)
    pk = prepare(box, MONOMER, contact, settings=PrepareSettings(method="lattice",
                                                                  n_elements=60), seed=0)
    s = pk.state
    top = float(s.pos[: s.n_mobile, 1].max())
    coms = np.concatenate([s.com, [[3.9, top + 3.0]]])
    wall_pos, wall_id = wall_elements(box, R_G)
    state = build_state([MONOMER] * (s.n_grain + 1), coms, np.zeros(s.n_grain + 1), wall_pos,
                        wall_id, 1.0, R_G, wall_planes(box))
    return state, contact


@pytest.mark.parametrize("mu", [0.0, 0.3])
def test_a_falling_grain_wakes_the_sleeping_pile_and_follows_the_awake_run(mu):
    """The crystal falls asleep while the grain falls (hold 3 of ~300 time units of fall); the
    impact (8e-3, faster than wake_speed) wakes the grain it hits, its island and, by their
    load changes, the grains below. The falling grain's trajectory then follows the run with
    every grain awake within 7.5e-4 [length] (0.2 % of r_g): the frozen grains differ from the
    awake run's by the elastic give of a load change below wake_force = 3 weights,
    3 M g / k_g m = 3.75e-4 per contact; the bound allows two such contacts (seen: 9e-5 for
    the grain, 1.3e-4 for the pile)."""
    state, contact = _crystal_and_a_falling_grain(mu)
    awake = state.copy()
    asleep = state.copy()
    sim_a = Simulation(awake, contact, RunParams())
    sim_s = Simulation(asleep, contact, SLEEP)
    falling = state.n_grain - 1
    n_pile = state.n_grain - 1
    largest = 0.0
    saw_asleep = saw_woken = False
    for _ in range(250):  # 250 x 200 steps of 0.01: the fall (~300) and 200 after it
        sim_a.run(200)
        sim_s.run(200)
        in_pile = int(np.count_nonzero(asleep.asleep[:n_pile]))
        saw_asleep |= in_pile == n_pile and asleep.asleep[falling] == 0
        saw_woken |= saw_asleep and in_pile < n_pile
        largest = max(largest, float(np.hypot(*(awake.com[falling] - asleep.com[falling]))))
    assert saw_asleep, "the pile never slept while the grain fell"
    assert saw_woken, "the impact woke no grain of the pile"
    assert awake.com[falling, 1] < state.com[falling, 1] - 2.5  # it did land
    assert largest < 7.5e-4
    # the pile as a whole: every grain within the same bound
    assert float(np.max(np.hypot(*(awake.com - asleep.com).T))) < 7.5e-4


def test_a_pile_asleep_wakes_when_gravity_turns_beyond_wake_force():
    """Gravity is part of a sleeper's load: turning it by theta changes the load by 2 M g
    sin(theta / 2); with wake_force = 0.05 a turn of 2° (0.035 weights) leaves the pile asleep
    and a turn of 5° (0.087) wakes every grain."""
    state, contact = _crystal_and_a_falling_grain()
    run = RunParams(sleep=True, wake_force=0.05)
    sim = Simulation(state, contact, run)
    sim.run(2000)
    n_pile = state.n_grain - 1
    assert int(np.count_nonzero(state.asleep[:n_pile])) == n_pile
    state.gravity_angle = math.radians(2.0)
    sim.run(1)
    assert int(np.count_nonzero(state.asleep[:n_pile])) == n_pile
    state.gravity_angle = math.radians(5.0)
    sim.run(1)
    assert int(np.count_nonzero(state.asleep[:n_pile])) == 0


def test_sleeping_drop_is_the_same_for_one_and_two_threads(tmp_path):
    """A sleeping drop in subprocesses with NUMBA_NUM_THREADS = 1 and 2: the same bits."""
    script = tmp_path / "drop.py"
    script.write_text(textwrap.dedent("""
        import sys
        import numpy as np
        from engine import Box, ContactParams, PrepareSettings, linear_nmer, prepare
        pk = prepare(Box(8.0, 10.0), linear_nmer(2, 0.8), ContactParams(mu=float(sys.argv[2])),
                     settings=PrepareSettings(n_elements=40, prep_sleep=True), seed=3)
        np.save(sys.argv[1], pk.state.pos)
    """))
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[2])}
    for mu in ("0.0", "0.3"):
        out = []
        for threads in ("1", "2"):
            path = tmp_path / f"pos_{mu}_{threads}.npy"
            subprocess.run([sys.executable, str(script), str(path), mu], check=True,
                           env={**env, "NUMBA_NUM_THREADS": threads}, timeout=600)
            out.append(np.load(path))
        assert np.array_equal(out[0], out[1])


def test_sleeping_drop_is_not_the_awake_drop_and_ends_awake():
    """Not vacuous: the sleeping drop takes another path (grains frozen), and the packing it
    returns has every grain awake (a packing is at rest; sleeping is the drop's business)."""
    box = Box(8.0, 10.0)
    off = prepare(box, linear_nmer(2, 0.8), settings=PrepareSettings(n_elements=40), seed=3)
    on = prepare(box, linear_nmer(2, 0.8), settings=PrepareSettings(n_elements=40,
                                                                    prep_sleep=True), seed=3)
    assert not np.array_equal(off.state.pos, on.state.pos)
    assert on.info.settled == 1
    assert not on.state.asleep.any() and not on.state.rest_time.any()


@pytest.mark.parametrize(("kw", "key"), [
    ({"integrator": "verlet"}, "integrator"),
    ({"dynamics": "overdamped"}, "dynamics"),
    ({"parallel": True}, "parallel"),
])
def test_sleep_refuses_the_schemes_it_does_not_integrate(kw, key):
    state, contact = _crystal_and_a_falling_grain()
    with pytest.raises(ParameterError) as e:
        Simulation(state, contact, RunParams(sleep=True, **kw))
    assert e.value.owner == "RunParams" and e.value.name == "sleep"
    assert key in str(e.value)


@pytest.mark.parametrize("name", ["sleep_speed", "sleep_force", "sleep_hold", "wake_speed",
                                  "wake_force"])
def test_sleep_thresholds_must_be_positive(name):
    with pytest.raises(ParameterError) as e:
        RunParams(**{name: 0.0})
    assert e.value.name == name


def test_a_dynamic_tilt_refuses_sleeping_grains():
    pk = prepare(Box(8.0, 10.0), MONOMER, settings=PrepareSettings(method="lattice",
                                                                    n_elements=40), seed=0)
    with pytest.raises(ParameterError) as e:
        tilt(pk, run=SLEEP, settings=TiltSettings(mode="steps"))
    assert e.value.name == "sleep"
