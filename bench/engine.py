"""`repose bench engine`: engine throughput, side by side with LAMMPS.

Measures mobile element-steps per second (N_mobile x steps / seconds of the timed run loop,
``Simulation.run``; compile and set-up excluded, warmed up first) on fixed scenes, single core
unless stated, and times LAMMPS (serial, the peer input ``in.pile``, same dt, same N, same
configuration read from the same data file) in the same run, interleaved repeat by repeat, so
that the ratio is measured side by side on a noisy shared machine. Figures are medians over
repeats.

Scenes (the geometry of the LAMMPS peer's ``gen_pile.py``: disks of radius 0.4, a floor and
two side walls lined with immobile disks spaced 0.8, wall-to-wall width W):

- ``mono_700_settled`` / ``dimer_700_settled``: 700 elements (350 rigid dimers) released from
  the loose square lattice (``layout=drop``, W = 20), dropped and settled for 200,000 steps in
  this engine, then written to a LAMMPS data file that both codes read (velocities zeroed).
- ``mono_700_hex`` / ``mono_10000_hex`` / ``mono_100000_hex``: monomers on the triangular
  lattice resting on the floor (``layout=hex``, W = 20 / 100 / 400), relaxed 5,000 steps
  (LAMMPS's ``hexrelaxed``): the same kind of pile at three sizes, for the cost against N
  (``mono_1000000_hex``, W = 1265, when asked for by name).
- ``mono_10000_shuffled`` / ``mono_100000_shuffled`` / ``mono_1000000_shuffled``: the relaxed
  hex pile of that size with its grains renumbered at random (seed 12345): the same
  configuration, numbered as a pile whose grains have mixed; LAMMPS sorts its atoms in space
  itself (``atom_modify sort``, on by default), ours with ``Simulation(spatial_sort=...)``.

Prepared scenes are cached (``$REPOSE_BENCH_CACHE``, default ``<tmp>/repose-bench``); a
different cache gives a different (equally valid) pile. With ``lammps_data=DIR`` the scenes are
read instead from the data files that the peer's ``run.sh`` prepares (``data.mono.settled.700``
etc.).

Also reported: serial full list vs half list (Newton 3, the default) vs the prange path with 1
and 2 threads; the half list with spatial sorting forced on and off (``half_sorted``,
``half_unsorted``; ``half`` is the default, sorted from ``SORT_MIN_ELEMENTS`` elements); the
differences between those paths after a dynamic run (rounding only); list
rebuilds per 1000 steps; the first-run compile time with an empty Numba cache (a subprocess with
``NUMBA_CACHE_DIR`` set to an empty folder) vs a warm cache; and, with ``skin_scan``, throughput
and rebuilds against the neighbour skin.

Usage: ``repose bench engine [--json] [--quick] [--reps N]`` or
``repose bench engine --json``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import random
import re
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .common import emit

RADIUS = 0.4
DIAMETER = 0.8
DT = 0.01
SETTLE_STEPS = 200_000
RELAX_STEPS = 5_000
WARMUP_STEPS = 50
# scene key -> (shape, layout, n elements, width, timed steps); steps as in the peer's run.sh
SCENES: dict[str, tuple[str, str, int, float, int]] = {
    "mono_700_settled": ("mono", "drop", 700, 20.0, 20_000),
    "dimer_700_settled": ("dimer", "drop", 700, 20.0, 20_000),
    "mono_700_hex": ("mono", "hex", 700, 20.0, 20_000),
    "mono_10000_hex": ("mono", "hex", 10_000, 100.0, 4_000),
    "mono_100000_hex": ("mono", "hex", 100_000, 400.0, 500),
    "mono_1000000_hex": ("mono", "hex", 1_000_000, 1265.0, 200),
    "mono_10000_shuffled": ("mono", "shuffled", 10_000, 100.0, 4_000),
    "mono_100000_shuffled": ("mono", "shuffled", 100_000, 400.0, 500),
    "mono_1000000_shuffled": ("mono", "shuffled", 1_000_000, 1265.0, 200),
}
QUICK_SCENES = ("mono_700_settled", "dimer_700_settled")
# the default run: every scene but the 10^6 ones (their preparation alone takes minutes); those
# run when asked for by name (--scenes)
DEFAULT_SCENES = tuple(k for k in SCENES if SCENES[k][2] < 1_000_000)
PARALLEL_MIN_N = 10_000  # scenes this large also time the prange path (1 and 2 threads)
# engine paths: RunParams keywords and Numba thread count
MODES: dict[str, tuple[dict[str, Any], int]] = {
    "half": ({"newton3": True}, 1),
    "full": ({"newton3": False}, 1),
    "parallel_1": ({"parallel": True}, 1),
    "parallel_2": ({"parallel": True}, 2),
    "half_sorted": ({"newton3": True}, 1),
    "half_unsorted": ({"newton3": True}, 1),
    "half_friction": ({"newton3": True}, 1),
}
# Simulation keywords of a path (default: none)
SIM_KW: dict[str, dict[str, bool]] = {"half_sorted": {"spatial_sort": True},
                                      "half_unsorted": {"spatial_sort": False}}
# static friction (issue 19): ContactParams keywords of a path (default: the paper's model), the
# scenes that also time it, and LAMMPS's frictional input (gran/hooke/history)
FRICTION_MU = 0.3
CONTACT_KW: dict[str, dict[str, float]] = {"half_friction": {"mu": FRICTION_MU}}
FRICTION_SCENES = QUICK_SCENES
REPO = Path(__file__).resolve().parent.parent
REPO_INPUT = REPO / "benchmarks" / "lammps" / "in.pile"
HISTORY_INPUT = REPO / "benchmarks" / "lammps" / "in.pile.history"


# --------------------------------------------------------------------------- geometry
@dataclass
class Pile:
    """A scene as plain coordinates: mobile elements with a molecule id, and wall elements."""

    shape: str  # 'mono' or 'dimer'
    mobile: np.ndarray  # (n, 2) element centres
    mol: np.ndarray  # (n,) molecule (grain) id, 1-based
    walls: np.ndarray  # (n_wall, 2)
    wall_id: np.ndarray  # (n_wall,) 0 floor, 1 left, 2 right
    box: tuple[float, float, float, float]  # xlo, xhi, ylo, yhi


def pile_geometry(shape: str, layout: str, n: int, width: float, seed: int = 12345) -> Pile:
    """The peer's gen_pile.py geometry, to the same floating-point values (same RNG calls)."""
    rnd = random.Random(seed)
    mob: list[tuple[float, float, int]] = []
    mol = 0
    k = 0
    if layout == "hex":
        dy = DIAMETER * math.sqrt(3) / 2
        while len(mob) < n:
            y = dy * (k + 1)
            x = 1.2 if k % 2 == 0 else 0.8
            xs = []
            while x <= width - DIAMETER + 1e-9:
                xs.append(x)
                x += DIAMETER
            if shape == "mono":
                for x in xs:
                    if len(mob) < n:
                        mol += 1
                        mob.append((x, y, mol))
            else:
                for j in range(0, len(xs) - 1, 2):
                    if len(mob) < n:
                        mol += 1
                        mob.append((xs[j], y, mol))
                        mob.append((xs[j + 1], y, mol))
            k += 1
    else:
        s = 0.9
        jit = 0.04
        while len(mob) < n:
            y = 1.0 + s * k
            if shape == "mono":
                x = s
                while x <= width - s + 1e-9 and len(mob) < n:
                    mol += 1
                    mob.append((x + rnd.uniform(-jit, jit), y + rnd.uniform(-jit, jit), mol))
                    x += s
            else:
                cx = s + RADIUS
                while cx + RADIUS <= width - s + 1e-9 and len(mob) < n:
                    mol += 1
                    jx, jy = rnd.uniform(-jit, jit), rnd.uniform(-jit, jit)
                    mob.append((cx - RADIUS + jx, y + jy, mol))
                    mob.append((cx + RADIUS + jx, y + jy, mol))
                    cx += 2 * s
            k += 1
    ytop = max(p[1] for p in mob)
    rows_drop = math.ceil(n / max(1, int((width - 2 * 0.9) / 0.9) + 1))
    hwall = max(ytop, 1.0 + 0.9 * rows_drop) + 2 * DIAMETER
    walls: list[tuple[float, float]] = []
    wid: list[int] = []
    for i in range(round(width / DIAMETER) + 1):
        walls.append((i * DIAMETER, 0.0))
        wid.append(0)
    j = 1
    while j * DIAMETER <= hwall + 1e-9:
        walls += [(0.0, j * DIAMETER), (width, j * DIAMETER)]
        wid += [1, 2]
        j += 1
    arr = np.array(mob)
    return Pile(shape, arr[:, :2].copy(), arr[:, 2].astype(np.int64), np.array(walls),
                np.array(wid, dtype=np.int64), (-0.5, width + 0.5, -0.5, hwall + 4.0))


