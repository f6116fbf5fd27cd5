"""Preparation (SPEC §2): drop and lattice packings at rest, reproducible, reloadable."""

from __future__ import annotations

import math

import numpy as np
import pytest

from engine import (
    Box,
    ContactParams,
    Packing,
    ParameterError,
    PrepareSettings,
    Simulation,
    linear_nmer,
    prepare,
)
from engine.preparation import lattice_sites
from engine.scene import FLOOR, LEFT, RIGHT, floor_level, wall_elements

BOX = Box(width=6.4, height=12.0)  # a multiple of 2 r_g: the lattice fits wall to wall


def _small(method: str, n: int, seed: int = 3, **kw) -> Packing:
    settings = PrepareSettings(method=method, n_elements=36, feed_rate=0.2, max_time=4000.0, **kw)
    return prepare(BOX, linear_nmer(n, 0.8), settings=settings, seed=seed)


def test_wall_lining_spacing_and_labels():
    pos, wid = wall_elements(Box(width=8.0, height=4.0), 0.4)
    floor = pos[wid == FLOOR]
    assert np.allclose(np.diff(np.sort(floor[:, 0])), 0.8)
    assert np.allclose(floor[:, 1], 0.0)
    assert np.allclose(pos[wid == LEFT, 0], 0.0) and np.allclose(pos[wid == RIGHT, 0], 8.0)
    # touching floor elements make 30° pockets: a resting centre sits sqrt(3) r_g above them
    assert floor_level(Box(), 0.4) == pytest.approx(math.sqrt(3) * 0.4)


def test_lattice_sites_touch_but_do_not_overlap_the_lining():
    box = Box(width=20.0, height=36.0)
    sites, _ = lattice_sites(box, 0.4, 20.0)
    walls, _ = wall_elements(box, 0.4)
    d = np.hypot(*(sites[:, None, :] - walls[None, :, :]).transpose(2, 0, 1))
    assert d.min() >= 0.8 - 1e-9
    dd = np.hypot(*(sites[:, None, :] - sites[None, :, :]).transpose(2, 0, 1))
    np.fill_diagonal(dd, np.inf)
    assert dd.min() == pytest.approx(0.8)
    # rows alternate 23 and 24 sites in the default 20-wide box: 705 elements = 30 full rows
    rows = np.unique(np.round(sites[:, 1], 6))
    counts = [int(np.sum(np.isclose(sites[:, 1], y))) for y in rows[:4]]
    assert counts == [23, 24, 23, 24]


