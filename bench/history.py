"""`repose bench history`: static friction against LAMMPS pair gran/hooke/history (issue 19).

Small scenes run in this engine and in LAMMPS (``gran/hooke/history``, inputs in
``benchmarks/history/``) from the same initial state with an exact parameter mapping
(``lammps_mapping``), at dt, dt/2 and dt/4; the trajectories are compared step by step. What
differs is the integrators' start and LAMMPS's history update, first order in dt, and its rigid
rotation, second order (below), so the differences must shrink at least 2x per halving:

- ``pair``: two rolling disks (``rolling = True``, disc inertia m r_g^2 / 2; LAMMPS ``fix
  nve/sphere disc``) in an oblique collision, no gravity, no drag, reduced damping mass (the
  pair's m/2, LAMMPS's meff). The contact slides at the first touch, sticks while the spins
  catch up, and slides again as the normal force fades.
- ``dimer``: a rigid dimer thrown, tilted and spinning, onto a row of immobile floor disks under
  the model's gravity and plate drag (LAMMPS ``fix rigid/small`` with the body's mass, centre and
  inertia 0.48 given explicitly, elements of the real radius 0.4, floor under ``fix freeze``);
  it bounces, slides and comes to rest on sticking contacts. ``dimers``: two of them, one
  thrown onto the other, with the reduced damping mass: dimer-dimer contacts (LAMMPS meff = the
  pair's reduced body mass M/2, ours m/2 per element pair) and dimer-floor ones (meff = M with
  the floor frozen, ours m) then have the same ratio m_d / meff = 1/2, so one gamma_n fits both.
- ``spin``: the dimer in free flight (no contact), a control of the integrators alone.

Why exact: this engine's spring is LAMMPS's, term for term (engine/kernels.py section 8): slip
xi += dt v_t with v_t = (v_i - v_j).t + r_g (w_i + w_j) (LAMMPS's radi omega_i + radj omega_j),
f_t = -(k_t m xi + gamma_t m_d v_t) capped at mu |k_g m overlap + gamma m_d v_n| (LAMMPS's
xmu |ccel r|), the same rescaling of xi on sliding, torque r_g f_t on both elements. LAMMPS
damps with meff gamma (meff the pair's reduced mass of atom or body masses, or the mobile one's
mass against a ``fix freeze`` group); ``lammps_mapping`` sets gamma_n, gamma_t = (m_d / meff)
gamma, gamma_t for the contacts a scene has and refuses a scene where that ratio is not one
number. The paper's viscous shear gamma_s (at the element centres, outside the cap) has no
LAMMPS counterpart: gamma_s = 0 here. Semi-implicit Euler is LAMMPS's velocity Verlet with our
velocities at the half steps (u_n = v_{n-1/2}: both kick with the forces at x_n and the
velocities then stored), so positions map one to one and LAMMPS's full-step velocity is
(u_n + u_{n+1}) / 2, which is what is compared.

What is not exact, each first order in dt over a fixed time: (1) the start: both begin from
(x_0, v_0), but LAMMPS's first half kick makes its v_{1/2} = v_0 + dt/2 a_0 where ours is v_0
(zero in ``pair``, whose disks start apart with no gravity or drag); (2) LAMMPS keeps the
slip as a vector and projects it on the new tangent plane each step, which shortens it by
cos(dphi) ~ 1 - dphi^2 / 2 per step as the contact normal turns by dphi = O(dt); ours keeps the
scalar along t (the exact rotation of the spring with its contact): O(dt^2) per step, O(dt)
over the contact. LAMMPS's Richardson quaternion update of the rigid body differs from our
angle += dt omega at O(dt^3) per step (second order).

Reported per scene and dt: the largest difference of element positions over the run relative
to the largest displacement of an element, of the velocities (LAMMPS full-step) relative to the
largest speed, of the angular velocities relative to the largest |omega|, their orders
log2(e(dt) / e(dt/2)), and the contact-steps this engine spent sliding and sticking (a contact
slides in a step where its spring was rescaled, i.e. xi differs from xi_before + dt v_t).

Usage: ``repose bench history [--json] [--dt 0.01] [--levels 3] [--out FILE]``.
"""