def pile_to_state(pile: Pile):
    """Engine State at rest for a Pile (elements in molecule order)."""
    from engine import build_state, linear_nmer

    if pile.shape == "mono":
        shapes = [linear_nmer(1, DIAMETER)] * len(pile.mobile)
        coms = pile.mobile
        angles = np.zeros(len(pile.mobile))
    else:
        a = pile.mobile[0::2]
        b = pile.mobile[1::2]
        if not np.array_equal(pile.mol[0::2], pile.mol[1::2]):
            raise ValueError("dimer pile: the two elements of a molecule must be adjacent")
        coms = 0.5 * (a + b)
        angles = np.arctan2(b[:, 1] - a[:, 1], b[:, 0] - a[:, 0])
        shapes = [linear_nmer(2, DIAMETER)] * len(coms)
    return build_state(shapes, coms, angles, pile.walls, pile.wall_id, 1.0, RADIUS)


def state_to_pile(state, shape: str, box: tuple[float, float, float, float]) -> Pile:
    n = state.n_mobile
    mol = state.grain_of[:n] + 1
    return Pile(shape, state.pos[:n].copy(), mol.astype(np.int64), state.pos[n:].copy(),
                state.wall_id.copy(), box)


def write_lammps_data(pile: Pile, path: Path) -> None:
    """LAMMPS data file (atom_style sphere + a Molecules section), as gen_pile.py writes it."""
    dens = 1.0 / (4.0 / 3.0 * math.pi * RADIUS**3)
    n, nw = len(pile.mobile), len(pile.walls)
    xlo, xhi, ylo, yhi = pile.box
    lines = [
        f"2D pile: scene={pile.shape} n_mobile={n} n_wall={nw} (written by bench.engine)", "",
        f"{n + nw} atoms", "2 atom types", "",
        f"{xlo} {xhi} xlo xhi", f"{ylo} {yhi:.4f} ylo yhi", "-0.5 0.5 zlo zhi", "",
        "Atoms # sphere", "",
    ]
    for i, (x, y) in enumerate(pile.mobile):
        lines.append(f"{i + 1} 1 {DIAMETER} {dens:.10g} {x:.17g} {y:.17g} 0.0")
    for i, (x, y) in enumerate(pile.walls):
        lines.append(f"{n + i + 1} 2 {DIAMETER} {dens:.10g} {x:.17g} {y:.17g} 0.0")
    lines += ["", "Molecules", ""]
    lines += [f"{i + 1} {m}" for i, m in enumerate(pile.mol)]
    lines += [f"{n + i + 1} 0" for i in range(nw)]
    path.write_text("\n".join(lines) + "\n")


