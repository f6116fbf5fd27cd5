"""Preparation of a packing: ``drop`` and ``lattice`` (SPEC §2), ending at rest.

``drop``: grains enter one at a time above the pile at a uniformly random x (the whole grain
inside the walls) and a uniformly random orientation, and fall under the paper's forces.
They are released two diameters above the highest element within reach of their footprint, with
the free-fall terminal velocity (0, -g/eta) they would have after falling from higher (the
plate drag makes the fall speed independent of the height after ~1/eta). Two feeds:
  - 'stream': one grain every n/feed_rate time units (feed_rate in elements per time unit,
    so the mass flux is the same for every shape);
  - 'slow': the next grain is released only when every element is at rest (the slow limit):
    the fastest element slower than ``release_vmax``.
``lattice``: grains placed on the triangular lattice of spacing 2 r_g that rests in the floor
pockets; n-mers along one of the three lattice directions, chosen at random among those that fit
on free sites, sites scanned bottom-up, left to right; a site no grain fits stays vacant.
Each grain centre is then jittered by up to ``jitter`` x 2 r_g (so seeds differ) and the packing
relaxes under gravity: by default (``lattice_relax = 'minimize'``) to the nearest minimum of the
elastic + gravitational energy (engine.minimization, FIRE; a pile at rest is such a
minimum, SPEC §3), or by the damped dynamics to rest ('dynamics', the reference). A minimised
packing is at rest by construction (every velocity 0); info['settled'] says whether the
minimisation converged, prep_steps counts its force evaluations (the dynamics' steps are one
each) and prep_time is 0.

Integration of the drop: its own scheme, apart from the model's RunParams that the protocols
use (``prep_integrator``, ``prep_dt_fraction``; ``preparation_run``). The step is a fraction of
the stability limit of that integrator for the case's contact law (``stability.critical_dt``),
not a time: a fixed step such as 0.04 is beyond the Euler limit from k_g ~ 270 (0.0402 there,
0.0891 at the defaults), and the integration error of a contact depends on dt omega_0, so a
fraction keeps both the stability margin and the accuracy per contact the same over a k_g axis.
'model' integrates the drop as the protocols do (the model's dt, integrator and dynamics). An
explicit scheme is always inertial ("dropping is dynamics"). The lattice relaxation uses the
model's RunParams.

Shaking (optional, both): once at rest, the box (every lining element) moves vertically as
y = A sin(2 pi f t) for a number of periods, as the experiment shook its cell before tilting;
then the pile settles again.

Rest (both): the fastest element slower than ``rest_vmax`` and the mean kinetic energy per
element below ``rest_ke``, both held for ``hold`` time units, checked every ``check_every``
time units. A preparation that has not come to rest by ``max_time`` is returned with
info['settled'] = 0.
"""

from __future__ import annotations

import math
import time as _time
import typing
from dataclasses import dataclass, field, fields, replace
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from .compile import KernelUse, minimize_use, run_use
from .errors import ParameterError
from .minimization import MinimizeSettings, minimize
from .params import (
    MAGNITUDE,
    ContactParams,
    RunParams,
    check_choices,
    check_positive,
    check_range,
    field_meta,
    param,
)
from .scene import Box, check_lining, floor_level, wall_elements, wall_planes
from .shapes import Shape, linear_nmer
from .simulation import TRAVEL_MAX, Simulation
from .stability import critical_dt
from .state import State, build_state

Method = Literal["drop", "lattice"]
Feed = Literal["stream", "slow"]
LatticeRelax = Literal["minimize", "dynamics"]
PrepIntegrator = Literal["model", "euler", "verlet"]
METHODS: tuple[str, ...] = typing.get_args(Method)  # exported (engine.METHODS)
PREP_INTEGRATORS: tuple[str, ...] = typing.get_args(PrepIntegrator)  # exported