from __future__ import annotations

import argparse
import itertools
import math
import os
import subprocess
import sys
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .common import emit, log_stderr, provenance
from .engine import find_lmp, lammps_version

REPO = Path(__file__).resolve().parent.parent
INPUTS = REPO / "benchmarks" / "history"
RADIUS = 0.4
DIAMETER = 2.0 * RADIUS
STARTS = ("matched", "same")
SLIDE_RTOL = 1e-10  # a spring rescaled by its cap vs one that only accumulated (rounding: 1e-16)
KEYS = ("pos", "vel", "omega")
ROUNDING = 1e-13  # a relative difference this small is rounding: no order from it


@dataclass(frozen=True)
class CrossScene:
    """A scene of the cross-check: grains of n elements (at rest in the body frame along x),
    immobile disks, the engine's contact parameters and the LAMMPS input that runs it."""

    name: str
    describe: str
    n_per_grain: int
    coms: tuple[tuple[float, float], ...]
    angles: tuple[float, ...]  # [rad]
    com_vel: tuple[tuple[float, float], ...]
    omega: tuple[float, ...]
    walls: tuple[tuple[float, float], ...]
    duration: float  # [time]
    contact: dict[str, Any] = field(default_factory=dict)  # ContactParams keywords
    lammps_input: str = "in.pair"


def _floor(n: int) -> tuple[tuple[float, float], ...]:
    return tuple((DIAMETER * i, 0.0) for i in range(n))


SCENES: dict[str, CrossScene] = {
    "pair": CrossScene(
        "pair", "two rolling disks, oblique collision (no gravity, no drag, reduced damping)",
        1, ((0.0, 0.0), (1.0, 0.55)), (0.0, 0.0), ((0.6, 0.0), (-0.1, 0.0)), (0.0, 0.0), (),
        3.0, {"gamma_s": 0.0, "gamma_t": 1.2, "mu": 0.3, "eta": 0.0, "gravity": 0.0,
              "rolling": True, "damping_mass": "reduced"}, "in.pair"),
    "dimer": CrossScene(
        "dimer", "rigid dimer thrown tilted and spinning onto 11 immobile floor disks: it "
        "lands, tumbles over, slides and comes to rest on sticking contacts (gravity 0.1, "
        "drag 0.3)",
        2, ((3.6, 1.3),), (math.radians(30.0),), ((0.5, 0.0),), (1.0,), _floor(11), 20.0,
        {"gamma_s": 0.0, "gamma_t": 1.2, "mu": 0.3, "gravity": 0.1}, "in.dimer"),
    "dimers": CrossScene(
        "dimers", "two rigid dimers: one thrown, tilted and spinning, onto the other lying on the "
        "floor disks (dimer-dimer contacts too; reduced damping mass, gravity 0.1, drag 0.3)",
        2, ((2.5, 0.75), (4.6, 1.3)), (0.0, math.radians(30.0)), ((0.0, 0.0), (-0.5, -0.1)),
        (0.0, 1.0), _floor(11), 20.0,
        {"gamma_s": 0.0, "gamma_t": 1.2, "mu": 0.3, "gravity": 0.1, "damping_mass": "reduced"},
        "in.dimer"),
    "spin": CrossScene(
        "spin", "control: the same dimer in free flight, spinning (gravity 0.1, drag 0.3; no "
        "contact): the integrators alone",
        2, ((3.6, 3.0),), (math.radians(30.0),), ((0.5, 0.0),), (1.0,), _floor(11), 5.0,
        {"gamma_s": 0.0, "gamma_t": 1.2, "mu": 0.3, "gravity": 0.1}, "in.dimer"),
}