def read_lammps_data(path: Path, shape: str) -> Pile:
    """Read a data file written by gen_pile.py, write_lammps_data or LAMMPS's write_data."""
    text = Path(path).read_text().splitlines()
    box = [0.0, 0.0, 0.0, 0.0]
    atoms: dict[int, tuple[int, float, float]] = {}
    mols: dict[int, int] = {}
    section = None
    for line in text[1:]:
        s = line.split("#")[0].strip()
        if not s:
            continue
        if s.endswith("xlo xhi"):
            box[0], box[1] = map(float, s.split()[:2])
        elif s.endswith("ylo yhi"):
            box[2], box[3] = map(float, s.split()[:2])
        elif s[0].isalpha():
            section = s.split()[0]
        elif section == "Atoms":
            f = s.split()
            atoms[int(f[0])] = (int(f[1]), float(f[4]), float(f[5]))
        elif section == "Molecules":
            f = s.split()
            mols[int(f[0])] = int(f[1])
    ids = sorted(atoms)
    mobile = [i for i in ids if atoms[i][0] == 1]
    mobile.sort(key=lambda i: (mols.get(i, i), i))
    wall = [i for i in ids if atoms[i][0] == 2]
    wpos = np.array([atoms[i][1:] for i in wall])
    x_right = wpos[:, 0].max()
    wid = np.where(wpos[:, 1] < 0.5 * RADIUS, 0, np.where(wpos[:, 0] < 0.5 * x_right, 1, 2))
    return Pile(shape, np.array([atoms[i][1:] for i in mobile]),
                np.array([mols.get(i, i) for i in mobile], dtype=np.int64), wpos,
                wid.astype(np.int64), (box[0], box[1], box[2], box[3]))


# --------------------------------------------------------------------------- scenes
def _cache_dir() -> Path:
    d = Path(os.environ.get("REPOSE_BENCH_CACHE", Path(tempfile.gettempdir()) / "repose-bench"))
    d.mkdir(parents=True, exist_ok=True)
    return d


def prepare_scene(key: str, lammps_data: Path | None = None, log=print) -> tuple[Path, dict]:
    """Data file of a scene (prepared and cached on first use) and its provenance."""
    from engine import ContactParams, RunParams, Simulation

    shape, layout, n, width, _ = SCENES[key]
    if lammps_data is not None:
        kind = "settled" if layout == "drop" else "hexrelaxed"
        src = Path(lammps_data) / f"data.{shape}.{kind}.{n}"
        return src, {"source": f"LAMMPS-prepared data file {src}"}
    path = _cache_dir() / f"data.{key}"
    info_path = _cache_dir() / f"{key}.json"
    if path.exists() and info_path.exists():
        return path, json.loads(info_path.read_text())
    if layout == "shuffled":
        hex_key = f"{shape}_{n}_hex"
        hex_path, hex_info = prepare_scene(hex_key, None, log)
        pile = read_lammps_data(hex_path, shape)
        if shape != "mono":
            raise ValueError(f"scene {key}: shuffled scenes are monomer piles; got {shape!r}")
        order = np.random.default_rng(12345).permutation(len(pile.mobile))
        pile.mobile = pile.mobile[order]
        write_lammps_data(pile, path)
        info = {**hex_info, "source": f"{hex_key} ({hex_info['source']}), grains renumbered "
                "at random (numpy default_rng(12345).permutation)"}
        info_path.write_text(json.dumps(info))
        return path, info
    pile = pile_geometry(shape, layout, n, width)
    state = pile_to_state(pile)
    steps = SETTLE_STEPS if layout == "drop" else RELAX_STEPS
    log(f"preparing {key}: {steps} steps of this engine from gen_pile layout={layout} ...")
    t0 = time.perf_counter()
    sim = Simulation(state, ContactParams(), RunParams())
    sim.run(steps)
    info = {
        "source": f"gen_pile.py geometry (layout={layout}, W={width:g}, seed 12345), "
        f"{steps} steps of this engine (defaults, dt {DT})",
        "prepare_s": round(time.perf_counter() - t0, 2),
        "ke_per_element_end": sim.kinetic_per_element(),
        "max_speed_end": sim.max_speed(),
    }
    write_lammps_data(state_to_pile(state, shape, pile.box), path)
    info_path.write_text(json.dumps(info))
    return path, info


def load_scene(path: Path, shape: str):
    """State at rest from a data file."""
    return pile_to_state(read_lammps_data(path, shape))


def list_stats(state) -> dict:
    """Half-list entries and touching pairs per mobile element (default skin)."""
    from engine import ContactParams, RunParams, Simulation

    sim = Simulation(state.copy(), ContactParams(), RunParams(dt=DT))
    start, idx = sim.neighbor_list()
    rows = np.repeat(np.arange(state.n_mobile), np.diff(start))
    d = np.hypot(*(state.pos[idx] - state.pos[rows]).T)
    n = state.n_mobile
    return {"skin": sim.run_params.skin, "list_entries_per_element": float(len(idx) / n),
            "contacts_per_element": float(np.sum(d < 2 * RADIUS) / n)}


# --------------------------------------------------------------------------- timing
def _set_threads(n: int) -> int:
    import numba

    n = min(n, numba.config.NUMBA_NUM_THREADS)
    numba.set_num_threads(n)
    return n


def time_engine(state0, steps: int, run_kw: dict, threads: int = 1,
                sim_kw: dict | None = None, contact_kw: dict | None = None) -> dict:
    """One timed run of a fresh Simulation on a copy of state0 (compile done beforehand)."""
    from engine import ContactParams, RunParams, Simulation

    used = _set_threads(threads)
    sim = Simulation(state0.copy(), ContactParams(**(contact_kw or {})),
                     RunParams(dt=DT, **run_kw), **(sim_kw or {}))
    r0 = sim.counters.rebuilds
    c0 = time.process_time()
    t0 = time.perf_counter()
    sim.run(steps)
    sec = time.perf_counter() - t0
    cpu = time.process_time() - c0
    _set_threads(1)
    n = state0.n_mobile
    return {"seconds": sec, "element_steps_per_s": n * steps / sec, "threads": used,
            "cpu_seconds": cpu, "cpu_element_steps_per_s": n * steps * used / cpu,
            "rebuilds_per_1000": 1000.0 * (sim.counters.rebuilds - r0) / steps}


def warm(state0, run_kw: dict, threads: int = 1, sim_kw: dict | None = None,
         contact_kw: dict | None = None) -> None:
    """Compile (or load) the kernels of one path and touch the scene's memory."""
    from engine import ContactParams, RunParams, Simulation

    _set_threads(threads)
    Simulation(state0.copy(), ContactParams(**(contact_kw or {})), RunParams(dt=DT, **run_kw),
               **(sim_kw or {})).run(WARMUP_STEPS)
    _set_threads(1)


