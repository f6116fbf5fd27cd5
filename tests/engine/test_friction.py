"""Static friction (kernels section 8): tangential springs between grains and against flat walls,
stick-slip plate anchors, rolling disks, the frictional minimisation.

Analytic references:
- holds. A grain at rest under gravity tilted by theta toward +x.
  * A monomer on a flat floor held by a plate anchor of capacity mu_p m g: the pull along the
    floor is m g sin(theta), so it holds to asin(mu_p) (the capacity does not scale with the
    normal load, unlike a contact's).
  * The same monomer held by its contact with the floor (mu): friction mu N, N = m g cos(theta),
    holds to atan(mu).
  * A monomer in a floor pocket of half-angle alpha = asin(s / 4 r_g) (two floor elements s
    apart). It fails by moving over the downhill element, perpendicular to that contact's
    normal (alpha from the vertical), where gravity pulls with m g sin(theta - alpha): with an
    anchor it holds to alpha + asin(mu_p); held by the downhill contact's friction (a monomer
    does not turn, so it must slide there), to alpha + atan(mu). A rolling disk need not slide:
    it rolls over the downhill element, and holds only to alpha whatever mu.
  These are rigid limits. Elastic springs move them by amounts of order g / k_g: soft contacts
  by < 0.01° at the defaults (tests/engine/test_aqs.py); an elastic anchor more, since the
  grain climbs the downhill element by its stretch mu_p g / k_t before it slips (turning that
  contact's normal by ~ mu_p g / (2 r_g k_t) rad) and part of its capacity is spent on the
  normal direction — measured -0.03° at the defaults, -0.004° at k_g = 200 and within the
  0.01° bracket at k_g = 2000 (``test_the_anchor_hold_converges_to_the_rigid_limit``). So the
  holds are checked at k_g = 2000 (every correction < 0.001°): each must lie in the aqs
  bracket [theta_stable, theta_fail] of width <= 0.1° (widened by 0.01°).
- sliding. A monomer sliding on a flat floor at v0, gravity normal to the floor, no other
  damping: friction mu m g decelerates it to rest after v0^2 / (2 mu g) (the kinetic energy
  goes into mu |F_n| times the slip); semi-implicit Euler's error is O(dt v0) in the distance.
- the spring. A sticking contact is a linear spring k_t m: a monomer against a flat wall
  oscillates tangentially at sqrt(k_t), a rolling disk at sqrt(3 k_t) (its contact point has
  1/m_eff = 1/m + r_g^2 / I = 3/m), two mobile monomers at sqrt(2 k_t). Semi-implicit Euler
  has the period 2 pi / omega to relative O((omega dt)^2 / 24) = 2.4e-5 here.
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

from engine import (
    Box,
    ContactParams,
    DetectorSettings,
    Packing,
    ParameterError,
    PrepareSettings,
    RunParams,
    Simulation,
    TiltSettings,
    build_state,
    critical_dt,
    linear_nmer,
    minimize,
    prepare,
    tilt,
)
from engine.scene import floor_level, wall_elements, wall_planes

R_G = 0.4
MONOMER = linear_nmer(1, 2 * R_G)
DIMER = linear_nmer(2, 2 * R_G)
ONE_GRAIN = DetectorSettings(kind="fraction", min_elements=1, min_fraction=1e-9, record_all=False)
SOFT = 0.01  # degrees: the soft-contact shift of every hold (module docstring)
REFERENCE = Path(__file__).parents[1] / "reference" / "frictionless.npz"


def _flat() -> Packing:
    """One monomer resting on a smooth (flat) floor."""
    box = Box(width=8.0, height=4.0, floor="smooth")
    walls, wid = wall_elements(box, R_G)
    state = build_state([MONOMER], np.array([[4.0, floor_level(box, R_G)]]), np.zeros(1), walls,
                        wid, 1.0, R_G, wall_planes(box))
    return Packing(state, box, MONOMER, 0, None, ContactParams())


def _pocket(s: float = 0.8) -> Packing:
    """One monomer touching the two floor elements of a pocket of spacing s."""
    box = Box(width=8 * s, height=4.0, wall_spacing=s)
    walls, wid = wall_elements(box, R_G)
    state = build_state([MONOMER], np.array([[4.5 * s, floor_level(box, R_G)]]), np.zeros(1),
                        walls, wid, 1.0, R_G)
    return Packing(state, box, MONOMER, 0, None, ContactParams())


HOLDS = {
    "anchor on a flat floor": (_flat, dict(plate_friction="stick", mu_p=0.3),
                               math.degrees(math.asin(0.3))),
    "contact on a flat floor": (_flat, dict(mu=0.3), math.degrees(math.atan(0.3))),
    "anchor in a pocket": (_pocket, dict(plate_friction="stick", mu_p=0.3),
                           30.0 + math.degrees(math.asin(0.3))),
    "contacts in a pocket": (_pocket, dict(mu=0.3), 30.0 + math.degrees(math.atan(0.3))),
    "rolling disk in a pocket": (_pocket, dict(mu=0.3, rolling=True), 30.0),
    "weak contacts in a pocket": (_pocket, dict(mu=0.1), 30.0 + math.degrees(math.atan(0.1))),
}


STIFF = {"k_g": 2000.0}  # the rigid limit (module docstring)
STIFF_RUN = RunParams(dt=0.002)  # below the stability limit at k_g = 2000 (0.0087)


def _at_rest(pk: Packing, k_g: float) -> Packing:
    """The packing at its frictionless minimum at theta = 0, where the springs then start
    unstretched: the analytic holds assume it (a spring that already carries part of the
    weight, as after settling from a placement above the rest, has less left for the tilt —
    the path dependence that history means)."""
    minimize(Simulation(pk.state, ContactParams(k_g=k_g), STIFF_RUN))
    return pk


@pytest.mark.parametrize("name", list(HOLDS))
def test_a_grain_holds_to_its_friction_angle(name):
    scene, kw, angle = HOLDS[name]
    settings = TiltSettings(mode="aqs", max_angle=70.0, detector=ONE_GRAIN)
    res = tilt(_at_rest(scene(), STIFF["k_g"]), ContactParams(**kw, **STIFF), STIFF_RUN,
               settings=settings)
    assert res.found == 1 and res.reason == "displacement"
    assert res.theta_fail - res.theta_stable <= settings.bisection_tolerance
    assert res.theta_stable - SOFT <= angle <= res.theta_fail + SOFT
    assert res.n_not_converged == 0


def test_the_anchor_hold_converges_to_the_rigid_limit():
    """The anchor-in-a-pocket hold at the defaults lies below the rigid one by an elastic
    amount that shrinks as 1/k_g (module docstring): bisected to 0.01°."""
    scene, kw, angle = HOLDS["anchor in a pocket"]
    settings = TiltSettings(mode="aqs", max_angle=70.0, detector=ONE_GRAIN,
                            bisection_tolerance=0.01)
    shift = {}
    for k_g in (20.0, 200.0):
        res = tilt(_at_rest(scene(), k_g), ContactParams(**kw, k_g=k_g), STIFF_RUN,
                   settings=settings)
        shift[k_g] = 0.5 * (res.theta_stable + res.theta_fail) - angle
    assert -0.06 < shift[20.0] < -0.01
    assert abs(shift[200.0] - shift[20.0] / 10) <= settings.bisection_tolerance


def test_the_holds_are_not_the_frictionless_angles():
    """The friction matters: without it the same grains go at 0° (flat) and 30° (pocket)."""
    settings = TiltSettings(mode="aqs", max_angle=70.0, detector=ONE_GRAIN)
    assert tilt(_pocket(), ContactParams(), settings=settings).theta_s < 30.1
    assert tilt(_flat(), ContactParams(), settings=settings).theta_s <= settings.coarse_step


def test_the_dynamics_holds_below_and_slides_above_the_anchor_angle():
    """The same hold in the damped dynamics, tilted slowly (no overshoot) from the frictionless
    rest: at rest below asin(mu_p), moved by the anchor's stretch g sin(theta) / k_t alone;
    sliding above."""
    contact = ContactParams(plate_friction="stick", mu_p=0.3)
    crit = math.degrees(math.asin(0.3))
    moved = {}
    for theta in (crit - 0.3, crit + 0.3):
        state = _at_rest(_flat(), contact.k_g).state
        sim = Simulation(state, contact)
        x0 = state.pos[0, 0]
        sim.gravity_rate = math.radians(theta) / 2000.0
        sim.run(round(2000.0 / contact_dt()))
        sim.gravity_rate = 0.0
        sim.run(20_000)
        moved[theta] = float(state.pos[0, 0] - x0)
        speed = float(state.com_vel[0, 0])
        cap = contact.mu_p * contact.gravity / (contact.k_t_ratio * contact.k_g)
        assert np.hypot(*state.anchor_xi[0]) <= cap * (1 + 1e-12)
    stretch = math.sin(math.radians(crit - 0.3)) * contact.gravity / (contact.k_t_ratio
                                                                       * contact.k_g)
    assert moved[crit - 0.3] == pytest.approx(stretch, rel=1e-3)
    # above: it slides at the terminal speed of the excess pull against the plate drag and the
    # floor's viscous shear, g (sin theta - mu_p) / (eta + gamma_s)
    above = math.radians(crit + 0.3)
    terminal = contact.gravity * (math.sin(above) - contact.mu_p) / (contact.eta
                                                                      + contact.gamma_s)
    assert moved[crit + 0.3] > 10 * stretch
    assert speed == pytest.approx(terminal, rel=1e-3)


def contact_dt() -> float:
    return RunParams().dt


def test_a_sliding_contact_dissipates_mu_fn_per_slip():
    """The slide to the first stop: the spring first stretches to its cap mu m g / k_t with the
    grain (storing half that times mu m g), then slips at the force mu m g until the kinetic
    energy is spent: the distance is v0^2 / (2 mu g) + mu g / (2 k_t)."""
    mu, v0 = 0.3, 2e-3
    contact = ContactParams(mu=mu, eta=0.0, gamma_s=0.0)
    state = _at_rest(_flat(), contact.k_g).state
    sim = Simulation(state, contact)
    state.com_vel[0] = (v0, 0.0)
    state.vel[0] = (v0, 0.0)
    x0 = state.pos[0, 0]
    dt = sim.run_params.dt
    g = contact.gravity
    t_stop = v0 / (mu * g)
    for _ in range(round(2 * t_stop / dt)):
        sim.run(1)
        if state.com_vel[0, 0] <= 0.0:
            break
    k_t = contact.k_t_ratio * contact.k_g
    want = v0 * v0 / (2.0 * mu * g) + mu * g / (2.0 * k_t)
    assert state.time == pytest.approx(t_stop, abs=2 * dt + mu * g / k_t / v0)
    assert state.pos[0, 0] - x0 == pytest.approx(want, abs=2 * v0 * dt)
    # the spring is at its cap while sliding
    assert abs(state.plane_xi[0, 0]) == pytest.approx(mu * g / k_t, rel=1e-6)
    # not vacuous: without friction it slides on at v0
    free = Simulation(_at_rest(_flat(), contact.k_g).state, ContactParams(eta=0.0, gamma_s=0.0))
    free.state.com_vel[0] = (v0, 0.0)
    free.state.vel[0] = (v0, 0.0)
    free.run(round(2 * t_stop / dt))
    assert free.state.com_vel[0, 0] == pytest.approx(v0, rel=1e-6)


def _period(x: np.ndarray, dt: float) -> float:
    """Mean period from upward zero crossings (linear interpolation)."""
    s = x - x.mean()
    up = np.nonzero((s[:-1] < 0) & (s[1:] >= 0))[0]
    t = (up + s[up] / (s[up] - s[up + 1])) * dt
    return float(np.mean(np.diff(t)))


@pytest.mark.parametrize(("rolling", "factor"), [(False, 1.0), (True, 3.0)])
def test_a_sticking_contact_oscillates_at_the_spring_frequency(rolling, factor):
    contact = ContactParams(mu=10.0, eta=0.0, gamma=0.0, gamma_s=0.0, gravity=0.0025,
                            rolling=rolling)
    state = _flat().state
    sim = Simulation(state, contact)
    sim.run(20)
    state.com_vel[0] = (1e-5, 0.0)  # a kick far below the cap
    state.vel[0] = (1e-5, 0.0)
    dt = sim.run_params.dt
    xs = []
    for _ in range(4000):
        sim.run(1)
        # the contact point (floor side of the disk) moves by x + r_g phi: the spring's slip
        xs.append(state.pos[0, 0] + R_G * state.angle[0])
    omega = math.sqrt(factor * contact.k_t_ratio * contact.k_g)
    assert _period(np.array(xs), dt) == pytest.approx(2 * math.pi / omega, rel=1e-3)


def test_an_oblique_collision_of_rolling_disks_conserves_momenta():
    """Two spinning disks (rolling, mu = 0.5, gamma_s = eta = g = 0) collide obliquely. The
    tangential pair forces are equal and opposite: linear momentum is kept to rounding. Angular
    momentum (orbital + spin I w) is kept up to the lever arms: each force acts r_g from its own
    centre, and the two points are the overlap delta apart along n, so the pair's torque is
    delta f_t; |dL| <= delta_max mu J_n, J_n <= (1 + e) m v_n / 2 the normal impulse."""
    contact = ContactParams(mu=0.5, gamma_s=0.0, eta=0.0, gravity=0.0, rolling=True)
    state = build_state([MONOMER, MONOMER], np.array([[-0.41, -0.3], [0.41, 0.3]]), np.zeros(2),
                        np.zeros((0, 2)), np.zeros(0, np.int64), 1.0, R_G)
    v_n = 0.02
    state.com_vel[:] = [[v_n, 0.0], [-v_n, 0.0]]
    state.omega[:] = [0.03, -0.01]
    state.vel[:2] = state.com_vel

    def momenta() -> tuple[np.ndarray, float]:
        p = state.mass[:, None] * state.com_vel
        orbital = float(np.sum(state.mass * (state.com[:, 0] * state.com_vel[:, 1]
                                             - state.com[:, 1] * state.com_vel[:, 0])))
        return p.sum(axis=0), orbital + float(np.sum(state.inertia * state.omega))

    p0, l0 = momenta()
    sim = Simulation(state, contact)
    delta = 0.0
    spun = False
    for _ in range(1500):  # contact from t = 7.3 (x gap 0.82 -> 0.53) for t_c ~ 0.5
        sim.run(1)
        d = np.hypot(*(state.pos[1] - state.pos[0]))
        delta = max(delta, 2 * R_G - d)
        spun |= bool(state.contacts.shape[0])
    p1, l1 = momenta()
    assert spun and delta > 0
    assert np.allclose(p1, p0, atol=1e-15)
    bound = delta * contact.mu * 2.0 * 0.5 * 2 * v_n
    assert abs(l1 - l0) <= bound
    # not vacuous: the friction changed the spins
    assert not np.allclose(state.omega, [0.03, -0.01], atol=1e-6)


def _sheared_pile(seed: int = 0) -> tuple[Packing, ContactParams]:
    contact = ContactParams(mu=0.5, plate_friction="stick", mu_p=0.1)
    pk = prepare(Box(6.4, 8.0), DIMER, contact,
                 settings=PrepareSettings(n_elements=40, max_time=2000.0), seed=seed)
    return pk, contact


def test_a_dropped_grain_keeps_the_springs_of_the_pile():
    """The drop rebuilds its State for every grain it adds; the springs go with the pile
    (the walls' indices move up by the new grain's elements)."""
    from engine.preparation import _carry_history

    pk, _contact = _sheared_pile()
    old = pk.state
    walls = old.pos[old.n_mobile:]
    coms = np.concatenate([old.com, [[3.2, 7.0]]])
    new = build_state([DIMER] * (old.n_grain + 1), coms, np.concatenate([old.angle, [0.0]]),
                      walls, old.wall_id, 1.0, R_G, old.planes)
    _carry_history(old, new)
    assert new.contacts.shape == old.contacts.shape
    # every spring joins the same two element centres as before
    assert np.array_equal(new.pos[new.contacts], old.pos[old.contacts])
    assert np.array_equal(new.anchor_xi[: old.n_mobile], old.anchor_xi)


def test_the_prepared_pile_carries_its_springs():
    pk, _contact = _sheared_pile()
    s = pk.state
    assert s.contacts.shape[0] > 10 and np.all(s.contact_xi != 0)
    assert np.all(s.contacts[:, 0] < s.contacts[:, 1])
    assert np.any(s.anchor_xi != 0)
    back = Packing.from_arrays(pk.to_arrays()).state
    assert np.array_equal(back.contacts, s.contacts)
    assert np.array_equal(back.contact_xi, s.contact_xi)


def _run_tilted(state, contact, steps: int, chunk: int | None, **sim_kw):
    state.gravity_angle = math.radians(20.0)
    sim = Simulation(state, contact, **sim_kw)
    if chunk is None:
        sim.run(steps)
    else:
        for _ in range(steps // chunk):
            sim.run(chunk)
            sim.rebuild()  # a forced rebuild between chunks
    return state, sim


def test_history_survives_forced_rebuilds_bit_for_bit():
    pk, contact = _sheared_pile()
    a, _ = _run_tilted(pk.state.copy(), contact, 3000, None)
    b, sim = _run_tilted(pk.state.copy(), contact, 3000, 100)
    assert sim.counters.rebuilds >= 30
    assert np.array_equal(a.pos, b.pos)
    assert np.array_equal(a.contact_xi, b.contact_xi)
    # not vacuous: forgetting the history at each rebuild changes the run
    c = pk.state.copy()
    c.gravity_angle = math.radians(20.0)
    sim = Simulation(c, contact)
    for _ in range(30):
        sim.run(100)
        c.contacts, c.contact_xi = c.contacts[:0], c.contact_xi[:0]
        sim.rebuild()
    assert not np.allclose(a.pos, c.pos, atol=1e-9, rtol=0)


def test_history_follows_the_grains_through_spatial_sorting():
    """Sorting renumbers the kernel's copy; the history must follow its elements. The sums
    run in another order, so the two runs agree to rounding, not bits (simulation module)."""
    pk, contact = _sheared_pile()
    a, _ = _run_tilted(pk.state.copy(), contact, 3000, None, spatial_sort=False)
    b, sim = _run_tilted(pk.state.copy(), contact, 3000, None, spatial_sort=True)
    assert sim.spatial_sort
    assert np.allclose(a.pos, b.pos, atol=1e-9, rtol=0)
    pairs_a = {tuple(p): x for p, x in zip(a.contacts.tolist(), a.contact_xi, strict=True)}
    pairs_b = {tuple(p): x for p, x in zip(b.contacts.tolist(), b.contact_xi, strict=True)}
    assert pairs_a.keys() == pairs_b.keys()
    assert all(abs(pairs_a[k] - pairs_b[k]) < 1e-9 for k in pairs_a)


def test_half_and_full_lists_and_threads_give_the_same_bits(tmp_path):
    """The frictional pass visits each pair once, in the same order for a half and a full list,
    serially: Newton-3, full-list and parallel modes, with 1 or 2 threads, give the same bits."""
    pk, _contact = _sheared_pile()
    path = tmp_path / "pile.npz"
    np.savez(path, **{k: v for k, v in pk.state.to_arrays().items()})
    script = tmp_path / "run.py"
    script.write_text(textwrap.dedent(f"""
        import math, sys
        import numpy as np
        from engine import ContactParams, RunParams, Simulation, State
        data = dict(np.load({str(path)!r}))
        state = State.from_arrays({{k: (v if v.ndim else v.item()) for k, v in data.items()}})
        state.gravity_angle = math.radians(20.0)
        run = RunParams(parallel=sys.argv[1] == "parallel", newton3=sys.argv[1] == "half")
        Simulation(state, ContactParams(mu=0.5, plate_friction="stick", mu_p=0.1), run).run(2000)
        np.save(sys.argv[2], np.concatenate([state.pos.ravel(), state.contact_xi]))
    """))
    runs = {}
    for mode, threads in (("half", 1), ("full", 1), ("parallel", 1), ("parallel", 2)):
        out = tmp_path / f"{mode}{threads}.npy"
        env = {**os.environ, "NUMBA_NUM_THREADS": str(threads)}
        subprocess.run([sys.executable, str(script), mode, str(out)], check=True, env=env)
        runs[(mode, threads)] = np.load(out)
    ref = runs[("half", 1)]
    for key, got in runs.items():
        assert np.array_equal(got, ref), key


def test_a_contact_that_opens_forgets_its_spring():
    contact = ContactParams(mu=0.5, eta=0.0, gravity=0.0)
    state = build_state([MONOMER, MONOMER], np.array([[0.0, 0.0], [0.0, 0.79]]), np.zeros(2),
                        np.zeros((0, 2)), np.zeros(0, np.int64), 1.0, R_G)
    state.com_vel[:] = [[1e-3, 0.0], [-1e-3, 0.0]]
    state.vel[:2] = state.com_vel
    sim = Simulation(state, contact)
    sim.run(20)
    assert state.contacts.shape[0] == 1 and state.contact_xi[0] != 0
    # the elastic push separates them: the history is gone once they part
    sim.run(2000)
    assert np.hypot(*(state.pos[1] - state.pos[0])) > 2 * R_G
    assert state.contacts.shape[0] == 0


def test_mu_zero_is_the_frictionless_model_bit_for_bit():
    """Piles made by the code before static friction (tests/reference/make_frictionless.py),
    made again: the default, and every friction option that leaves mu = 0 and no anchor."""
    ref = np.load(REFERENCE)
    for kw in ({}, {"plate_friction": "stick", "mu_p": 0.0, "rolling": True, "gamma_t": 1.0}):
        contact = ContactParams(**kw)
        box = Box(8.0, 10.0)
        drop = prepare(box, DIMER, contact, settings=PrepareSettings(n_elements=40,
                                                                    max_time=3000.0), seed=3)
        assert np.array_equal(drop.state.pos, ref["drop_pos"])
        state = drop.state.copy()
        state.gravity_angle = math.radians(25.0)
        Simulation(state, contact, RunParams(parallel=True)).run(3000)
        assert np.array_equal(state.pos, ref["tilted_pos"])
        assert np.array_equal(state.vel, ref["tilted_vel"])
        lattice = prepare(box, linear_nmer(3, 0.8), contact,
                          settings=PrepareSettings(method="lattice", n_elements=48), seed=1)
        assert np.array_equal(lattice.state.pos, ref["lattice_pos"])


def test_friction_needs_the_euler_inertial_dynamics():
    for run, name in ((RunParams(integrator="verlet", dt=0.005), "integrator"),
                      (RunParams(dynamics="overdamped"), "dynamics")):
        with pytest.raises(ParameterError) as err:
            Simulation(_flat().state, ContactParams(mu=0.3), run)
        assert err.value.owner == "RunParams" and err.value.name == name


def test_the_step_limit_counts_the_tangential_springs():
    """Sticking springs stiffen the lattice: its limit falls below the frictionless one, more
    with stiffer springs; the anchors stiffen it further."""
    free = critical_dt(ContactParams())
    sticky = critical_dt(ContactParams(mu=0.3))
    stiff = critical_dt(ContactParams(mu=0.3, k_t_ratio=1.0))
    anchored = critical_dt(ContactParams(mu=0.3, plate_friction="stick"))
    assert stiff < sticky < free
    assert anchored < sticky
    # k_t = k_g: every bond a spring k_g in both directions, sum_b (1 - cos q.a_b) = 9 at the
    # zone corner: the undamped limit 2 / sqrt(9 k_g), which the damping only lowers
    assert stiff <= 2.0 / math.sqrt(9.0 * 20.0)