# --------------------------------------------------------------------------- the mapping
def lammps_mapping(scene: CrossScene) -> dict[str, float]:
    """LAMMPS gran/hooke/history coefficients equal to the engine's force law in ``scene``.

    Kn = k_g m, Kt = k_t m (neither has a mass factor in LAMMPS), xmu = mu, gravity g (an
    acceleration), ``fix viscous`` eta m; gamma_n, gamma_t = (m_d / meff) (gamma, gamma_t) with
    m_d this engine's damping mass and meff LAMMPS's, for every kind of contact the scene has
    (grain-grain: meff = M_i M_j / (M_i + M_j) of the grain masses, as LAMMPS uses body masses
    for rigid bodies; grain-floor: meff = M, the floor being a ``fix freeze`` group).

    Raises:
        ValueError: gamma_s != 0 (no LAMMPS counterpart), or contact kinds whose ratios differ.
    """
    from engine import ContactParams

    cp = ContactParams(**scene.contact)
    if cp.gamma_s != 0.0:
        raise ValueError(f"scene {scene.name}: gamma_s = {cp.gamma_s}; allowed: 0 (the viscous "
                         "shear at the element centres has no gran/hooke/history counterpart)")
    m = cp.mass
    grain = scene.n_per_grain * m
    ratios = {}
    if len(scene.coms) > 1:
        m_d = 0.5 * m if cp.damping_mass == "reduced" else m
        ratios["grain-grain"] = m_d / (0.5 * grain)
    if scene.walls:
        ratios["grain-floor"] = m / grain  # the engine damps against immobile elements with m
    if len(set(ratios.values())) != 1:
        raise ValueError(f"scene {scene.name}: damping-mass ratios {ratios} differ; one "
                         "gran/hooke/history gamma cannot match them all")
    ratio = next(iter(ratios.values()))
    return {"kn": cp.k_g * m, "kt": cp.k_t_ratio * cp.k_g * m, "gn": cp.gamma * ratio,
            "gt": cp.gamma_t * ratio, "xmu": cp.mu, "grav": cp.gravity, "drag": cp.eta * m,
            "meff_ratio": ratio}


# --------------------------------------------------------------------------- this engine
def _initial_state(scene: CrossScene, coms=None, angles=None, com_vel=None, omega=None):
    """The scene's State (or with the grains moved to the given centres, angles, velocities),
    element velocities V + omega x d."""
    from engine import build_state, linear_nmer

    shapes = [linear_nmer(scene.n_per_grain, DIAMETER)] * len(scene.coms)
    walls = np.array(scene.walls, dtype=np.float64).reshape(-1, 2)
    st = build_state(shapes, np.array(scene.coms if coms is None else coms),
                     np.array(scene.angles if angles is None else angles), walls,
                     np.zeros(len(walls), dtype=np.int64), 1.0, RADIUS)
    st.com_vel[:] = np.array(scene.com_vel if com_vel is None else com_vel)
    st.omega[:] = np.array(scene.omega if omega is None else omega)
    g = st.grain_of[:st.n_mobile]
    d = st.pos[:st.n_mobile] - st.com[g]
    st.vel[:st.n_mobile, 0] = st.com_vel[g, 0] - st.omega[g] * d[:, 1]
    st.vel[:st.n_mobile, 1] = st.com_vel[g, 1] + st.omega[g] * d[:, 0]
    return st


def _lammps_first_step(scene: CrossScene, dt: float):
    """The State after LAMMPS's first velocity-Verlet half kick and drift from the scene's
    (x_0, v_0): v_1/2 = v_0 + dt/2 a_0, x_1 = x_0 + dt v_1/2 (angle likewise), a_0 from this
    engine's forces at the start (the scenes start with no contact)."""
    from engine import ContactParams, RunParams, Simulation

    cp = ContactParams(**scene.contact)
    st = _initial_state(scene)
    nm = st.n_mobile
    d = np.hypot(*(st.pos[:nm, None, :] - st.pos[None, :, :]).transpose(2, 0, 1))
    other = st.grain_of[:nm, None] != st.grain_of[None, :]
    if np.any(d[other] < DIAMETER):
        raise ValueError(f"scene {scene.name}: starts with a contact (the matched start "
                         "assumes none)")
    loads = Simulation(st.copy(), cp, RunParams(dt=dt)).grain_loads()
    turns = (np.diff(st.grain_start) > 1) | cp.rolling
    v_half = st.com_vel + 0.5 * dt * loads[:, :2] / st.mass[:, None]
    w_half = st.omega + 0.5 * dt * np.where(turns, loads[:, 2] / st.inertia, 0.0)
    return _initial_state(scene, st.com + dt * v_half, st.angle + dt * w_half, v_half, w_half)