# --------------------------------------------------------------------------- LAMMPS
def find_lmp(binary: str | None = None) -> str | None:
    """The lmp binary: ``binary``, else $LAMMPS_VENV/bin/lmp (the peer's PyPI build), else lmp
    on PATH (Debian's); None when none of them is an executable file."""
    cands = [binary] if binary else []
    venv = os.environ.get("LAMMPS_VENV", str(Path(tempfile.gettempdir()) / "lammps-venv"))
    cands += [str(Path(venv) / "bin" / "lmp"), shutil.which("lmp") or ""]
    for c in cands:
        if c and Path(c).is_file() and os.access(c, os.X_OK):
            return c
    return None


def find_lammps(binary: str | None = None) -> tuple[str | None, Path | None, str]:
    """(lmp binary, in.pile path, message); binary None when LAMMPS is not available."""
    inp = None
    for cand in (os.environ.get("REPOSE_LAMMPS_INPUT"), REPO_INPUT):
        if cand and Path(cand).is_file():
            inp = Path(cand)
            break
    if inp is None:
        return None, None, "LAMMPS skipped: no in.pile (set REPOSE_LAMMPS_INPUT)"
    lmp = find_lmp(binary)
    if lmp:
        return lmp, inp, f"LAMMPS: {lmp}"
    return None, inp, ("LAMMPS skipped: no lmp binary found (put lmp on PATH, in "
                       "$LAMMPS_VENV/bin, or pass --lammps-bin)")


def lammps_version(lmp: str) -> str:
    out = subprocess.run([lmp, "-h"], capture_output=True, text=True, stdin=subprocess.DEVNULL,
                         timeout=60).stdout.splitlines()
    return out[1].strip() if len(out) > 1 else "unknown"


def time_lammps(lmp: str, inp: Path, data: Path, shape: str, steps: int, n_mobile: int,
                workdir: Path) -> dict:
    """One serial LAMMPS run of ``inp`` (in.pile: gran/hooke; in.pile.history:
    gran/hooke/history); the figure is its 'Loop time' (set-up excluded)."""
    log = workdir / "log.lammps"
    cmd = [lmp, "-in", str(inp), "-log", str(log), "-screen", "none", "-var", "data", str(data),
           "-var", "scene", shape, "-var", "nrun", str(steps), "-var", "dt", str(DT),
           "-var", "nprep", "0", "-var", "out", "none"]
    if inp.name == "in.pile":
        cmd += ["-var", "pair", "hooke"]
    env = dict(os.environ, OMP_NUM_THREADS="1")
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, cwd=workdir, env=env, capture_output=True, text=True,
                          stdin=subprocess.DEVNULL, timeout=3600)
    wall = time.perf_counter() - t0
    txt = log.read_text() if log.exists() else ""
    m = re.findall(r"Loop time of ([0-9.eE+-]+) on (\d+) procs for (\d+) steps", txt)
    if proc.returncode != 0 or not m:
        raise RuntimeError(f"LAMMPS failed ({proc.returncode}): {(proc.stderr or txt)[-500:]}")
    loop = float(m[-1][0])
    nb = re.findall(r"Neighbor list builds = (\d+)", txt)
    cpu = re.findall(r"([0-9.]+)% CPU use with", txt)
    cpu_frac = float(cpu[-1]) / 100.0 if cpu else 1.0
    return {"seconds": loop, "wall_s": wall, "element_steps_per_s": n_mobile * steps / loop,
            "cpu_use": cpu_frac, "cpu_element_steps_per_s": n_mobile * steps / (loop * cpu_frac),
            "neighbor_builds": int(nb[-1]) if nb else None}


# --------------------------------------------------------------------------- extras
def path_differences(state0, steps: int = 2000) -> dict:
    """Max |difference| of positions between the paths after a run from state0 [length]."""
    from engine import ContactParams, RunParams, Simulation

    out = {}
    for label, (kw, threads) in MODES.items():
        if label in CONTACT_KW:  # another force law: not a path of the same physics
            continue
        _set_threads(threads)
        st = state0.copy()
        Simulation(st, ContactParams(), RunParams(dt=DT, **kw), **SIM_KW.get(label, {})).run(steps)
        out[label] = st.pos.copy()
    _set_threads(1)
    ref = out["full"]
    return {f"{k}_vs_full_max_abs_dpos": float(np.max(np.abs(v - ref))) for k, v in out.items()
            if k != "full"} | {"steps": steps}


_PROBE = """
import json, time
t0 = time.perf_counter()
import engine
t1 = time.perf_counter()
entries = engine.warm_up()
t2 = time.perf_counter()
print(json.dumps({"import_s": t1 - t0, "warm_up_s": t2 - t1, "entries_s": entries}))
"""


def compile_times() -> dict:
    """First-run compile (empty NUMBA_CACHE_DIR) vs warm cache, in fresh subprocesses."""
    out = {}
    with tempfile.TemporaryDirectory(prefix="repose-numba-") as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache, PYTHONPATH=str(REPO))
        for label in ("cold", "warm"):
            t0 = time.perf_counter()
            proc = subprocess.run([sys.executable, "-c", _PROBE], env=env, capture_output=True,
                                  text=True, timeout=1800)
            total = time.perf_counter() - t0
            if proc.returncode != 0:
                return {"error": proc.stderr[-500:]}
            rec = json.loads(proc.stdout.strip().splitlines()[-1])
            rec["process_s"] = total
            out[label] = rec
    return out


_CALLGRIND_PROBE = """
import os, sys
from bench.engine import DT, load_scene
from engine import ContactParams, RunParams, Simulation
steps = int(sys.argv[1])
for path, shape, mu in zip(sys.argv[2::3], sys.argv[3::3], sys.argv[4::3]):
    sim = Simulation(load_scene(path, shape), ContactParams(mu=float(mu)), RunParams(dt=DT))
    sim.run(steps)  # the same steps first: every kernel they call is loaded (the energy check's)
    os.getppid()  # callgrind dumps here: the set-up ends
    sim.run(steps)
    os.getppid()  # and here: the steps end
"""
CALLGRIND_STEPS = 2000