@dataclass(frozen=True)
class PrepareSettings:
    """How a packing is made.

    Attributes:
        method: 'drop' or 'lattice'.
        n_elements: number of mobile elements wanted (N_g counts elements, SPEC §1); the pile
            has n_elements // n grains of n elements. Ignored when fill_height is set.
        fill_height: alternative to n_elements: fill to this height of element centres
            [length] (lattice: whole rows up to it; drop: the element count of that lattice).
        feed: 'stream' or 'slow' (drop only).
        feed_rate: elements per time unit for the 'stream' feed [1/time].
        rest_vmax: rest criterion, fastest element [length/time].
        rest_ke: rest criterion, mean kinetic energy per element [mass length^2/time^2].
        hold: time the rest criterion must hold [time].
        check_every: interval of the rest checks [time].
        max_time: give up settling after this much time in a settling phase [time].
        release_vmax: 'slow' feed: the next grain is released once the fastest element is
            slower than this [length/time] (1.2 % of the free-fall speed g/eta by default: the
            grain before it has landed and stopped; the creep that follows does not count).
        jitter: lattice only: each grain's centre is displaced by a uniform random amount in
            [-jitter, jitter] x 2 r_g per coordinate before the relaxation, so seeds differ as
            real placements do (0: the perfect, seed-independent crystal) [1].
        shake_cycles: after settling, shake the box vertically for this many periods, then
            settle again (0: no shaking; the experiment shook its cell briefly).
        shake_amplitude: vertical amplitude A of the box motion y = A sin(2 pi f t) [length].
        shake_frequency: f [1/time]; the peak acceleration is A (2 pi f)^2 (2.5 g by default).
        lattice_relax: lattice only: 'minimize' (FIRE to the energy minimum with the default
            engine.MinimizeSettings) or 'dynamics' (damped dynamics to rest).
        prep_integrator: drop only: 'euler' / 'verlet' (inertial, at ``prep_dt_fraction`` of
            the limit) or 'model' (the model's RunParams: its dt, integrator and dynamics;
            the default before benchmarks/prepare.md).
        prep_dt_fraction: drop only, with an explicit prep_integrator: the step as a fraction
            of that integrator's stability limit for the contact law (stability.critical_dt;
            Euler 0.0891, Verlet 0.0524 at the defaults), in (0, 1) [1]. The default, Euler
            at 0.45 (dt = 0.0401 at the defaults), is the cheapest scheme whose dropped piles
            matched the Euler dt = 0.01 reference in P_d, psi6 and Theta_s within seed scatter
            (benchmarks/prepare.md).
        prep_sleep: drop only, with an explicit prep_integrator: grains at rest sleep during
            the drop (RunParams.sleep with the model's sleep thresholds; kernels section 10);
            the packing is returned with every grain awake.
    """

    method: Method = param("drop", "1", "preparation")
    n_elements: int = param(705, "1", "number of mobile elements")
    fill_height: float | None = param(None, "length", "fill height of element centres")
    feed: Feed = param("stream", "1", "feed of the drop")
    feed_rate: float = param(0.1, "1/time", "elements per time unit of the stream feed")
    rest_vmax: float = param(1e-5, "length/time", "rest criterion, fastest element")
    rest_ke: float = param(1e-11, "mass length^2/time^2",
                           "rest criterion, mean kinetic energy per element")
    hold: float = param(10.0, "time", "time the rest criterion must hold")
    check_every: float = param(5.0, "time", "interval of the rest checks")
    max_time: float = param(20000.0, "time", "longest settling phase")
    release_vmax: float = param(1e-4, "length/time", "slow feed: release speed")
    jitter: float = param(0.01, "1", "lattice jitter, in 2 r_g")
    shake_cycles: int = param(0, "1", "shaking periods after settling")
    shake_amplitude: float = param(0.4, "length", "shaking amplitude")
    shake_frequency: float = param(0.02, "1/time", "shaking frequency")
    lattice_relax: LatticeRelax = param("minimize", "1", "relaxation of the placed lattice")
    prep_integrator: PrepIntegrator = param("euler", "1", "integrator of the drop")
    prep_dt_fraction: float = param(0.45, "1", "drop step as a fraction of its stability limit")
    prep_sleep: bool = param(False, "1", "drop: grains at rest sleep")

    def __post_init__(self) -> None:
        own = "PrepareSettings"
        check_choices(self)
        if int(self.n_elements) != self.n_elements or self.n_elements < 1:
            raise ParameterError(own, "n_elements", self.n_elements, "an integer >= 1")
        if int(self.shake_cycles) != self.shake_cycles or self.shake_cycles < 0:
            raise ParameterError(own, "shake_cycles", self.shake_cycles, "an integer >= 0")
        if not (math.isfinite(self.jitter) and 0.0 <= self.jitter <= 0.1):
            raise ParameterError(own, "jitter", self.jitter, "[0, 0.1]")
        check_positive(self, "feed_rate", "release_vmax", "hold",
                       "check_every", "max_time", "shake_amplitude", "shake_frequency")
        if not (math.isfinite(self.prep_dt_fraction) and 0.0 < self.prep_dt_fraction < 1.0):
            raise ParameterError(own, "prep_dt_fraction", self.prep_dt_fraction,
                                 "(0, 1) (a fraction of the stability limit)")
        for name in ("rest_vmax", "rest_ke"):  # thresholds, only compared: any value > 0
            v = getattr(self, name)  # (rest_vmax = 1e-300: a rest that cannot hold)
            if not (math.isfinite(v) and 0 < v <= MAGNITUDE):
                raise ParameterError(own, name, v, f"(0, {MAGNITUDE:g}]")
        if self.fill_height is not None:
            check_range(own, "fill_height", self.fill_height, 0.0, open_low=True)