def run_engine(scene: CrossScene, dt: float, start: str = "matched") -> dict[str, Any]:
    """This engine's trajectory, one step at a time: element positions (n+1, n_mobile, 2),
    the grains' full-step centre velocities (u_k + u_{k+1}) / 2 (n, n_grain, 2; row 0 unused
    with the matched start) and angular velocities (n, n_grain), and the contact-steps spent
    sliding and sticking.

    Args:
        start: 'same' — from the scene's (x_0, v_0), as LAMMPS starts; 'matched' — step 0 is
            LAMMPS's first half kick and drift (``_lammps_first_step``), after which semi-
            implicit Euler and velocity Verlet coincide (module docstring).
    """
    from engine import ContactParams, RunParams, Simulation

    if start not in STARTS:
        raise ValueError(f"start = {start!r}; allowed: {', '.join(STARTS)}")
    cp = ContactParams(**scene.contact)
    st0 = _initial_state(scene)
    st = _lammps_first_step(scene, dt) if start == "matched" else st0.copy()
    first = 1 if start == "matched" else 0
    sim = Simulation(st, cp, RunParams(dt=dt))
    n = round(scene.duration / dt)
    nm = st.n_mobile
    pos = np.empty((n + 1, nm, 2))
    vel = np.empty((n + 1, st.n_grain, 2))
    om = np.empty((n + 1, st.n_grain))
    pos[0], vel[0], om[0] = st0.pos[:nm], st0.com_vel, st0.omega
    pos[first], vel[first], om[first] = st.pos[:nm], st.com_vel, st.omega
    turns = cp.rolling or scene.n_per_grain > 1
    prev: dict[tuple[int, int], float] = {}
    slide = stick = 0
    for k in range(first, n):
        p0, v0, w0 = st.pos.copy(), st.vel.copy(), st.omega.copy()
        sim.run(1)
        pos[k + 1], vel[k + 1], om[k + 1] = st.pos[:nm], st.com_vel, st.omega
        cur = {}
        for (a, b), xi in zip(st.contacts.tolist(), st.contact_xi.tolist(), strict=True):
            dx, dy = p0[b] - p0[a]
            r = math.hypot(dx, dy)
            tx, ty = -dy / r, dx / r
            vt = (v0[a, 0] - v0[b, 0]) * tx + (v0[a, 1] - v0[b, 1]) * ty
            if turns:
                ga, gb = st.grain_of[a], st.grain_of[b]
                vt += RADIUS * (w0[ga] + (w0[gb] if gb >= 0 else 0.0))
            before = prev.get((a, b), 0.0)
            expect = before + dt * vt
            if abs(xi - expect) > SLIDE_RTOL * (abs(before) + abs(dt * vt)):
                slide += 1
            else:
                stick += 1
            cur[(a, b)] = xi
        prev = cur
    return {"pos": pos, "vel": 0.5 * (vel[:-1] + vel[1:]), "omega": 0.5 * (om[:-1] + om[1:]),
            "slide_steps": slide, "stick_steps": stick, "steps": n}


# --------------------------------------------------------------------------- LAMMPS
def _f(x: float) -> str:
    """A float as LAMMPS reads it back exactly (shortest round-trip repr)."""
    return repr(float(x))