def callgrind_counts(keys: tuple[str, ...], steps: int = CALLGRIND_STEPS, log=print) -> dict:
    """Instructions per mobile element-step of the default path (half list), frictionless and
    with friction (mu = FRICTION_MU), counted by ``valgrind --tool=callgrind``: independent of
    the machine's load. One process runs every (scene, mu) in turn: a fresh Simulation,
    ``steps`` steps to warm up (the first run in a process loads kernels the later ones have,
    e.g. the energy check's), then ``steps`` steps counted; callgrind dumps its counters on
    each call of getppid() (``--dump-before=getppid``), which the probe makes around the
    counted steps, so a dump holds the steps alone (and one ``Simulation.run`` call's Python,
    ~1e-3 of them)."""
    valgrind = shutil.which("valgrind")
    if valgrind is None:
        return {"message": "callgrind skipped: valgrind not found (Debian: apt-get install "
                "valgrind)"}
    runs = [(key, label, mu) for key in keys
            for label, mu in (("frictionless", 0.0), ("friction", FRICTION_MU))]
    args = [str(steps)]
    for key, _, mu in runs:
        path, _ = prepare_scene(key, None, log)
        args += [str(path), SCENES[key][0], str(mu)]
    # valgrind executes no AVX-512, and numba's cache is keyed on the CPU it compiled for (the
    # one valgrind reports differs): both runs compile for the host CPU without AVX-512, into a
    # cache of their own, filled by a native run first
    from numba.core import codegen

    cpu = codegen.ll.get_host_cpu_name()
    def wide(name: str) -> bool:  # AVX-512 and AVX10 (which implies it)
        return "avx512" in name or name.startswith("avx10")

    features = ",".join(("+" if on and not wide(name) else "-") + name
                        for name, on in sorted(codegen.ll.get_host_cpu_features().items()))
    env = dict(os.environ, PYTHONPATH=str(REPO), PYTHONHASHSEED="0", OMP_NUM_THREADS="1",
               NUMBA_NUM_THREADS="1", NUMBA_CPU_NAME=cpu, NUMBA_CPU_FEATURES=features,
               NUMBA_CACHE_DIR=str(_cache_dir() / f"numba-{cpu}-no-avx512"))
    out: dict = {"steps": steps, "mu": FRICTION_MU, "valgrind": valgrind, "cpu": cpu,
                 "build": f"numba for {cpu} without AVX-512 (NUMBA_CPU_NAME/FEATURES)",
                 "scenes": {}}
    log(f"callgrind: compiling for {cpu} without AVX-512 (cached after the first time) ...")
    warm_args = [str(WARMUP_STEPS), *args[1:]]  # natively: fills the cache
    proc = subprocess.run([sys.executable, "-c", _CALLGRIND_PROBE, *warm_args], env=env,
                          capture_output=True, text=True, timeout=3600)
    if proc.returncode != 0:
        return {"error": proc.stderr[-800:]}
    with tempfile.TemporaryDirectory(prefix="repose-callgrind-") as tmp:
        cmd = [valgrind, "--tool=callgrind", "--dump-before=getppid",
               f"--callgrind-out-file={tmp}/cg.out", sys.executable, "-c", _CALLGRIND_PROBE,
               *args]
        log(f"callgrind: {len(runs)} runs of {steps} steps in one process (minutes) ...")
        proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=7200)
        if proc.returncode != 0:
            return {"error": proc.stderr[-800:]}
        # dump k (1-based) ends at the k-th getppid call: even k hold the steps of run k/2
        for k, (key, label, _) in enumerate(runs):
            text = Path(f"{tmp}/cg.out.{2 * k + 2}").read_text()
            found = re.search(r"^summary: (\d+)", text, re.M)
            if found is None:
                return {"error": f"callgrind dump {2 * k + 2} has no summary line"}
            ir = int(found.group(1))
            n_mobile = SCENES[key][2]
            out["scenes"].setdefault(key, {})[label] = {
                "instructions": ir, "per_element_step": ir / (steps * n_mobile)}
    for d in out["scenes"].values():
        d["cost_ratio"] = d["friction"]["per_element_step"] / d["frictionless"]["per_element_step"]
    return out


def skin_scan(states: dict, skins=(0.02, 0.04, 0.06, 0.08, 0.12, 0.16), reps: int = 3) -> dict:
    """Throughput and rebuilds per 1000 steps against the skin, default path (interleaved)."""
    res: dict[str, dict[str, dict]] = {}
    for key, (state0, steps) in states.items():
        runs: dict[float, list[dict]] = {skin: [] for skin in skins}
        for _ in range(reps):
            for skin in skins:
                runs[skin].append(time_engine(state0, steps, {"skin": skin}))
        res[key] = {f"{skin:g}": {
            "element_steps_per_s": float(np.median([r["element_steps_per_s"] for r in rr])),
            "cpu_element_steps_per_s": float(np.median(
                [r["cpu_element_steps_per_s"] for r in rr])),
            "rebuilds_per_1000": rr[0]["rebuilds_per_1000"]} for skin, rr in runs.items()}
    return res


def friction_ratios(plain: list[dict], fric: list[dict], lplain: list[dict],
                    lfric: list[dict]) -> dict:
    """Cost of static friction per element-step, ours and LAMMPS's: medians of wall and CPU
    rates, the ratio of the medians (frictionless rate / frictional rate = cost ratio) and the
    median of the per-repeat ratios (repeats are interleaved, so a pair shares the machine's
    state); ours with friction against LAMMPS with history."""
    def med(rr: list[dict], k: str) -> float:
        return float(np.median([r[k] for r in rr]))

    out: dict = {"mu": FRICTION_MU}
    for label, a, b in (("ours", plain, fric), ("lammps", lplain, lfric)):
        if not b:
            continue
        out[label] = {
            "frictionless_element_steps_per_s": med(a, "element_steps_per_s"),
            "friction_element_steps_per_s": med(b, "element_steps_per_s"),
            "cost_ratio": med(a, "element_steps_per_s") / med(b, "element_steps_per_s"),
            "cost_ratio_cpu": med(a, "cpu_element_steps_per_s")
            / med(b, "cpu_element_steps_per_s"),
            "paired_cost_ratio": float(np.median(
                [x["element_steps_per_s"] / y["element_steps_per_s"]
                 for x, y in zip(a, b, strict=True)])),
        }
    if lfric:
        out["ours_vs_lammps_history"] = (med(fric, "element_steps_per_s")
                                         / med(lfric, "element_steps_per_s"))
        out["ours_vs_lammps_history_cpu"] = (med(fric, "cpu_element_steps_per_s")
                                             / med(lfric, "cpu_element_steps_per_s"))
    return out