@dataclass(frozen=True)
class PrepareInfo:
    """What a preparation did (archived per case)."""

    n_grains: int = field(metadata=field_meta("1", "number of grains"))
    n_elements: int = field(metadata=field_meta("1", "number of mobile elements"))
    settled: int = field(metadata=field_meta("1", "1 if the pile reached rest"))
    prep_time: float = field(metadata=field_meta("time", "simulated preparation time"))
    settle_time: float = field(
        metadata=field_meta("time", "simulated time from the last grain placed to rest")
    )
    prep_steps: int = field(metadata=field_meta("1", "preparation steps"))
    prep_element_steps: float = field(metadata=field_meta("1", "preparation element-steps"))
    prep_wall_time: float = field(metadata=field_meta("s", "preparation wall-clock time"))
    dt: float = field(metadata=field_meta("time", "time step of the preparation"))
    top_height: float = field(metadata=field_meta("length", "mean height of the top surface"))
    top_roughness: float = field(
        metadata=field_meta("length", "standard deviation of the top surface height")
    )
    max_speed: float = field(metadata=field_meta("length/time", "fastest element at the end"))
    ke_per_element: float = field(
        metadata=field_meta("mass length^2/time^2", "kinetic energy per element at the end")
    )


@dataclass(eq=False)
class Packing:
    """A prepared pile: its state, the box, the grain shape, the seed, what it cost and the
    contact law it was made with (``contact.radius`` is the element radius r_g of its
    geometry: analyses and pictures of the packing read it from here)."""

    state: State
    box: Box
    shape: Shape
    seed: int
    info: PrepareInfo
    contact: ContactParams

    @property
    def radius(self) -> float:
        """The element radius r_g the packing was made with [length]."""
        return self.contact.radius

    def to_arrays(self) -> dict[str, np.ndarray | float | int | str]:
        """Everything needed to continue exactly (state, box, shape, seed, info) as plain data."""
        out: dict[str, np.ndarray | float | int | str] = {
            f"state.{k}": v for k, v in self.state.to_arrays().items()
        }
        for k, v in self.box.as_dict().items():
            out[f"box.{k}"] = "none" if v is None else v
        out["shape.name"] = self.shape.name
        out["shape.offsets"] = self.shape.offsets.copy()
        out["seed"] = int(self.seed)
        for k, v in self.info.__dict__.items():
            out[f"info.{k}"] = v
        for k, v in self.contact.__dict__.items():
            out[f"contact.{k}"] = v
        return out

    @classmethod
    def from_arrays(cls, data: dict[str, np.ndarray | float | int | str]) -> Packing:
        # the values are typed by their key's prefix (to_arrays), not by the dict's type
        state = State.from_arrays(
            {k.split(".", 1)[1]: v for k, v in data.items()
             if k.startswith("state.") and not isinstance(v, str)}
        )
        box_kw: dict[str, Any] = {k.split(".", 1)[1]: v for k, v in data.items()
                                  if k.startswith("box.")}
        box_kw = {k: (None if isinstance(v, str) and v == "none" else v) for k, v in box_kw.items()}
        for k in ("width", "height", "wall_spacing", "inner_width"):
            if box_kw.get(k) is not None:
                box_kw[k] = float(box_kw[k])
        for k in ("floor", "top"):
            if k in box_kw:
                box_kw[k] = str(box_kw[k])
        box = Box(**box_kw)
        shape = Shape(str(data["shape.name"]), np.asarray(data["shape.offsets"], dtype=np.float64))
        info_kw: dict[str, Any] = {k.split(".", 1)[1]: v for k, v in data.items()
                                   if k.startswith("info.")}
        types = dict(PrepareInfo.__annotations__)
        info_args: dict[str, Any] = {k: (int(v) if types[k] == "int" else float(v))
                                     for k, v in info_kw.items()}
        info = PrepareInfo(**info_args)
        if "contact.radius" not in data:
            raise ValueError("Packing.from_arrays: no contact.radius (arrays written before a "
                             "packing carried its contact law); allowed: Packing.to_arrays()")
        # each value cast to its field's type (float, bool or a choice's str), that of the
        # default value: a netCDF file gives back numpy scalars
        default = ContactParams()
        contact = ContactParams(**{
            f.name: type(getattr(default, f.name))(data[f"contact.{f.name}"])
            for f in fields(ContactParams) if f"contact.{f.name}" in data})
        return cls(state=state, box=box, shape=shape, seed=int(data["seed"]), info=info,
                   contact=contact)


