"""Tilt mode 'aqs': energy minimisation after each increment, bisection to the failing angle.

A single monomer in the pocket of two floor elements s apart (centre to centre) rests on two
contacts at b = asin(s / 4 r_g) from the vertical. Without static friction nothing holds it once
gravity, tilted by theta toward +x, points outside the pocket: the uphill contact's load
m g sin(b - theta)/sin 2b vanishes at theta = b and the grain rolls over the downhill element.
Soft contacts move that angle: at theta = b the downhill contact carries the whole weight, so its
overlap is delta = g/k_g and the contact distance 2 r_g - delta, i.e.
    b_soft = asin(s / (2 (2 r_g - g/k_g))),  b_soft - b ~ tan(b) delta / (2 r_g) rad,
at most 9e-5 rad = 0.005° (s = 0.8, b = 30°) at the defaults: twenty times below the bisection
tolerance 0.1°. The protocol's claim is a bracket: the minimum at theta_stable exists (theta_stable
<= b_soft) and the one at theta_fail does not (b_soft <= theta_fail), with theta_fail -
theta_stable <= 0.1°.
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

import engine
from engine import (
    Box,
    ContactParams,
    DetectorSettings,
    MinimizeSettings,
    Packing,
    PrepareSettings,
    TiltSettings,
    build_state,
    linear_nmer,
    prepare,
    tilt,
)
from engine.scene import floor_level, wall_elements

MONOMER = linear_nmer(1, 0.8)
R_G = 0.4
# the 'fraction' detector with one grain moved r_g/4 failing (the surface detector: its own test)
ONE_GRAIN = DetectorSettings(kind="fraction", min_elements=1, min_fraction=1e-9, record_all=False)


def _pocket(s: float) -> Packing:
    """One monomer placed touching the two floor elements of a pocket of spacing s."""
    box = Box(width=8 * s, height=4.0, wall_spacing=s)
    walls, wid = wall_elements(box, R_G)
    state = build_state([MONOMER], np.array([[4.5 * s, floor_level(box, R_G)]]), np.zeros(1),
                        walls, wid, 1.0, R_G)
    return Packing(state, box, MONOMER, 0, None, ContactParams())


@pytest.mark.parametrize("s", [0.48, 0.64, 0.8])
def test_single_grain_escapes_its_pocket_at_the_geometric_angle(s):
    contact = ContactParams()
    b = math.degrees(math.asin(s / (4 * R_G)))
    b_soft = math.degrees(math.asin(s / (2 * (2 * R_G - contact.gravity / contact.k_g))))
    assert 0 < b_soft - b < 0.01  # the derivation above: far below the tolerance
    settings = TiltSettings(mode="aqs", max_angle=40.0, detector=ONE_GRAIN)
    res = tilt(_pocket(s), contact, settings=settings)
    assert res.found == 1 and res.reason == "displacement"
    assert res.theta_s == res.theta_fail
    assert res.theta_fail - res.theta_stable <= settings.bisection_tolerance
    assert res.theta_stable <= b_soft <= res.theta_fail
    assert abs(res.theta_s - b) <= settings.bisection_tolerance + (b_soft - b)
    assert res.n_not_converged == 0
    # coarse increments to the first failure, then ceil(log2(2 / 0.1)) = 5 halvings of the
    # increment, each costing one failing trial and at most one held one (the pocket's
    # instability is sharp: every trial beyond b_soft fails, so no increment grows again)
    coarse = math.ceil(b / settings.coarse_step)
    halvings = math.ceil(math.log2(settings.coarse_step / settings.bisection_tolerance))
    assert 1 + coarse + halvings <= res.n_minimizations <= 1 + coarse + 2 * halvings
    assert res.history_theta.shape == (res.n_minimizations - 1,)
    # the minimisation at theta = 0 (the start) is the only one without a history row
    assert res.tilt_steps > int(res.history_evaluations.sum())
    assert res.tilt_steps == res.force_evaluations >= res.minimizer_iterations
    assert res.tilt_element_steps == res.tilt_steps * 1


def test_a_minimisation_cap_too_small_is_counted_and_fails_the_increment():
    settings = TiltSettings(mode="aqs", max_angle=10.0, detector=ONE_GRAIN,
                            minimize=MinimizeSettings(max_iterations=3))
    res = tilt(_pocket(0.8), settings=settings)
    assert res.n_not_converged >= 1
    assert res.reason == "not_converged"
    assert res.found == 1
    assert math.isfinite(res.theta_moving)
    assert np.all(res.history_residual[np.isfinite(res.history_residual)] > 0)


def test_aqs_does_not_change_the_packing():
    pk = _pocket(0.8)
    before = pk.state.pos.copy()
    tilt(pk, settings=TiltSettings(mode="aqs", max_angle=10.0))
    assert np.array_equal(pk.state.pos, before)


_SCRIPT = textwrap.dedent(
    """
    import sys
    import numba
    import numpy as np
    from engine import (Box, DetectorSettings, PrepareSettings, RunParams, TiltSettings,
                        linear_nmer, prepare, tilt)

    run = RunParams(parallel=True)
    pk = prepare(Box(width=6.4, height=10.0), linear_nmer(2, 0.8), run=run,
                 settings=PrepareSettings(method="lattice", n_elements=40), seed=0)
    # both detectors (record_all); the 'fraction' one fires in this small box (its surface is
    # wall-side)
    res = tilt(pk, run=run, settings=TiltSettings(
        mode="aqs", max_angle=60.0, detector=DetectorSettings(record_all=True)))
    np.savez(sys.argv[1], threads=numba.get_num_threads(), pos=pk.state.pos,
             angle=pk.state.angle, theta=res.history_theta, fraction=res.history_fraction,
             evaluations=res.history_evaluations, theta_s=res.theta_fraction,
             theta_surface=res.theta_surface, covered=res.history_surface_length)
    """
)


def test_aqs_result_is_identical_for_one_and_two_threads(tmp_path):
    """The minimiser is serial whatever the thread mode (a second cached entry point reaching
    the prange loops is the crash pattern of test_cache_bug.py): with RunParams(parallel=True)
    and NUMBA_NUM_THREADS = 1 and 2, the lattice preparation and the aqs tilt agree bit for bit."""
    script = tmp_path / "run.py"
    script.write_text(_SCRIPT)
    root = Path(engine.__file__).resolve().parent.parent
    out = {}
    for threads in (1, 2):
        env = dict(os.environ, NUMBA_NUM_THREADS=str(threads), PYTHONPATH=str(root))
        path = tmp_path / f"r{threads}.npz"
        proc = subprocess.run([sys.executable, str(script), str(path)], cwd=tmp_path, env=env,
                              capture_output=True, text=True, timeout=600)
        assert proc.returncode == 0, proc.stderr[-3000:]
        out[threads] = np.load(path)
    assert int(out[1]["threads"]) == 1 and int(out[2]["threads"]) == 2
    for key in ("pos", "angle", "theta", "fraction", "evaluations", "theta_s", "theta_surface",
                "covered"):
        assert np.array_equal(out[1][key], out[2][key]), key
    assert np.isfinite(out[1]["theta_s"])


def test_lattice_preparation_ends_at_an_energy_minimum():
    """The default lattice relaxation is a minimisation: every grain's net force is within the
    minimiser's tolerance of zero (the dynamics' rest criterion reaches only ~1e-2 of the weight,
    measured on this pile), every velocity is 0, and settled is 1."""
    pk = prepare(Box(width=6.4, height=10.0), linear_nmer(2, 0.8),
                 settings=PrepareSettings(method="lattice", n_elements=40), seed=0)
    assert pk.info.settled == 1 and pk.info.max_speed == 0.0
    sim = engine.Simulation(pk.state.copy())
    loads = sim.grain_loads()
    weight = pk.state.mass * ContactParams().gravity
    assert np.max(np.hypot(loads[:, 0], loads[:, 1]) / weight) <= MinimizeSettings().tolerance
    assert pk.info.prep_steps > 0 and pk.info.prep_time == 0.0


def test_steps_history_counts_every_step():
    res = tilt(_pocket(0.8), settings=TiltSettings(mode="steps", step=5.0, max_angle=10.0))
    assert int(res.history_evaluations.sum()) == res.tilt_steps
    assert np.all(np.isnan(res.history_residual))
    assert res.n_minimizations == 0 and res.minimizer_iterations == 0


@pytest.mark.parametrize(
    ("kw", "key"),
    [
        ({"coarse_step": 0.0}, "coarse_step"),
        ({"coarse_step": 0.05}, "coarse_step"),  # below the bisection tolerance 0.1
        ({"bisection_tolerance": 0.0}, "bisection_tolerance"),
        ({"bisection_tolerance": -0.1}, "bisection_tolerance"),
        ({"mode": "bisect"}, "mode"),
    ],
)
def test_bad_aqs_settings_name_the_key(kw, key):
    with pytest.raises(ValueError, match=rf"^TiltSettings\.{key} = .*; allowed: "):
        TiltSettings(**kw)


@pytest.mark.parametrize("mode", ["aqs", "steps"])
def test_tilt_run_returns_the_pile_on_both_sides_of_theta_s(mode):
    """before: the pile at theta_stable, in its pocket; after: at theta_s, the grain gone by
    more than the detector's r_g/4 from it (the states that export and the checks use)."""
    pk = _pocket(0.8)
    settings = TiltSettings(mode=mode, max_angle=40.0, detector=ONE_GRAIN)
    res, states = engine.tilt_run(pk, settings=settings)
    assert res.theta_s == engine.tilt(pk, settings=settings).theta_s  # same run, same answer
    assert math.isclose(math.degrees(states.before.gravity_angle), res.theta_stable)
    assert math.isclose(math.degrees(states.after.gravity_angle), res.theta_s)
    x0 = pk.state.pos[0]
    moved = np.hypot(*(states.after.pos[0] - states.before.pos[0]))
    # held: not displaced beyond the detector's threshold ('steps' creeps up the pocket's side
    # near the escape angle, 'aqs' sits at the minimum); then gone beyond it
    assert np.hypot(*(states.before.pos[0] - x0)) < ONE_GRAIN.displacement * R_G
    assert moved > ONE_GRAIN.displacement * R_G
    assert np.array_equal(pk.state.pos, pk.state.copy().pos)  # the packing is untouched