# --------------------------------------------------------------------------- driver
def _git_commit() -> str:
    try:
        return subprocess.run(["git", "-C", str(REPO), "rev-parse", "--short", "HEAD"],
                              capture_output=True, text=True, timeout=10).stdout.strip()
    except OSError:
        return "unknown"


def bench_engine(quick: bool = False, reps: int = 3, threads: bool = True, lammps: bool = True,
                 *, lammps_bin: str | None = None, lammps_data: str | None = None,
                 compile_time: bool = True, skins: bool = False, friction: bool = True,
                 callgrind: bool = False, scenes: tuple[str, ...] | None = None,
                 log=None) -> dict:
    """Run the engine benchmark; return every figure as a JSON-ready dict.

    Args:
        quick: only the N = 700 scenes (and no compile-time subprocesses).
        reps: repeats of every timed run (figures are medians).
        threads: also time the prange path with 1 and 2 threads.
        lammps: time LAMMPS side by side where it is installed.
        lammps_bin: path of the lmp binary (default: the peer's venv, then lmp on PATH).
        lammps_data: folder of LAMMPS-prepared data files to read the scenes from.
        compile_time: measure cold vs warm compile in subprocesses.
        skins: also scan the neighbour skin on the N = 700 scenes.
        friction: on the FRICTION_SCENES also time the frictional path (mu = FRICTION_MU) and
            LAMMPS gran/hooke/history (in.pile.history), interleaved with the rest.
        callgrind: also count the instructions per element-step, frictionless and with
            friction, on the FRICTION_SCENES (``callgrind_counts``; minutes per scene).
        scenes: scene keys to run (default: DEFAULT_SCENES, or QUICK_SCENES with quick).
        log: progress printer (default: stderr).
    """
    import numba

    if log is None:
        def log(msg):
            print(msg, file=sys.stderr, flush=True)

    keys = scenes or (QUICK_SCENES if quick else DEFAULT_SCENES)
    unknown = [k for k in keys if k not in SCENES]
    if unknown:
        raise ValueError(f"scenes = {unknown}; allowed: {sorted(SCENES)}")
    res: dict = {
        "command": "repose bench engine" + (" --quick" if quick else "") + f" --reps {reps}",
        "git_commit": _git_commit(),
        "machine": {"python": platform.python_version(), "numba": numba.__version__,
                    "numpy": np.__version__, "cpu_count": os.cpu_count(),
                    "processor": platform.processor() or platform.machine()},
        "definition": "mobile elements x steps / seconds of the timed run loop (median of reps); "
        "cpu_*: the same over process CPU time (LAMMPS: Loop time x its '% CPU use'), less "
        "sensitive to other processes on a shared machine",
        "dt": DT, "reps": reps, "scenes": {}, "element_steps_per_s": {},
        "ns_per_element_step": {}, "cpu_element_steps_per_s": {}, "modes": {},
    }
    lmp = inp = None
    if lammps:
        lmp, inp, msg = find_lammps(lammps_bin)
        log(msg)
        res["lammps"] = {"message": msg}
        if lmp:
            res["lammps"].update(binary=lmp, input=str(inp), version=lammps_version(lmp),
                                 mode="serial, OMP_NUM_THREADS=1, pair gran/hooke")
            res["lammps_element_steps_per_s"] = {}
            res["ratio_vs_lammps"] = {}
            res["lammps_cpu_element_steps_per_s"] = {}
            res["ratio_vs_lammps_cpu"] = {}
            res["lammps_runs"] = {}
    else:
        res["lammps"] = {"message": "LAMMPS skipped (not asked for)"}
    serial_names = ["half", "full", "half_sorted", "half_unsorted"]
    work = Path(tempfile.mkdtemp(prefix="repose-bench-"))
    try:
        for key in keys:
            shape, _, n_el, _, steps = SCENES[key]
            # the prange path is for one big scene: at N = 700 a step is ~10 us, less than the
            # cost of waking a thread team three times per step
            with_friction = friction and key in FRICTION_SCENES
            mode_names = serial_names + (["parallel_1", "parallel_2"]
                                         if threads and n_el >= PARALLEL_MIN_N else [])
            mode_names += ["half_friction"] if with_friction else []
            path, info = prepare_scene(key, Path(lammps_data) if lammps_data else None, log)
            state0 = load_scene(path, shape)
            res["scenes"][key] = {**list_stats(state0), "n_mobile": state0.n_mobile,
                                  "n_wall": state0.n_elem - state0.n_mobile,
                                  "n_grain": state0.n_grain, "steps": steps,
                                  "data_file": str(path), **info}
            for m in mode_names:
                kw, nt = MODES[m]
                warm(state0, kw, nt, SIM_KW.get(m), CONTACT_KW.get(m))
            runs: dict[str, list[dict]] = {m: [] for m in mode_names}
            lruns: list[dict] = []
            lruns_h: list[dict] = []
            for r in range(reps):
                for m in mode_names:
                    kw, nt = MODES[m]
                    runs[m].append(time_engine(state0, steps, kw, nt, SIM_KW.get(m),
                                               CONTACT_KW.get(m)))
                if lmp and inp is not None:
                    lruns.append(time_lammps(lmp, inp, path, shape, steps, state0.n_mobile,
                                             work))
                    if with_friction:
                        lruns_h.append(time_lammps(lmp, HISTORY_INPUT, path, shape, steps,
                                                   state0.n_mobile, work))
                log(f"{key} rep {r + 1}/{reps}: " + ", ".join(
                    f"{m} {runs[m][-1]['element_steps_per_s'] / 1e6:.1f} M/s" for m in mode_names)
                    + (f", LAMMPS {lruns[-1]['element_steps_per_s'] / 1e6:.1f} M/s" if lmp else "")
                    + (f", LAMMPS history {lruns_h[-1]['element_steps_per_s'] / 1e6:.1f} M/s"
                       if lruns_h else ""))
            modes = {}
            for m in mode_names:
                rates = [x["element_steps_per_s"] for x in runs[m]]
                modes[m] = {"element_steps_per_s": float(np.median(rates)),
                            "min": float(np.min(rates)), "max": float(np.max(rates)),
                            "cpu_element_steps_per_s": float(np.median(
                                [x["cpu_element_steps_per_s"] for x in runs[m]])),
                            "threads": runs[m][0]["threads"],
                            "rebuilds_per_1000": float(np.median(
                                [x["rebuilds_per_1000"] for x in runs[m]]))}
            srt, uns = (modes[m]["element_steps_per_s"] for m in ("half_sorted", "half_unsorted"))
            modes["half_sorted"]["speedup_vs_unsorted"] = srt / uns
            modes["half_sorted"]["paired_speedup_vs_unsorted"] = float(np.median(
                [a["element_steps_per_s"] / b["element_steps_per_s"]
                 for a, b in zip(runs["half_sorted"], runs["half_unsorted"], strict=True)]))
            if "parallel_2" in modes:
                p1 = modes["parallel_1"]["element_steps_per_s"]
                p2 = modes["parallel_2"]["element_steps_per_s"]
                best = max(modes["half"]["element_steps_per_s"], p1)
                modes["parallel_2"]["speedup_vs_parallel_1"] = p2 / p1
                modes["parallel_2"]["efficiency_vs_best_serial"] = p2 / (2.0 * best)
            res["modes"][key] = modes
            if with_friction:
                res.setdefault("friction", {})[key] = friction_ratios(
                    runs["half"], runs["half_friction"], lruns, lruns_h)
            rate = modes["half"]["element_steps_per_s"]
            res["element_steps_per_s"][key] = rate
            res["ns_per_element_step"][key] = 1e9 / rate
            res["cpu_element_steps_per_s"][key] = modes["half"]["cpu_element_steps_per_s"]
            if lmp:
                lr = [x["element_steps_per_s"] for x in lruns]
                res["lammps_element_steps_per_s"][key] = float(np.median(lr))
                res["ratio_vs_lammps"][key] = rate / float(np.median(lr))
                paired = [a["element_steps_per_s"] / b for a, b in zip(runs["half"], lr,
                                                                       strict=True)]
                lcpu = float(np.median([x["cpu_element_steps_per_s"] for x in lruns]))
                res["lammps_cpu_element_steps_per_s"][key] = lcpu
                res["ratio_vs_lammps_cpu"][key] = modes["half"]["cpu_element_steps_per_s"] / lcpu
                res["lammps_runs"][key] = {"element_steps_per_s": lr,
                                           "cpu_use": [x["cpu_use"] for x in lruns],
                                           "neighbor_builds": lruns[0]["neighbor_builds"],
                                           "paired_ratio_median": float(np.median(paired))}
        # rounding differences between the paths, on a scene with many moving contacts: the
        # 700-monomer hex pile compacting under gravity
        hexpile = pile_to_state(pile_geometry("mono", "hex", 700, 20.0))
        res["path_differences_mono_700_hex"] = path_differences(hexpile, 3000)
        if skins:
            scan_states = {k: (load_scene(prepare_scene(k, None, log)[0], SCENES[k][0]),
                               SCENES[k][4]) for k in QUICK_SCENES}
            drop = pile_to_state(pile_geometry("mono", "drop", 700, 20.0))
            scan_states["mono_700_drop"] = (drop, 20_000)
            res["skin_scan"] = skin_scan(scan_states, reps=reps)
        if callgrind:
            res["callgrind"] = callgrind_counts(
                tuple(k for k in keys if k in FRICTION_SCENES), log=log)
        if compile_time and not quick:
            log("compile times (fresh subprocesses) ...")
            res["compile"] = compile_times()
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return res