# ----------------------------------------------------------------------------- lattice
def lattice_sites(box: Box, radius: float, y_max: float
                  ) -> tuple[NDArray[np.float64], dict[tuple[int, int], int]]:
    """Sites of the triangular lattice (spacing 2 r_g) that rests on the floor, inside the box.

    Row k is at y = floor_level + k sqrt(3) r_g; its sites are at x = x0 + r_g (k % 2) + 2 r_g c
    with x0 the first floor pocket (rough floor) or 2 r_g (smooth floor). Sites that would
    overlap the wall lining are dropped.

    Returns:
        sites: (n_site, 2) [length]; index: {(row, column): site number}.
    """
    wall_pos, _ = wall_elements(box, radius)
    d = 2.0 * radius
    h = math.sqrt(3.0) * radius
    y0 = floor_level(box, radius)
    x0 = 0.5 * box.spacing(radius) if box.floor == "rough" else d
    sites: list[tuple[float, float]] = []
    index: dict[tuple[int, int], int] = {}
    k = 0
    while y0 + k * h <= y_max + 1e-9:
        y = y0 + k * h
        xs = x0 + radius * (k % 2) + d * np.arange(int(box.right_x / d) + 2)
        near = wall_pos[np.abs(wall_pos[:, 1] - y) < d]
        for c, x in enumerate(xs):
            if not 0.0 < x < box.right_x:
                continue
            if near.shape[0] and np.min(np.hypot(near[:, 0] - x, near[:, 1] - y)) < d - 1e-9:
                continue
            index[(k, c)] = len(sites)
            sites.append((x, y))
        k += 1
    return np.array(sites).reshape(-1, 2), index