@pytest.mark.parametrize("n", [1, 2, 3])
def test_lattice_packing_is_at_rest_and_on_lattice_sites(n):
    """Ordered placement survives the relaxation under gravity.

    The side-wall columns (spacing 0.8) are incommensurate with the rows (spacing 0.69): grains
    leaning on a wall, and chains of dimers/trimers along 60°/120° that end on one, shift by a few
    hundredths, and edge grains next to the gap a wall leaves may drop into another pocket.
    Claims: monomers of the bulk (two diameters from the walls, below the top two rows) stay on
    their sites within elastic overlaps (~ load/k_g < 0.02); for every shape at least 85 % of
    the elements stay within r_g/4 of a lattice site (the detector's displacement threshold).
    """
    box = Box(width=12.8, height=12.0)  # wide enough that the wall edges are a minority
    settings = PrepareSettings(method="lattice", n_elements=72, max_time=4000.0)
    pk = prepare(box, linear_nmer(n, 0.8), settings=settings, seed=3)
    assert pk.info.settled == 1
    assert pk.info.max_speed < 1e-5
    assert pk.state.n_mobile == (72 // n) * n
    sites, _ = lattice_sites(box, 0.4, 12.0)
    pos = pk.state.pos[: pk.state.n_mobile]
    d = np.hypot(*(pos[:, None, :] - sites[None, :, :]).transpose(2, 0, 1)).min(axis=1)
    assert np.mean(d < 0.1) >= 0.85
    if n == 1:
        top = pos[:, 1].max() - 1.3
        bulk = (pos[:, 0] > 1.6) & (pos[:, 0] < box.width - 1.6) & (pos[:, 1] < top)
        assert bulk.sum() >= 8
        assert d[bulk].max() < 0.02


@pytest.mark.parametrize("n", [1, 2, 3])
def test_drop_packing_settles_inside_the_box(n):
    pk = _small("drop", n)
    pos = pk.state.pos[: pk.state.n_mobile]
    assert pk.info.settled == 1
    assert pk.state.n_mobile == (36 // n) * n
    assert np.all(pos[:, 0] > 0.4) and np.all(pos[:, 0] < BOX.width - 0.4)
    assert np.all(pos[:, 1] > 0.4) and np.all(pos[:, 1] < BOX.height)
    assert pk.info.prep_element_steps > 0 and pk.info.prep_steps > 0


def test_same_seed_same_packing_and_other_seed_differs():
    a = _small("drop", 2, seed=5)
    b = _small("drop", 2, seed=5)
    c = _small("drop", 2, seed=6)
    assert np.array_equal(a.state.pos, b.state.pos)
    assert np.array_equal(a.state.vel, b.state.vel)
    assert not np.array_equal(a.state.pos, c.state.pos)


def test_packing_round_trip_continues_identically():
    pk = _small("drop", 2, seed=7)
    again = Packing.from_arrays(pk.to_arrays())
    for name, value in pk.state.to_arrays().items():
        assert np.array_equal(np.asarray(value), np.asarray(getattr(again.state, name))), name
    assert again.box == pk.box and again.info == pk.info and again.seed == pk.seed
    s1 = pk.state.copy()
    s2 = again.state.copy()
    for s in (s1, s2):
        s.gravity_angle = 0.3  # tilt so that things move
        Simulation(s).run(3000)
    assert np.array_equal(s1.pos, s2.pos) and np.array_equal(s1.vel, s2.vel)


def test_a_packing_carries_the_contact_law_it_was_made_with():
    """The radius (and the rest of the contact law) travels with the packing and its arrays,
    so that an analysis of it needs nothing else."""
    contact = ContactParams(radius=0.2, k_g=25.0, damping_mass="reduced", rolling=True)
    pk = prepare(BOX, linear_nmer(1, 0.4), contact,
                 settings=PrepareSettings(method="lattice", n_elements=36), seed=1)
    assert pk.contact == contact and pk.radius == 0.2
    assert Packing.from_arrays(pk.to_arrays()).contact == contact
    older = {k: v for k, v in pk.to_arrays().items() if not k.startswith("contact.")}
    with pytest.raises(ValueError, match=r"no contact\.radius"):
        Packing.from_arrays(older)


def test_slow_drop_releases_only_when_everything_rests(monkeypatch):
    """The 'slow' feed: at every release every element is below the release speed."""
    import engine.preparation as prep

    speeds: list[float] = []
    original = prep._release_point

    def spy(shape, sim, *args, **kwargs):
        if sim is not None:
            speeds.append(sim.max_speed())
        return original(shape, sim, *args, **kwargs)

    monkeypatch.setattr(prep, "_release_point", spy)
    settings = PrepareSettings(method="drop", n_elements=8, feed="slow", max_time=4000.0)
    pk = prepare(BOX, linear_nmer(2, 0.8), settings=settings, seed=1)
    assert len(speeds) == 3  # grains 2..4 are released into an existing pile
    assert max(speeds) < settings.release_vmax
    assert pk.info.settled == 1


def test_bad_settings_name_the_key():
    with pytest.raises(ValueError, match="method"):
        PrepareSettings(method="pour")
    with pytest.raises(ParameterError, match=r"Shape\.n = 3; allowed: a grain that fits"):
        prepare(Box(width=2.0, height=5.0), linear_nmer(3, 0.8))


def test_prep_scheme_bad_values_name_the_key():
    with pytest.raises(ValueError, match=r"prep_integrator = 'rk4'.*'model', 'euler', 'verlet'"):
        PrepareSettings(prep_integrator="rk4")
    for bad in (0.0, 1.0, -0.1, math.nan):
        with pytest.raises(ValueError, match=r"prep_dt_fraction .*\(0, 1\)"):
            PrepareSettings(prep_dt_fraction=bad)


def test_prep_scheme_is_a_fraction_of_the_limit_and_model_keeps_the_run():
    from engine import ContactParams, RunParams, critical_dt, preparation_run

    run = RunParams(dt=0.005, skin=0.05)
    model = preparation_run(ContactParams(), run, PrepareSettings(prep_integrator="model"))
    assert model is run  # 'model': the protocols' RunParams as they are
    lattice = PrepareSettings(method="lattice", prep_integrator="euler")
    assert preparation_run(ContactParams(), run, lattice) is run  # the lattice keeps the model's
    for k_g in (20.0, 1000.0):  # 0.04 is beyond the Euler limit from k_g ~ 270; a fraction is not
        c = ContactParams(k_g=k_g)
        for integ in ("euler", "verlet"):
            p = preparation_run(c, run, PrepareSettings(prep_integrator=integ,
                                                        prep_dt_fraction=0.45))
            assert p.integrator == integ and p.dynamics == "inertial" and p.skin == 0.05
            assert p.dt == pytest.approx(0.45 * critical_dt(c, integ), rel=1e-12)
    over = RunParams(dynamics="overdamped", dt=0.1)
    assert preparation_run(ContactParams(), over, PrepareSettings(prep_integrator="euler")
                           ).dynamics == "inertial"  # dropping is dynamics


def test_drop_integrates_with_its_own_scheme():
    """The drop's Simulation steps at prep_dt_fraction x the limit: steps x dt = simulated time."""
    from engine import ContactParams, critical_dt

    dt = 0.45 * critical_dt(ContactParams(), "euler")
    pk = _small("drop", 1, prep_integrator="euler", prep_dt_fraction=0.45)
    ref = _small("drop", 1, prep_integrator="model")
    assert pk.info.dt == pytest.approx(dt, rel=1e-12) and ref.info.dt == 0.01
    assert pk.info.prep_time == pytest.approx(pk.info.prep_steps * dt, rel=1e-9)
    assert ref.info.prep_time == pytest.approx(ref.info.prep_steps * 0.01, rel=1e-9)
    # the same simulated feed, at ~1/4 of the steps
    assert pk.info.prep_steps < 0.5 * ref.info.prep_steps
    assert pk.info.settled == 1 and pk.state.n_mobile == 36