def format_report(res: dict) -> str:
    """Human-readable table of a bench_engine result."""
    lines = [f"# {res['command']}  (git {res['git_commit']}, numba {res['machine']['numba']})",
             res["lammps"]["message"], "",
             f"{'scene':20s} {'N':>7s} {'M el-steps/s':>13s} {'ns/el-step':>10s} "
             f"{'LAMMPS M/s':>10s} {'ratio':>6s} {'cpu ratio':>9s} {'full M/s':>9s} {'par1':>7s} "
             f"{'par2':>7s} {'reb/1k':>6s} {'sorted':>7s} {'unsort':>7s} {'sort x':>6s}"]
    for key, rate in res["element_steps_per_s"].items():
        m = res["modes"][key]
        lam = res.get("lammps_element_steps_per_s", {}).get(key)
        ratio = res.get("ratio_vs_lammps", {}).get(key)
        cratio = res.get("ratio_vs_lammps_cpu", {}).get(key)
        p1 = m.get("parallel_1", {}).get("element_steps_per_s")
        p2 = m.get("parallel_2", {}).get("element_steps_per_s")

        def f(x, scale=1e6, w=7):
            return f"{x / scale:{w}.1f}" if x is not None else f"{'-':>{w}s}"

        lines.append(
            f"{key:20s} {res['scenes'][key]['n_mobile']:7d} {rate / 1e6:13.1f} "
            f"{1e9 / rate:10.1f} {f(lam, w=10)} {ratio if ratio else 0:6.2f} "
            f"{cratio if cratio else 0:9.2f} "
            f"{f(m['full']['element_steps_per_s'], w=9)} {f(p1)} {f(p2)} "
            f"{m['half']['rebuilds_per_1000']:6.2f} "
            f"{f(m.get('half_sorted', {}).get('element_steps_per_s'))} "
            f"{f(m.get('half_unsorted', {}).get('element_steps_per_s'))} "
            f"{m.get('half_sorted', {}).get('paired_speedup_vs_unsorted', 0):6.2f}")
    fr = res.get("friction")
    if fr:
        lines += ["", f"static friction (mu = {FRICTION_MU}; ours: half list; LAMMPS: "
                  "gran/hooke/history vs gran/hooke), M el-steps/s and cost ratio "
                  "frictionless rate / frictional rate (wall, paired, CPU):"]
        for key, d in fr.items():
            for label in ("ours", "lammps"):
                if label in d:
                    x = d[label]
                    lines.append(
                        f"  {key:20s} {label:6s} {x['frictionless_element_steps_per_s'] / 1e6:6.1f}"
                        f" -> {x['friction_element_steps_per_s'] / 1e6:6.1f}  cost x "
                        f"{x['cost_ratio']:.3f} / {x['paired_cost_ratio']:.3f} / "
                        f"{x['cost_ratio_cpu']:.3f}")
            if "ours_vs_lammps_history" in d:
                lines.append(f"  {key:20s} ours with friction / LAMMPS with history: "
                             f"{d['ours_vs_lammps_history']:.2f} (CPU "
                             f"{d['ours_vs_lammps_history_cpu']:.2f})")
    cg = res.get("callgrind")
    if cg and "scenes" in cg:
        lines += ["", f"callgrind (instructions per element-step over {cg['steps']} steps; "
                  "load-independent):"]
        for key, d in cg["scenes"].items():
            lines.append(f"  {key:20s} frictionless {d['frictionless']['per_element_step']:.1f}"
                         f", friction {d['friction']['per_element_step']:.1f}, cost x "
                         f"{d['cost_ratio']:.3f}")
    elif cg:
        lines += ["", cg.get("message", cg.get("error", ""))]
    pd = res.get("path_differences_mono_700_hex")
    if pd:
        lines += ["", "max |dpos| vs serial full list after "
                  f"{pd['steps']} steps (700 monomers, hex pile compacting): "
                  + ", ".join(f"{k.split('_vs')[0]} {v:.2e}" for k, v in pd.items()
                              if k != "steps")]
    c = res.get("compile")
    if c and "cold" in c:
        lines += ["", f"compile: cold {c['cold']['warm_up_s']:.1f} s, warm (cache) "
                  f"{c['warm']['warm_up_s']:.2f} s (engine.warm_up; import "
                  f"{c['cold']['import_s']:.1f} / {c['warm']['import_s']:.1f} s)"]
    if "skin_scan" in res:
        lines += ["", "skin scan (M el-steps/s wall / cpu, rebuilds per 1000 steps):"]
        for key, d in res["skin_scan"].items():
            lines.append(f"  {key:20s} " + "  ".join(
                f"{s}: {v['element_steps_per_s'] / 1e6:.0f}/"
                f"{v['cpu_element_steps_per_s'] / 1e6:.0f}/{v['rebuilds_per_1000']:.2f}"
                for s, v in d.items()))
    return "\n".join(lines)