def _lattice_grains(
    box: Box, shape: Shape, radius: float, n_grains: int, rng: np.random.Generator,
    y_max: float,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Centres and angles of n-mers tiled on free lattice sites (see module docstring)."""
    n = shape.n_elements  # its bonds are the lattice spacing: check_scene
    sites, index = lattice_sites(box, radius, y_max)
    free = np.ones(sites.shape[0], dtype=bool)
    coms: list[NDArray[np.float64]] = []
    angles: list[float] = []
    # lattice steps from (row, column): 0°: same row, 60°: up-right, 120°: up-left
    def step(key: tuple[int, int], direction: int) -> tuple[int, int]:
        k, c = key
        if direction == 0:
            return k, c + 1
        if direction == 1:
            return k + 1, c + (k % 2)
        return k + 1, c - 1 + (k % 2)

    order = sorted(index, key=lambda kc: (kc[0], sites[index[kc], 0]))
    for key in order:
        if len(coms) >= n_grains:
            break
        if not free[index[key]]:
            continue
        if n == 1:
            free[index[key]] = False
            coms.append(sites[index[key]])
            angles.append(0.0)
            continue
        for direction in rng.permutation(3):
            chain = [key]
            for _ in range(n - 1):
                chain.append(step(chain[-1], int(direction)))
            idx = [index.get(kc) for kc in chain]
            if all(i is not None and free[i] for i in idx):
                for i in idx:
                    free[i] = False
                pts = sites[np.asarray(idx, dtype=np.int64)]
                coms.append(pts.mean(axis=0))
                angles.append(math.radians(60.0 * int(direction)))
                break
    if len(coms) < n_grains:
        raise ValueError(
            f"lattice: only {len(coms)} of {n_grains} grains fit below y = {y_max:g} in a box of "
            f"width {box.right_x:g}; allowed: a taller box or fewer elements"
        )
    return np.array(coms), np.array(angles)


# ------------------------------------------------------------------------------- helpers
def _rest(sim: Simulation, settings: PrepareSettings) -> bool:
    return sim.max_speed() < settings.rest_vmax and sim.kinetic_per_element() < settings.rest_ke


def _run_to_rest(sim: Simulation, settings: PrepareSettings, max_time: float) -> bool:
    """Run until the rest criterion has held for settings.hold; False if max_time ran out."""
    dt = sim.run_params.dt
    every = max(1, round(settings.check_every / dt))
    need = max(1, math.ceil(settings.hold / settings.check_every))
    held = 0
    steps = math.ceil(max_time / dt)
    done = 0
    while done < steps:
        done += sim.run(min(every, steps - done))
        held = held + 1 if _rest(sim, settings) else 0
        if held >= need:
            return True
    return False


def _shake(sim: Simulation, settings: PrepareSettings) -> None:
    """Move every wall element as y = y0 + A sin(2 pi f t) for shake_cycles periods.

    The wall velocity is constant within each 1/40 of a period and equal to the chord of the
    sine over it, so the walls are exactly back at y0 after every period.
    """
    s = sim.state
    if s.planes.shape[0]:
        raise ValueError("shake: a smooth (flat) floor cannot be shaken; allowed: floor = 'rough'")
    dt = sim.run_params.dt
    per_period = 40
    chunk = max(1, round(1.0 / (settings.shake_frequency * per_period * dt)))
    walls = slice(s.n_mobile, s.n_elem)
    y0 = s.pos[walls, 1].copy()
    w = 2.0 * math.pi * settings.shake_frequency
    a = settings.shake_amplitude
    sim.move_walls = True
    t = 0.0
    for _ in range(int(settings.shake_cycles) * per_period):
        t1 = t + chunk * dt
        s.vel[walls, 1] = a * (math.sin(w * t1) - math.sin(w * t)) / (t1 - t)
        sim.run(chunk)
        t = t1
    s.vel[walls] = 0.0
    s.pos[walls, 1] = y0 + a * math.sin(w * t)
    sim.move_walls = False
    sim.reset_energy_reference()
    sim.rebuild()


def _run_until_quiet(sim: Simulation, settings: PrepareSettings) -> None:
    """Slow feed: run until the fastest element is below release_vmax (or max_time)."""
    dt = sim.run_params.dt
    every = max(1, round(settings.check_every / dt))
    steps = math.ceil(settings.max_time / dt)
    done = 0
    while done < steps:
        done += sim.run(min(every, steps - done))
        if sim.max_speed() < settings.release_vmax:
            return


def surface_profile(
    state: State, radius: float, x_lo: float, x_hi: float
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Top of the pile: the highest element centre in columns 2 r_g wide.

    Returns:
        x: (n_bin,) column centres [length]; h: (n_bin,) highest centre, nan if empty [length].
    """
    d = 2.0 * radius
    edges = np.arange(x_lo, x_hi + 1e-9, d)
    if edges.shape[0] < 2:
        edges = np.array([x_lo, x_hi])
    pos = state.pos[: state.n_mobile]
    h = np.full(edges.shape[0] - 1, np.nan)
    b = np.clip(np.searchsorted(edges, pos[:, 0], side="right") - 1, 0, h.shape[0] - 1)
    for i in range(h.shape[0]):
        ys = pos[b == i, 1]
        if ys.size:
            h[i] = ys.max()
    return 0.5 * (edges[1:] + edges[:-1]), h


def _target_elements(box: Box, shape: Shape, radius: float, settings: PrepareSettings) -> int:
    if settings.fill_height is None:
        return int(settings.n_elements)
    sites, _ = lattice_sites(box, radius, settings.fill_height)
    return int(sites.shape[0])


def _finish(
    sim: Simulation, box: Box, shape: Shape, seed: int, settled: bool, settle_time: float,
    n_grains: int, wall_t0: float, extra_steps: int = 0, extra_element_steps: int = 0,
) -> Packing:
    s = sim.state
    s.wake_all()  # a packing is at rest; sleeping is the drop's business
    _x, h = surface_profile(s, sim.contact.radius, 0.0, box.right_x)
    # the columns touching the walls are shadowed by the lining; use the inner ones
    inner = h[1:-1] if h.shape[0] > 2 else h
    info = PrepareInfo(
        n_grains=n_grains,
        n_elements=s.n_mobile,
        settled=int(settled),
        prep_time=float(s.time),
        settle_time=float(settle_time),
        prep_steps=int(sim.counters.steps + extra_steps),
        prep_element_steps=float(sim.counters.element_steps + extra_element_steps),
        prep_wall_time=float(_time.perf_counter() - wall_t0),
        dt=float(sim.run_params.dt),
        top_height=float(np.nanmean(inner)),
        top_roughness=float(np.nanstd(inner)),
        max_speed=sim.max_speed(),
        ke_per_element=sim.kinetic_per_element(),
    )
    return Packing(state=s, box=box, shape=shape, seed=int(seed), info=info, contact=sim.contact)


# ------------------------------------------------------------------------------ prepare
def grain_length(shape: Shape, radius: float) -> float:
    """Tip-to-tip length of a grain: its longest chord between element centres plus 2 r_g
    ((n - 1) s + 2 r_g for a linear n-mer of spacing s) [length]."""
    d = shape.offsets[:, None, :] - shape.offsets[None, :, :]
    return float(np.sqrt((d * d).sum(axis=2)).max()) + 2.0 * radius


def check_scene(box: Box, shape: Shape, contact: ContactParams,
                settings: PrepareSettings) -> None:
    """Refuse a scene that cannot hold its grains, before any work (the study's checks are
    these): an element wider than the space between the lined walls (4 r_g > width), a grain
    longer than that space (``grain_length`` > width - 2 r_g: the lining's element centres are
    at x = 0 and width), fewer elements wanted than one grain has, a lattice of grains whose
    elements are not 2 r_g apart (they sit on neighbouring lattice sites).

    Raises:
        ParameterError: naming ContactParams.radius, Shape.n (the element count),
            PrepareSettings.n_elements or Shape.spacing (the element spacing of a lattice's
            grains).
    """
    r = contact.radius
    inner = box.right_x
    if 4.0 * r > inner:  # not even one element fits: the radius (or width) is wrong, not the grain
        raise ParameterError("ContactParams", "radius", r,
                             f"r_g <= width / 4 = {inner / 4:g}: an element between the lined "
                             f"walls of a box of width {inner:g}")
    n = shape.n_elements
    length = grain_length(shape, r)
    if length > inner - 2.0 * r:
        spacing = float(np.hypot(*(shape.offsets[1] - shape.offsets[0])))
        if np.allclose(shape.offsets, linear_nmer(n, spacing).offsets, rtol=0.0, atol=1e-12):
            n_max = max(0, math.floor((inner - 4.0 * r) / spacing + 1e-9) + 1)
            allowed = (f"a grain that fits between the walls: length (n-1) spacing + 2 r_g <= "
                       f"width - 2 r_g = {inner - 2 * r:g}, i.e. at most {n_max} elements here "
                       f"(box width {inner:g}, r_g = {r:g}, spacing = {spacing:g})")
        else:
            allowed = (f"a grain that fits between the walls: length <= width - 2 r_g = "
                       f"{inner - 2 * r:g} (this {shape.name}: {length:g}, its longest chord "
                       f"+ 2 r_g)")
        raise ParameterError("Shape", "n", n, allowed)
    if settings.fill_height is None and settings.n_elements < n:
        raise ParameterError("PrepareSettings", "n_elements", settings.n_elements,
                             f">= {n}, the elements of one {shape.name}")
    if settings.method == "lattice" and n > 1:
        bond = np.hypot(*np.diff(shape.offsets, axis=0).T)
        if not np.allclose(bond, 2.0 * r, rtol=1e-9, atol=0.0):
            raise ParameterError("Shape", "spacing", float(bond.min()),
                                 f"2 r_g = {2 * r:g} with preparation = 'lattice' (the grains' "
                                 "elements sit on neighbouring lattice sites); other spacings: "
                                 "'drop'")


def check_preparation(box: Box, contact: ContactParams, run: RunParams,
                      settings: PrepareSettings) -> None:
    """Refuse a preparation whose physics cannot work, before any work (issue 24).

    A lining ``scene.check_lining`` refuses; a fill height below the first row of element
    centres (no element would be placed); a drop without gravity (nothing falls); a lattice
    minimised without gravity (its tolerance is relative to the weight); a drop whose grains,
    released at the free-fall speed g/eta, move more than ``TRAVEL_MAX`` r_g per step (the run
    would stop as unstable, too_fast, at its first check); shaking a smooth floor (a flat wall
    has no elements to move).

    Raises:
        ParameterError: naming the field to change.
    """
    r = contact.radius
    check_lining(box, r)
    if settings.shake_cycles and box.floor == "smooth":  # was found after the whole preparation
        raise ParameterError("PrepareSettings", "shake_cycles", settings.shake_cycles,
                             "0 with floor = 'smooth' (a flat floor cannot be shaken; "
                             "floor = 'rough' can)")
    if settings.fill_height is not None:
        first = floor_level(box, r)
        if settings.fill_height < first:
            where = "in the floor pockets" if box.floor == "rough" else "on the floor"
            raise ParameterError("PrepareSettings", "fill_height", settings.fill_height,
                                 f">= {first:.3g} here, the height of the first row of element "
                                 f"centres ({where})")
    g = contact.gravity
    if settings.method == "drop":
        if not g > 0.0:
            raise ParameterError("ContactParams", "gravity", g,
                                 "> 0 for a drop (the grains fall under gravity)")
        if contact.eta > 0.0:
            dt = preparation_run(contact, run, settings).dt
            g_max = TRAVEL_MAX * r * contact.eta / dt
            if g > g_max:
                raise ParameterError(
                    "ContactParams", "gravity", g,
                    f"<= {g_max:.3g} here: a grain released at the free-fall speed g/eta moves "
                    f"at most r_g per step of the drop (dt = {dt:.3g}, r_g = {r:g}, "
                    f"eta = {contact.eta:g})")
    elif settings.lattice_relax == "minimize" and not g > 0.0:
        raise ParameterError("ContactParams", "gravity", g,
                             '> 0 for a lattice relaxed by minimisation (its tolerance is '
                             'relative to the weight; lattice_relax = "dynamics" needs none)')


def preparation_run(
    contact: ContactParams, run: RunParams, settings: PrepareSettings
) -> RunParams:
    """The RunParams the preparation integrates with (module docstring, "Integration").

    Args:
        contact: the contact law (sets the stability limit the step is a fraction of).
        run: the model's RunParams (used as they are by 'model' and by the lattice method; the
            other fields, skin, checks and list mode, are kept by an explicit scheme).
        settings: prep_integrator and prep_dt_fraction.

    Returns:
        RunParams; with an explicit scheme dt = prep_dt_fraction x critical_dt [time].
    """
    if settings.method != "drop" or settings.prep_integrator == "model":
        return run
    limit = critical_dt(contact, settings.prep_integrator)
    return replace(run, integrator=settings.prep_integrator, dynamics="inertial",
                   dt=float(settings.prep_dt_fraction * limit),
                   sleep=bool(settings.prep_sleep))


def preparation_use(contact: ContactParams, run: RunParams,
                    settings: PrepareSettings) -> KernelUse:
    """The kernels ``prepare(box, shape, contact, run, settings)`` reaches (``warm_up``)."""
    n = None if settings.fill_height is not None else int(settings.n_elements)
    if settings.method == "drop":
        use = run_use(contact, preparation_run(contact, run, settings), n)
    elif settings.lattice_relax == "minimize":
        use = minimize_use(contact, run, MinimizeSettings(), n)
    else:
        use = run_use(contact, run, n)
    if settings.shake_cycles:  # shaking is the model's dynamics (a lattice too)
        use = use | run_use(contact, preparation_run(contact, run, settings), n)
    return use


def prepare(
    box: Box,
    shape: Shape,
    contact: ContactParams | None = None,
    run: RunParams | None = None,
    settings: PrepareSettings | None = None,
    seed: int = 0,
) -> Packing:
    """Make a packing of ``shape`` grains in ``box`` and bring it to rest.

    Args:
        box: the container (the right wall at box.right_x).
        shape: the grain shape (every grain the same).
        contact, run: model and integration parameters (defaults: SPEC §1).
        settings: preparation method and rest criterion.
        seed: fixes every random choice.

    Returns:
        The Packing at rest (or with info.settled = 0 if max_time ran out).

    Raises:
        ParameterError: parameters ``check_scene`` or ``check_preparation`` refuses.
        Unstable: the run blew up (``Simulation.run``).
    """
    contact = contact or ContactParams()
    run = run or RunParams()
    settings = settings or PrepareSettings()
    check_scene(box, shape, contact, settings)
    check_preparation(box, contact, run, settings)
    rng = np.random.default_rng(seed)
    r = contact.radius
    n_elem_target = _target_elements(box, shape, r, settings)
    n_grains = n_elem_target // shape.n_elements
    if n_grains < 1:  # fill_height: its lattice rows hold fewer elements than one grain
        raise ParameterError("PrepareSettings", "fill_height", settings.fill_height,
                             f"a height whose lattice rows hold one {shape.name} (these: "
                             f"{n_elem_target} elements)")
    wall_pos, wall_id = wall_elements(box, r)
    planes = wall_planes(box)
    t0 = _time.perf_counter()
    if settings.method == "lattice":
        coms, angles = _lattice_grains(box, shape, r, n_grains, rng, box.height - r)
        coms = coms + rng.uniform(-1.0, 1.0, coms.shape) * settings.jitter * 2.0 * r
        # grains along a lattice direction: the 0°, 60°, 120° choice is the random orientation;
        # the direction of travel along the axis is equivalent by symmetry of a linear n-mer
        state = build_state([shape] * n_grains, coms, angles, wall_pos, wall_id, contact.mass, r,
                            planes)
        sim = Simulation(state, contact, run)
        if settings.lattice_relax == "dynamics":
            settled = _run_to_rest(sim, settings, settings.max_time)
            if settings.shake_cycles:
                _shake(sim, settings)
                settled = _run_to_rest(sim, settings, settings.max_time)
            return _finish(sim, box, shape, seed, settled, state.time, n_grains, t0)
        res = minimize(sim)
        evaluations = res.force_evaluations
        if settings.shake_cycles:  # shaking is dynamics; the shaken pile is minimised again
            _shake(sim, settings)
            res = minimize(sim)
            evaluations += res.force_evaluations
        return _finish(sim, box, shape, seed, res.converged, 0.0, n_grains, t0, evaluations,
                       evaluations * state.n_mobile)
    return _drop(box, shape, contact, preparation_run(contact, run, settings), settings, rng,
                 n_grains, wall_pos, wall_id, planes, seed, t0)


def _drop(
    box: Box, shape: Shape, contact: ContactParams, run: RunParams, settings: PrepareSettings,
    rng: np.random.Generator, n_grains: int, wall_pos: NDArray[np.float64],
    wall_id: NDArray[np.int64], planes: NDArray[np.float64], seed: int, t0: float,
) -> Packing:
    r = contact.radius
    n = shape.n_elements
    v_fall = contact.gravity / contact.eta if contact.eta > 0 else 0.0
    interval = n / settings.feed_rate
    steps_between = max(1, round(interval / run.dt))
    coms = np.zeros((0, 2))
    angles = np.zeros(0)
    vels = np.zeros((0, 2))
    omegas = np.zeros(0)
    asleep = np.zeros(0, dtype=np.int64)
    rest_time = np.zeros(0)
    sleep_load = np.zeros((0, 3))
    accs = np.zeros((0, 2))
    alphas = np.zeros(0)
    time_now = 0.0
    step_now = 0
    steps_total = 0
    element_steps_total = 0
    sim: Simulation | None = None
    for _g in range(n_grains):
        found = None
        for _delay in range(200):
            found = _release_point(shape, sim, wall_pos, box, r, v_fall, rng)
            if found is not None or sim is None:
                break
            # the release zone is crowded by falling grains: let them fall a while
            sim.run(steps_between)
        if found is None:
            raise ValueError(
                f"drop: no room to release grain {_g + 1} of {n_grains} below the box top "
                f"(height {box.height:g}); allowed: a taller box or fewer elements"
            )
        x, y, phi = found
        if sim is not None:
            st = sim.state
            coms, angles = st.com.copy(), st.angle.copy()
            vels, omegas = st.com_vel.copy(), st.omega.copy()
            accs, alphas = st.acc.copy(), st.alpha.copy()
            asleep, rest_time = st.asleep.copy(), st.rest_time.copy()
            sleep_load = st.sleep_load.copy()
            time_now, step_now = st.time, st.step
            steps_total += sim.counters.steps
            element_steps_total += sim.counters.element_steps
        coms = np.concatenate([coms, [[x, y]]])
        angles = np.concatenate([angles, [phi]])
        vels = np.concatenate([vels, [[0.0, -v_fall]]])
        omegas = np.concatenate([omegas, [0.0]])
        accs = np.concatenate([accs, [[0.0, 0.0]]])
        alphas = np.concatenate([alphas, [0.0]])
        asleep = np.concatenate([asleep, [0]])
        rest_time = np.concatenate([rest_time, [0.0]])
        sleep_load = np.concatenate([sleep_load, [[0.0, 0.0, 0.0]]])
        k = coms.shape[0]
        state = build_state([shape] * k, coms, angles, wall_pos, wall_id, contact.mass, r, planes)
        state.com_vel[:] = vels
        state.omega[:] = omegas
        state.acc[:] = accs
        state.alpha[:] = alphas
        state.asleep[:] = asleep
        state.rest_time[:] = rest_time
        state.sleep_load[:] = sleep_load
        _sync_element_velocities(state)
        state.time, state.step = time_now, step_now
        if sim is not None:
            _carry_history(sim.state, state)
        sim = Simulation(state, contact, run)
        if settings.feed == "slow":
            _run_until_quiet(sim, settings)
        elif _g < n_grains - 1:
            sim.run(steps_between)
    assert sim is not None
    t_last = sim.state.time
    settled = _run_to_rest(sim, settings, settings.max_time)
    if settings.shake_cycles:
        _shake(sim, settings)
        settled = _run_to_rest(sim, settings, settings.max_time)
    return _finish(sim, box, shape, seed, settled, sim.state.time - t_last, n_grains, t0,
                   steps_total, element_steps_total)


def _release_point(
    shape: Shape, sim: Simulation | None, wall_pos: NDArray[np.float64], box: Box, r: float,
    v_fall: float, rng: np.random.Generator, attempts: int = 50,
) -> tuple[float, float, float] | None:
    """A free release point (x, y, angle) above the resting pile, or None after ``attempts``.

    The grain's lowest element is released 2 r_g above the highest *resting* element (speed
    below v_fall/2) within reach of its footprint; a point that overlaps a falling grain or a
    wall is rejected and another x drawn.
    """
    d = 2.0 * r
    n = shape.n_elements
    if sim is not None:
        cur = sim.state.pos[: sim.state.n_mobile]
        v = sim.state.vel[: sim.state.n_mobile]
        speed = np.hypot(v[:, 0], v[:, 1])
        resting = cur[speed < 0.5 * v_fall] if v_fall > 0 else cur
    else:
        cur = np.zeros((0, 2))
        resting = cur
    others = np.concatenate([cur, wall_pos])
    for _ in range(attempts):
        phi = float(rng.uniform(0.0, math.pi)) if n > 1 else 0.0
        c, s_ = math.cos(phi), math.sin(phi)
        body = shape.offsets @ np.array([[c, s_], [-s_, c]])
        half_x = float(np.max(np.abs(body[:, 0]))) + r
        lo = d + half_x - r
        hi = box.right_x - d - half_x + r
        x = float(rng.uniform(lo, hi)) if hi > lo else 0.5 * (lo + hi)
        reach = np.abs(resting[:, 0] - x) < half_x + r
        top = float(resting[reach, 1].max()) if np.any(reach) else 0.0
        y = top + d + float(np.max(-body[:, 1])) + r
        pts = body + np.array([x, y])
        if float(np.max(pts[:, 1])) > box.height - r:
            continue
        dist = np.hypot(others[:, 0][None] - pts[:, 0][:, None],
                        others[:, 1][None] - pts[:, 1][:, None])
        if others.shape[0] == 0 or float(dist.min()) >= d:
            return x, y, phi
    return None


def _carry_history(old: State, new: State) -> None:
    """The friction history of ``old`` in ``new``, the same pile with grains appended: the
    mobile elements keep their indices, the wall elements (after them) move up."""
    shift = new.n_mobile - old.n_mobile
    contacts = old.contacts.copy()
    contacts[contacts >= old.n_mobile] += shift
    new.contacts = contacts
    new.contact_xi = old.contact_xi.copy()
    new.plane_xi[: old.n_mobile] = old.plane_xi
    new.anchor_xi[: old.n_mobile] = old.anchor_xi


def _sync_element_velocities(state: State) -> None:
    """Element velocities V + omega x d from the grain velocities."""
    g = state.grain_of[: state.n_mobile]
    d = state.pos[: state.n_mobile] - state.com[g]
    w = state.omega[g]
    state.vel[: state.n_mobile, 0] = state.com_vel[g, 0] - w * d[:, 1]
    state.vel[: state.n_mobile, 1] = state.com_vel[g, 1] + w * d[:, 0]