def write_lammps_files(scene: CrossScene, workdir: Path) -> tuple[Path, Path]:
    """The data file (atom_style sphere, molecule ids) and the rigid-body file (``fix
    rigid/small ... infile``: mass, centre, inertia tensor, velocity, angular momentum)."""
    st = _initial_state(scene)
    nm = st.n_mobile
    dens = 1.0 / (4.0 / 3.0 * math.pi * RADIUS**3)  # 'set ... mass 1.0' follows in the input
    pos = st.pos
    lo = pos.min(axis=0) - 3.0
    hi = pos.max(axis=0) + 3.0
    lines = [f"repose bench history: scene {scene.name}", "", f"{st.n_elem} atoms",
             "2 atom types", "", f"{lo[0]:.6f} {hi[0]:.6f} xlo xhi",
             f"{lo[1]:.6f} {hi[1]:.6f} ylo yhi", "-0.5 0.5 zlo zhi", "", "Atoms # sphere", ""]
    for i in range(st.n_elem):
        lines.append(f"{i + 1} {1 if i < nm else 2} {DIAMETER} {dens:.17g} {_f(pos[i, 0])} "
                     f"{_f(pos[i, 1])} 0.0")
    lines += ["", "Velocities", ""]
    for i in range(st.n_elem):
        w = float(st.omega[st.grain_of[i]]) if i < nm else 0.0
        lines.append(f"{i + 1} {_f(st.vel[i, 0])} {_f(st.vel[i, 1])} 0.0 0.0 0.0 {_f(w)}")
    lines += ["", "Molecules", ""]
    lines += [f"{i + 1} {st.grain_of[i] + 1 if i < nm else 0}" for i in range(st.n_elem)]
    data = workdir / f"data.{scene.name}"
    data.write_text("\n".join(lines) + "\n")
    # the bodies as this engine has them: mass, centre, and the inertia tensor of solid-disk
    # elements in the plane (lamina: a disk's I_xx = I_yy = m r^2 / 4, I_zz = m r^2 / 2), whose
    # I_zz is the engine's sum m (|d|^2 + r_g^2 / 2) (0.48 for the dimer)
    rows = [str(st.n_grain)]
    for g in range(st.n_grain):
        s, e = st.grain_start[g], st.grain_start[g + 1]
        d = pos[s:e] - st.com[g]
        m = 1.0
        ixx = float(np.sum(m * d[:, 1] ** 2) + (e - s) * m * RADIUS**2 / 4)
        iyy = float(np.sum(m * d[:, 0] ** 2) + (e - s) * m * RADIUS**2 / 4)
        ixy = float(-np.sum(m * d[:, 0] * d[:, 1]))
        izz = float(st.inertia[g])
        vals = (st.mass[g], st.com[g, 0], st.com[g, 1], 0.0, ixx, iyy, izz, ixy, 0.0, 0.0,
                st.com_vel[g, 0], st.com_vel[g, 1], 0.0, 0.0, 0.0, izz * st.omega[g])
        rows.append(f"{g + 1} " + " ".join(_f(v) for v in vals) + " 0 0 0")
    bodies = workdir / f"bodies.{scene.name}"
    bodies.write_text("\n".join(rows) + "\n")
    return data, bodies


def read_dump(path: Path, n_atoms: int) -> np.ndarray:
    """Frames of a ``dump custom ... id x y vx vy omegaz`` sorted by id: (frames, n_atoms, 5)."""
    frames = []
    lines = path.read_text().splitlines()
    i = 0
    while i < len(lines):
        if lines[i].startswith("ITEM: ATOMS"):
            block = np.array([[float(v) for v in ln.split()[1:]]
                              for ln in lines[i + 1:i + 1 + n_atoms]])
            frames.append(block)
            i += 1 + n_atoms
        else:
            i += 1
    return np.array(frames)


def run_lammps(scene: CrossScene, dt: float, lmp: str, workdir: Path) -> dict[str, Any]:
    """LAMMPS's trajectory of ``scene`` at ``dt``: element positions, the grains' full-step
    centre velocities and omega_z."""
    st = _initial_state(scene)
    nm = st.n_mobile
    data, bodies = write_lammps_files(scene, workdir)
    n = round(scene.duration / dt)
    mp = lammps_mapping(scene)
    dump = workdir / f"traj.{scene.name}.dump"
    log = workdir / f"log.{scene.name}"
    var = {"data": str(data), "bodies": str(bodies), "dump": str(dump), "dt": _f(dt),
           "nrun": str(n), **{k: _f(v) for k, v in mp.items() if k != "meff_ratio"}}
    cmd = [lmp, "-in", str(INPUTS / scene.lammps_input), "-log", str(log), "-screen", "none"]
    for k, v in var.items():
        cmd += ["-var", k, v]
    proc = subprocess.run(cmd, cwd=workdir, capture_output=True, text=True,
                          stdin=subprocess.DEVNULL, timeout=600,
                          env=dict(os.environ, OMP_NUM_THREADS="1"))
    if proc.returncode != 0 or not dump.exists():
        tail = (log.read_text() if log.exists() else proc.stderr)[-800:]
        raise RuntimeError(f"LAMMPS failed on scene {scene.name} ({proc.returncode}): {tail}")
    fr = read_dump(dump, nm)
    if fr.shape[0] != n + 1:
        raise RuntimeError(f"LAMMPS dump {dump}: {fr.shape[0]} frames, expected {n + 1}")
    # a grain's centre velocity is the mean of its (equal-mass) atoms'; every atom of a rigid
    # body carries the body's omega
    starts = st.grain_start[:-1]
    counts = np.diff(st.grain_start)[None, :, None]
    com_vel = np.add.reduceat(fr[:-1, :, 2:4], starts, axis=1) / counts
    return {"pos": fr[:, :, 0:2], "vel": com_vel, "omega": fr[:-1, starts, 4],
            "log_tail": log.read_text().splitlines()[-3:] if log.exists() else []}