# --------------------------------------------------------------------------- CLI


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The options of ``repose bench engine`` (registered by ``bench.cli``)."""
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--quick", action="store_true", help="N = 700 scenes only")
    p.add_argument("--reps", type=int, default=3, help="repeats per timing (median; default 3)")
    p.add_argument("--no-threads", dest="threads", action="store_false",
                   help="skip the prange path (1 and 2 threads)")
    p.add_argument("--no-lammps", dest="lammps", action="store_false", help="skip LAMMPS")
    p.add_argument("--lammps-bin", default=None, help="lmp binary (default: peer venv, PATH)")
    p.add_argument("--lammps-data", default=None,
                   help="read the scenes from LAMMPS-prepared data files in this folder")
    p.add_argument("--skin-scan", action="store_true", help="also scan the neighbour skin")
    p.add_argument("--no-friction", dest="friction", action="store_false",
                   help="skip the frictional path and LAMMPS gran/hooke/history")
    p.add_argument("--callgrind", action="store_true",
                   help="also count instructions per element-step (valgrind), frictionless "
                        "vs friction, on the settled 700 piles")
    p.add_argument("--no-compile", dest="compile_time", action="store_false",
                   help="skip the cold/warm compile-time subprocesses")
    p.add_argument("--scenes", default=None,
                   help=f"comma-separated scene keys (default: all but the 10^6 one); "
                        f"allowed: {', '.join(SCENES)}")
    p.add_argument("--out", default=None, help="also write the JSON object to this file")


def _command(args: argparse.Namespace) -> str:
    """The command line that reproduces a run (options in a fixed order)."""
    parts = ["repose bench engine"]
    if args.json:
        parts.append("--json")
    if args.quick:
        parts.append("--quick")
    parts.append(f"--reps {args.reps}")
    for flag, on in (("--no-threads", not args.threads), ("--no-lammps", not args.lammps),
                     ("--skin-scan", args.skin_scan), ("--no-compile", not args.compile_time),
                     ("--no-friction", not args.friction), ("--callgrind", args.callgrind)):
        if on:
            parts.append(flag)
    for flag, val in (("--lammps-bin", args.lammps_bin), ("--lammps-data", args.lammps_data),
                      ("--scenes", args.scenes), ("--out", args.out)):
        if val:
            parts.append(f"{flag} {val}")
    return " ".join(parts)


def run(args: argparse.Namespace) -> int:
    """Entry point of ``repose bench engine``."""
    if args.reps < 1:
        print(f"--reps = {args.reps}; allowed: an integer >= 1", file=sys.stderr)
        return 2
    scenes = tuple(args.scenes.split(",")) if args.scenes else None
    if scenes and any(k not in SCENES for k in scenes):
        print(f"--scenes = {args.scenes}; allowed: {', '.join(SCENES)}", file=sys.stderr)
        return 2
    res = bench_engine(args.quick, args.reps, args.threads, args.lammps,
                       lammps_bin=args.lammps_bin, lammps_data=args.lammps_data,
                       compile_time=args.compile_time, skins=args.skin_scan,
                       friction=args.friction, callgrind=args.callgrind, scenes=scenes)
    res["command"] = _command(args)
    return emit(res, args.out, args.json, format_report)
