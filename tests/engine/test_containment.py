"""Physical sanity of a run: a grain outside the box, or faster than r_g per step, is a blow-up.

Issue 24: a large gravity inside the allowed range gave status ok, Θs 0.06° and every grain at
y ≈ -6.7e10. The falling grains moved further per step than an element is wide, passed the
floor lining between two steps without ever overlapping it (the overlap bound sees overlaps at
step ends only) and lost potential energy (the energy check sees growth only). The run must
stop as ``Unstable`` with the reason, whatever value the schema allows.
"""

from __future__ import annotations

import numpy as np
import pytest
from scenes import MONOMER, R_G

from engine import (
    Box,
    ContactParams,
    ParameterError,
    PrepareSettings,
    RunParams,
    Simulation,
    Unstable,
    build_state,
    prepare,
    wall_elements,
)
from engine.scene import wall_planes


def _in_box(com: tuple[float, float], box: Box, com_vel: tuple[float, float] = (0.0, 0.0)):
    wall_pos, wall_id = wall_elements(box, R_G)
    st = build_state([MONOMER], np.array([com]), np.zeros(1), wall_pos, wall_id, 1.0, R_G,
                     wall_planes(box))
    st.com_vel[:] = com_vel
    st.vel[:1] = com_vel
    return st


@pytest.mark.parametrize(("com", "box", "where"), [
    ((2.0, -1.5), Box(width=4.0, height=4.0), "below the floor"),
    ((-1.0, 2.0), Box(width=4.0, height=4.0), "beyond the left wall"),
    ((5.0, 2.0), Box(width=4.0, height=4.0), "beyond the right wall"),
    ((3.0, 2.0), Box(width=4.0, height=4.0, inner_width=2.0), "beyond the right wall"),
    ((2.0, 5.0), Box(width=4.0, height=4.0, top="closed"), "above the lid"),
])
def test_an_element_outside_the_box_stops_the_run(com, box, where):
    # (below a smooth floor the plane's force acts at any depth: the overlap bound sees it)
    sim = Simulation(_in_box(com, box), ContactParams(), RunParams())
    with pytest.raises(Unstable) as info:
        sim.run(10)
    assert info.value.reason == "escaped"
    assert where in info.value.diagnosis and "passed through the lining" in info.value.diagnosis


def test_a_grain_at_rest_in_the_box_or_above_an_open_top_runs_on():
    box = Box(width=4.0, height=4.0)
    for com in ((2.0, 0.7), (2.0, 6.0)):  # in a floor pocket; above the open top, falling in
        sim = Simulation(_in_box(com, box), ContactParams(), RunParams())
        assert sim.run(100) == 100


def test_an_element_faster_than_r_g_per_step_stops_the_run():
    # 50 length/time at dt = 0.01: 0.5 length per step, more than r_g = 0.4; it would pass
    # an element (or the lining) between two steps
    st = _in_box((2.0, 2.0), Box(width=40.0, height=40.0), com_vel=(50.0, 0.0))
    with pytest.raises(Unstable) as info:
        Simulation(st, ContactParams(gravity=0.0), RunParams(dt=0.01)).run(5)
    assert info.value.reason == "too_fast"
    assert "r_g per step" in info.value.diagnosis and "dt = 0.01" in info.value.diagnosis


def test_a_drop_under_a_large_gravity_is_refused_or_unstable_not_a_pile_below_the_floor():
    # the reported case: gravity inside the allowed range, every grain fell through the floor.
    # Released at the free-fall speed g/eta = 333, a grain moves 13 per step of the drop: refused
    # before any work, naming gravity; without plate drag (eta = 0) no speed is known in
    # advance: the grains accelerate through the floor and the run stops as unstable
    box = Box(width=6.0, height=6.0)
    settings = PrepareSettings(n_elements=6, max_time=200.0)
    with pytest.raises(ParameterError) as refused:
        prepare(box, MONOMER, ContactParams(gravity=100.0), RunParams(), settings)
    assert (refused.value.owner, refused.value.name) == ("ContactParams", "gravity")
    with pytest.raises(Unstable) as info:
        prepare(box, MONOMER, ContactParams(gravity=100.0, eta=0.0), RunParams(), settings)
    assert info.value.reason in ("escaped", "too_fast", "overlap")