# --------------------------------------------------------------------------- comparison
def compare(ours: dict[str, Any], theirs: dict[str, Any]) -> dict[str, float]:
    """Largest differences, relative to the motion: element positions / largest displacement,
    grain velocities / largest speed, angular velocities / largest |omega| (ours); velocities
    from step 1 (step 0 of the matched start has no full-step velocity of ours)."""
    ov, tv, ow, tw = ours["vel"][1:], theirs["vel"][1:], ours["omega"][1:], theirs["omega"][1:]
    pos0 = ours["pos"][0]
    disp = float(np.max(np.hypot(*(ours["pos"] - pos0).transpose(2, 0, 1))))
    speed = float(np.max(np.hypot(*ov.transpose(2, 0, 1))))
    wmax = float(np.max(np.abs(ow)))
    dpos = float(np.max(np.hypot(*(ours["pos"] - theirs["pos"]).transpose(2, 0, 1))))
    dvel = float(np.max(np.hypot(*(ov - tv).transpose(2, 0, 1))))
    dom = float(np.max(np.abs(ow - tw)))
    return {"pos": dpos / disp, "vel": dvel / speed, "omega": dom / wmax if wmax > 0 else 0.0,
            "abs_pos": dpos, "abs_vel": dvel, "abs_omega": dom, "displacement": disp,
            "speed": speed, "omega_max": wmax}


def cross_check(scene: CrossScene, dts: tuple[float, ...], lmp: str,
                starts: tuple[str, ...] = STARTS, log=log_stderr) -> dict[str, Any]:
    """Both codes at each dt (LAMMPS once per dt, this engine once per start): differences,
    orders log2(e(dt) / e(dt/2)) between successive dts, this engine's phases."""
    out: dict[str, Any] = {"describe": scene.describe, "mapping": lammps_mapping(scene),
                           "contact": scene.contact,
                           "lammps_input": f"benchmarks/history/{scene.lammps_input}",
                           "starts": {s: {"runs": [], "orders": []} for s in starts}}
    with tempfile.TemporaryDirectory(prefix="repose-history-") as tmp:
        for dt in dts:
            theirs = run_lammps(scene, dt, lmp, Path(tmp))
            for start in starts:
                ours = run_engine(scene, dt, start)
                err = compare(ours, theirs)
                out["starts"][start]["runs"].append({
                    "dt": dt, "steps": ours["steps"], "slide_steps": ours["slide_steps"],
                    "stick_steps": ours["stick_steps"],
                    "rel_diff": {k: err[k] for k in KEYS},
                    "abs_diff": {k: err[f"abs_{k}"] for k in KEYS},
                    "scale": {k: err[k] for k in ("displacement", "speed", "omega_max")}})
                log(f"{scene.name} {start} start, dt {dt:g}: d pos {err['pos']:.2e}, d vel "
                    f"{err['vel']:.2e}, d omega {err['omega']:.2e} of the motion; sliding "
                    f"{ours['slide_steps']} / sticking {ours['stick_steps']} contact-steps")
    for rec in out["starts"].values():
        rec["orders"] = [{k: math.log2(a["rel_diff"][k] / b["rel_diff"][k]) for k in KEYS
                          if a["rel_diff"][k] > ROUNDING and b["rel_diff"][k] > ROUNDING}
                         for a, b in itertools.pairwise(rec["runs"])]
    return out


def bench_history(dt: float = 0.01, levels: int = 3, scenes: tuple[str, ...] = tuple(SCENES),
                  lammps_bin: str | None = None, log=log_stderr) -> dict[str, Any]:
    """The cross-check of every scene at dt, dt/2, ... (``levels`` step sizes), both starts."""
    lmp = find_lmp(lammps_bin)
    if lmp is None:
        raise FileNotFoundError("LAMMPS not found: put lmp on PATH (Debian: apt-get install "
                                "lammps), in $LAMMPS_VENV/bin, or pass --lammps-bin")
    dts = tuple(dt / 2**k for k in range(levels))
    res: dict[str, Any] = {"provenance": provenance(), "lammps": {
        "binary": lmp, "version": lammps_version(lmp)}, "dts": list(dts), "scenes": {}}
    for name in scenes:
        res["scenes"][name] = cross_check(SCENES[name], dts, lmp, log=log)
    return res


def format_report(res: dict[str, Any]) -> str:
    """The table of a bench_history result."""
    lines = [f"# {res.get('command', 'repose bench history')}  ({res['lammps']['version']}, "
             f"git {res['provenance']['git_commit']})", "",
             f"{'scene':6s} {'start':8s} {'dt':>8s} {'steps':>6s} {'d pos':>9s} {'d vel':>9s} "
             f"{'d omega':>9s} {'order pos/vel/omega':>20s} {'slide':>6s} {'stick':>6s}"]
    for name, sc in res["scenes"].items():
        for start, rec in sc["starts"].items():
            for i, r in enumerate(rec["runs"]):
                o = rec["orders"][i - 1] if i > 0 else {}
                order = "/".join(f"{o[k]:.2f}" if k in o else "-" for k in KEYS) if o else "-"
                d = r["rel_diff"]
                lines.append(f"{name:6s} {start:8s} {r['dt']:8.5f} {r['steps']:6d} "
                             f"{d['pos']:9.2e} {d['vel']:9.2e} {d['omega']:9.2e} {order:>20s} "
                             f"{r['slide_steps']:6d} {r['stick_steps']:6d}")
    lines += ["", "d: largest difference over the run relative to the largest displacement / "
              "speed / |omega|; order: log2 of its ratio to the next dt ('-': at rounding); "
              "slide/stick: contact-steps of this engine"]
    return "\n".join(lines)


# --------------------------------------------------------------------------- CLI


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The options of ``repose bench history`` (registered by ``bench.cli``)."""
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--dt", type=float, default=0.01, help="largest step (default 0.01)")
    p.add_argument("--levels", type=int, default=3,
                   help="step sizes dt, dt/2, ... (default 3; at least 2)")
    p.add_argument("--scenes", default=",".join(SCENES),
                   help=f"comma-separated; allowed: {', '.join(SCENES)}")
    p.add_argument("--lammps-bin", default=None, help="lmp binary (default: peer venv, PATH)")
    p.add_argument("--out", default=None, help="also write the JSON object to this file")


def run(args: argparse.Namespace) -> int:
    """Entry point of ``repose bench history``."""
    scenes = tuple(s for s in args.scenes.split(",") if s)
    bad = [s for s in scenes if s not in SCENES]
    if bad or not scenes:
        print(f"--scenes = {args.scenes}; allowed: {', '.join(SCENES)}", file=sys.stderr)
        return 2
    if args.levels < 2:
        print(f"--levels = {args.levels}; allowed: an integer >= 2", file=sys.stderr)
        return 2
    if not (args.dt > 0 and math.isfinite(args.dt)):
        print(f"--dt = {args.dt}; allowed: a positive step", file=sys.stderr)
        return 2
    try:
        res = bench_history(args.dt, args.levels, scenes, args.lammps_bin)
    except FileNotFoundError as exc:
        print(str(exc), file=sys.stderr)
        return 1
    res["command"] = ("repose bench history" + (" --json" if args.json else "")
                      + f" --dt {args.dt:g} --levels {args.levels} --scenes {','.join(scenes)}"
                      + (f" --out {args.out}" if args.out else ""))
    return emit(res, args.out, args.json, format_report)
