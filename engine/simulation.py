"""Simulation: owns a State, its parameters and neighbour buffers, and drives the kernels.

The run loop follows HOOMD-blue's contract, Numba-shaped (style §4.3); see ``Simulation.run``.

Spatial sorting (large scenes). The kernels stream over elements in memory order, and a
neighbour's data is in cache only when its index is near; once the grains' numbering has no
relation to their place (a pile whose grains mixed, or were numbered in any other order), every
partner is a cache miss. With ``spatial_sort`` the kernels run on a private copy of the State
whose grains are renumbered in cell order of their centres (``neighbors.spatial_order``, as
LAMMPS's ``atom_modify sort``) at every list rebuild; grains stay contiguous and walls stay after
the mobiles. The public ``state`` keeps its order: it is copied into the private one whenever
the caller may have changed it (``run``, ``rebuild``, ``forces``, ``grain_loads``,
``energies``) and back at the end of ``run`` and around every recorder and ``until`` call. The
per-element force sums then run in another order, so results differ from the unsorted path at
rounding level; it is on by default only from ``SORT_MIN_ELEMENTS`` mobile elements (the
benchmark's measure of where it pays), so smaller piles run the unsorted path bit for bit.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from enum import IntEnum
from typing import Protocol

import numpy as np

from . import kernels, neighbors
from .errors import ParameterError, Unstable
from .params import ContactParams, RunParams, as_kernel, check_dynamics
from .scene import FLOOR, LEFT, RIGHT, TOP
from .stability import check_dt, step_limit
from .state import State

# mobile elements from which spatial sorting is on by default (measured: benchmarks/engine.md)
SORT_MIN_ELEMENTS = 10_000
# an element may travel at most this many r_g in one step: beyond it, it can pass an element or
# the lining between two steps without ever overlapping it (the overlap bound sees step ends)
TRAVEL_MAX = 1.0
# the State fields that the kernels change (copied between the public and the sorted State)
_ELEMENT_FIELDS = ("pos", "vel")
_GRAIN_FIELDS = ("com", "angle", "com_vel", "omega", "acc", "alpha", "asleep", "rest_time",
                 "sleep_load")
# the per-element friction history (rows: mobile elements)
_MOBILE_HISTORY = ("plane_xi", "anchor_xi")


def _take_dynamic(src: State, dst: State, elements: np.ndarray, grains: np.ndarray,
                  inverse: np.ndarray) -> None:
    """dst's element fields = src's at ``elements``, grain fields at ``grains``; scalars copied;
    the friction history renumbered (``inverse``: src element -> dst element)."""
    for name in _ELEMENT_FIELDS:
        np.take(getattr(src, name), elements, axis=0, out=getattr(dst, name))
    for name in _GRAIN_FIELDS:
        np.take(getattr(src, name), grains, axis=0, out=getattr(dst, name))
    n_mobile = src.n_mobile
    for name in _MOBILE_HISTORY:
        np.take(getattr(src, name), elements[:n_mobile], axis=0, out=getattr(dst, name))
    pairs = inverse[src.contacts]
    dst.contacts = np.sort(pairs, axis=1) if pairs.size else pairs.reshape(0, 2)
    dst.contact_xi = src.contact_xi.copy()
    dst.gravity_angle, dst.time, dst.step = src.gravity_angle, src.time, src.step


def _box_lines(s: State) -> tuple[float, float, float, float] | None:
    """(x_lo, x_hi, y_lo, y_hi): the lines an element centre cannot cross without passing
    through the box's lining (the centres of the left, right, floor and lid lining; a smooth
    floor's plane), from the lining as it is now (the collapse moves the right wall). None
    without a box: a state whose lining has no left and right walls (``scene.wall_elements``
    always makes both; tests' free scenes label their immobile elements 'floor' only). An
    open top has no upper line (a grain above the walls falls back in, or below the floor)."""
    wall_id = s.wall_id
    if not (np.any(wall_id == LEFT) and np.any(wall_id == RIGHT)):
        return None
    walls = s.pos[s.n_mobile:]
    x_lo = float(walls[wall_id == LEFT, 0].max())
    x_hi = float(walls[wall_id == RIGHT, 0].min())
    floor = wall_id == FLOOR
    y_lo = -np.inf
    if np.any(floor):
        y_lo = float(walls[floor, 1].min())
    for nx, ny, c in s.planes:  # a smooth floor n.x >= c with n = (0, 1)
        if nx == 0.0 and ny > 0.0:
            y_lo = max(y_lo, float(c / ny))
    top = wall_id == TOP
    y_hi = float(walls[top, 1].max()) if np.any(top) else np.inf
    return x_lo, x_hi, y_lo, y_hi


def check_contained(s: State, step: int, load: str) -> None:
    """Raise Unstable('escaped') when a mobile element of ``s`` is outside its box.

    Args:
        s: the state (its lining gives the box, ``_box_lines``).
        step: the step (or minimisation iteration) to report.
        load: the parameters to name in the diagnosis ("gravity g = …, k_g = …, dt = …").
    """
    lines = _box_lines(s)
    if lines is None or s.n_mobile == 0:
        return
    x_lo, x_hi, y_lo, y_hi = lines
    pos = s.pos[: s.n_mobile]
    # the common case in four reductions (fmin/fmax skip a nan, which no mask below flags
    # either); the masks only to report
    lo = np.fmin.reduce(pos, axis=0)
    hi = np.fmax.reduce(pos, axis=0)
    if not (lo[1] < y_lo or lo[0] < x_lo or hi[0] > x_hi or hi[1] > y_hi):
        return
    for side, bad in (("below the floor", pos[:, 1] < y_lo),
                      ("beyond the left wall", pos[:, 0] < x_lo),
                      ("beyond the right wall", pos[:, 0] > x_hi),
                      ("above the lid", pos[:, 1] > y_hi)):
        if bad.any():
            k = int(np.argmax(bad))
            raise Unstable(
                "escaped", step,
                f"{int(np.count_nonzero(bad))} element(s) {side} (e.g. at ({pos[k, 0]:.4g}, "
                f"{pos[k, 1]:.4g}); the box's lining: x in [{x_lo:g}, {x_hi:g}], y from "
                f"{y_lo:g}): it passed through the lining, contacts not resolved at {load}",
            )


class Status(IntEnum):
    """Mirror of the status codes of kernels.advance."""

    OK = kernels.OK
    REBUILD = kernels.REBUILD
    NONFINITE = kernels.NONFINITE
    OVERLAP = kernels.OVERLAP
    NOCONVERGE = kernels.NOCONVERGE


class Recorder(Protocol):
    """Samples the state every ``every`` steps (when state.step % every == 0)."""

    every: int

    def record(self, sim: Simulation) -> None: ...


@dataclass
class Counters:
    """Work done by a Simulation: steps, mobile element-steps, list rebuilds, wall time [s]."""

    steps: int = 0
    element_steps: int = 0
    rebuilds: int = 0
    wall_time: float = 0.0
    cg_iterations: int = 0  # overdamped dynamics: velocity-solve iterations (force passes)


@dataclass(frozen=True)
class Energies:
    """Kinetic, elastic and gravitational energy [mass length^2/time^2]."""

    kinetic: float
    elastic: float
    gravitational: float

    @property
    def total(self) -> float:
        return self.kinetic + self.elastic + self.gravitational


class Simulation:
    """Runs the model of SPEC §1 on a State.

    Args:
        state: the system; it is changed in place.
        contact: the force law.
        run: step, integrator, skin, thread mode, blow-up bounds.
        check_step: refuse a step beyond the stability limit (stability.check_dt); without it
            the limit is still computed (dt_limit, named in Unstable diagnoses).
        spatial_sort: run the kernels on a copy renumbered in space at every list rebuild (see
            the module docstring); None: on from SORT_MIN_ELEMENTS mobile elements.

    Attributes:
        gravity_rate: d theta/dt of gravity's direction [rad/time] (tilt protocols set it).
        move_walls: advance wall elements by their velocities (protocols that move walls).
        counters: work done so far.
        dt_limit: the computed stability limit [time].
        spatial_sort: whether the kernels run on a spatially sorted copy.
    """

    def __init__(
        self,
        state: State,
        contact: ContactParams | None = None,
        run: RunParams | None = None,
        check_step: bool = True,
        spatial_sort: bool | None = None,
    ) -> None:
        self.state = state
        self.contact = contact or ContactParams()
        self.run_params = run or RunParams()
        check_dynamics(self.contact, self.run_params)
        self.overdamped = self.run_params.dynamics == "overdamped"
        # without the check the limit is still computed (not enforced): diagnoses name it
        self.dt_limit = (check_dt(self.contact, self.run_params) if check_step
                         else step_limit(self.contact, self.run_params)[0])
        self.kp = as_kernel(self.contact, self.run_params)
        rp = self.run_params
        # sleeping (kernels section 10): its own kernel, frictionless or frictional
        self.sleep = rp.sleep
        self._sp = kernels.SleepParams(
            speed=float(rp.sleep_speed), force=float(rp.sleep_force), hold=float(rp.sleep_hold),
            wake_speed=float(rp.wake_speed), wake_force=float(rp.wake_force))
        self.asleep = 0  # grains asleep after the last kernel call
        # the damping-only force pass of the overdamped velocity solve
        self._kp_damping = self.kp._replace(k_g=0.0, gravity=0.0)
        self.gravity_rate = 0.0
        self.move_walls = False
        self.counters = Counters()
        if self.run_params.parallel:
            self.mode = kernels.PARALLEL_FULL
        elif self.run_params.newton3:
            self.mode = kernels.SERIAL_HALF
        else:
            self.mode = kernels.SERIAL_FULL
        n_mobile = state.n_mobile
        if spatial_sort is not None and not isinstance(spatial_sort, (bool, np.bool_)):
            raise ParameterError("Simulation", "spatial_sort", spatial_sort,
                                 f"True, False or None (None: on from {SORT_MIN_ELEMENTS} "
                                 "mobile elements)")
        self.spatial_sort = (n_mobile >= SORT_MIN_ELEMENTS if spatial_sort is None
                             else bool(spatial_sort))
        # the State the kernels and the neighbour buffers index: the public one, or a copy in
        # cell order with its permutations (kernel grain k is public grain _gorder[k], kernel
        # element k public element _eorder[k]; _ginv, _einv the inverses)
        self._work = state.copy() if self.spatial_sort else state
        self._gorder = np.arange(state.n_grain, dtype=np.int64)
        self._eorder = np.arange(state.n_elem, dtype=np.int64)
        self._ginv = self._gorder.copy()
        self._einv = self._eorder.copy()
        self._force = np.zeros((n_mobile, 2))
        self._ovl = np.zeros(n_mobile)
        self._nbr_start = np.zeros(n_mobile + 1, dtype=np.int64)
        self._nbr_idx = np.zeros(max(16, 8 * n_mobile), dtype=np.int64)
        self._pos_ref = state.pos.copy()
        # static friction (kernels section 8): the contact history aligned with the list
        # (valid once imported from the State: _import_history), the spin torques
        self.friction = self.contact.friction
        self._hist = np.zeros(self._nbr_idx.shape[0])
        self._hist_valid = False
        self._tau = np.zeros(n_mobile)
        self._phase = 0
        # (total, soft, gravity angle) at the last energy check (see _check_energy)
        self._energy_ref: tuple[float, float, float] | None = None
        self.max_overlap = 0.0
        self._rebuild()
        if self.run_params.integrator == "verlet" and not self.overdamped and state.step == 0:
            self._prime()
            self._push()

    # ------------------------------------------------------------------ lists
    @property
    def cutoff(self) -> float:
        return 2.0 * self.contact.radius + self.run_params.skin

    @property
    def kernel_state(self) -> State:
        """The State the neighbour buffers index: ``state`` itself, or with ``spatial_sort`` a
        copy in cell order, current only inside ``run`` and right after the public methods."""
        return self._work

    def _pull(self) -> None:
        """Public state -> the kernels' (the caller may have changed the public one)."""
        self._pull_arrays()
        self._import_history()

    def _push(self) -> None:
        """The kernels' state -> public state, in the public order."""
        self._export_history()
        self._push_arrays()

    def _pull_arrays(self) -> None:
        """Public state -> the sorted copy (arrays only)."""
        if self._work is not self.state:
            _take_dynamic(self.state, self._work, self._eorder, self._gorder, self._einv)
            self._work.planes = self.state.planes

    def _push_arrays(self) -> None:
        """The sorted copy -> public state (arrays only)."""
        if self._work is not self.state:
            _take_dynamic(self._work, self.state, self._einv, self._ginv, self._eorder)

    def _import_history(self, fresh: bool = False) -> None:
        """The kernels' State's contact history -> the list-aligned buffer. A stretched spring
        that an old list does not hold means the list is stale for these positions (the caller
        moved them): rebuild, which imports again; one that a ``fresh`` list (built at these
        positions) does not hold is an open contact, and forgotten."""
        if not self.friction:
            return
        s = self._work
        lost = kernels.history_to_list(s.contacts, s.contact_xi, self._nbr_start, self._nbr_idx,
                                       self.mode == kernels.SERIAL_HALF, self._hist)
        self._hist_valid = True
        if lost and not fresh:
            self._hist_valid = False
            self._rebuild()

    def _export_history(self) -> None:
        """The list-aligned buffer -> the kernels' State (when it holds the current history)."""
        if not (self.friction and self._hist_valid):
            return
        s = self._work
        s.contacts, s.contact_xi = kernels.history_from_list(
            self._nbr_start, self._nbr_idx, self._hist, s.n_mobile,
            self.mode == kernels.SERIAL_HALF)

    def _sort(self) -> None:
        """Renumber the sorted copy in cell order of the grain centres (cell side: the list
        cutoff). The order is a function of the current centres alone (a stable sort from the
        public order), so it does not depend on the history of earlier sorts."""
        p, w = self.state, self._work
        order = neighbors.spatial_order(w.com[self._ginv], self.cutoff)
        if np.array_equal(order, self._gorder):
            return  # the common case in a pile at rest: no copy at all
        self._push_arrays()
        n_mobile = p.n_mobile
        sizes = np.diff(p.grain_start)[order]
        start = np.zeros(p.n_grain + 1, dtype=np.int64)
        np.cumsum(sizes, out=start[1:])
        # element k of the new numbering: element k - start[g] of public grain order[g]
        emob = np.arange(n_mobile, dtype=np.int64) + np.repeat(p.grain_start[order] - start[:-1],
                                                               sizes)
        self._gorder = order
        self._eorder[:n_mobile] = emob
        self._ginv[order] = np.arange(p.n_grain, dtype=np.int64)
        self._einv[emob] = np.arange(n_mobile, dtype=np.int64)
        w.grain_start[:] = start
        w.grain_of[:n_mobile] = np.repeat(np.arange(p.n_grain, dtype=np.int64), sizes)
        np.take(p.body_offset, emob, axis=0, out=w.body_offset)
        np.take(p.mass, order, out=w.mass)
        np.take(p.inertia, order, out=w.inertia)
        self._pull_arrays()

    def rebuild(self) -> None:
        """Rebuild the neighbour list at the current positions."""
        self._pull_arrays()
        self._hist_valid = False  # the State's history is the current one
        self._rebuild()

    def _rebuild(self) -> None:
        # the history leaves the old list for the State and comes back onto the new one
        self._export_history()
        self._hist_valid = False
        if self.spatial_sort:
            self._sort()
        s = self._work
        half = self.mode == kernels.SERIAL_HALF
        need = neighbors.build_neighbors(
            s.pos, s.grain_of, s.n_mobile, self.cutoff, half, self._nbr_start, self._nbr_idx
        )
        if need > self._nbr_idx.shape[0]:
            self._nbr_idx = np.zeros(int(need * 1.5) + 16, dtype=np.int64)
            self._hist = np.zeros(self._nbr_idx.shape[0])
            neighbors.build_neighbors(
                s.pos, s.grain_of, s.n_mobile, self.cutoff, half, self._nbr_start, self._nbr_idx
            )
        self._pos_ref[...] = s.pos
        self.counters.rebuilds += 1
        self._import_history(fresh=True)

    def neighbor_list(self) -> tuple[np.ndarray, np.ndarray]:
        """(nbr_start, nbr_idx) CSR of the current list in the public numbering (a view; do not
        modify). With ``spatial_sort``, a copy renumbered from ``kernel_state``'s numbering: a
        half list then holds a mobile pair in the row of the element that comes first in the
        kernel order, which need not be the smaller public index."""
        start, idx = self._nbr_start, self._nbr_idx[: self._nbr_start[-1]]
        if self._work is self.state:
            return start, idx
        n_mobile = self.state.n_mobile
        rows = self._einv[:n_mobile]  # kernel row of each public row
        lens = np.diff(start)[rows]
        out_start = np.zeros(n_mobile + 1, dtype=np.int64)
        np.cumsum(lens, out=out_start[1:])
        within = np.arange(out_start[-1], dtype=np.int64) - np.repeat(out_start[:-1], lens)
        out_idx = self._eorder[idx[np.repeat(start[rows], lens) + within]]
        return out_start, out_idx

    # ----------------------------------------------------------------- forces
    def forces(self) -> np.ndarray:
        """(n_mobile, 2) element forces at the current state [force]."""
        self._pull()
        self._forces()
        if self._work is self.state:
            return self._force.copy()
        return self._force[self._einv[: self.state.n_mobile]]

    def _forces(self) -> None:
        s = self._work
        if self.friction:
            kernels.compute_forces_friction(
                s.pos, s.vel, s.omega, s.grain_of, self._nbr_start, self._nbr_idx,
                self.mode == kernels.SERIAL_HALF, s.n_mobile, s.planes, self.kp,
                s.gravity_angle, self.run_params.dt, self._hist, s.plane_xi,
                s.anchor_xi, self._force, self._tau, self._ovl,
            )
            return
        kernels.compute_forces(
            s.pos, s.vel, self._nbr_start, self._nbr_idx, s.n_mobile, s.planes, self.kp,
            s.gravity_angle, self.mode, self._force, self._ovl,
        )

    def grain_loads(self) -> np.ndarray:
        """(n_grain, 3) net force and torque per grain at the current state."""
        self._pull()
        out = self._grain_loads()
        return out if self._work is self.state else out[self._ginv]

    def _grain_loads(self) -> np.ndarray:
        """grain_loads in the kernel numbering, at the sorted copy as it is."""
        s = self._work
        self._forces()
        out = np.zeros((s.n_grain, 3))
        kernels.grain_loads(s.grain_start, s.pos, s.com, self._force, out)
        if self.friction:
            # the tangential forces' torques about the element centres, on the grains that turn
            spin = np.add.reduceat(self._tau, s.grain_start[:-1]) if s.n_grain else self._tau[:0]
            turns = (np.diff(s.grain_start) > 1) | self.contact.rolling
            out[:, 2] += np.where(turns, spin, 0.0)
        return out

    def _prime(self) -> None:
        """Verlet needs the acceleration of the current state before its first step."""
        s = self._work
        loads = self._grain_loads()
        s.acc[:] = loads[:, :2] / s.mass[:, None]
        multi = np.diff(s.grain_start) > 1
        s.alpha[:] = np.where(multi, loads[:, 2] / s.inertia, 0.0)

    def energies(self) -> Energies:
        self._pull()
        return self._energies()

    def _energies(self) -> Energies:
        s = self._work
        ke, ue, ug = kernels.energies(
            s.pos, s.com, s.com_vel, s.omega, s.mass, s.inertia, self._nbr_start, self._nbr_idx,
            s.n_mobile, s.planes, self.kp, s.gravity_angle, self.mode == kernels.SERIAL_HALF,
        )
        if self.friction:  # the tangential springs and anchors: (1/2) k_t m xi^2 each
            stretched = (float(np.dot(self._hist, self._hist)) + float(np.sum(s.plane_xi ** 2))
                         + float(np.sum(s.anchor_xi ** 2)))
            ue += 0.5 * self.kp.k_t * self.contact.mass * stretched
        return Energies(ke, ue, ug)

    def reset_energy_reference(self) -> None:
        """Forget the energy of the last check (call after adding energy: grains, wall moves)."""
        self._energy_ref = None

    # ------------------------------------------------------------------- run
    def run(
        self,
        steps: int,
        until: Callable[[Simulation], bool] | None = None,
        until_every: int = 1000,
        recorders: Sequence[Recorder] = (),
    ) -> int:
        """Advance up to ``steps`` steps; return the number taken.

        Loop::

            end = step + steps
            while step < end:
                n = steps to the next trigger (recorder, until-check, energy check) or to end
                status, done = kernels.advance(..., n)    # stays in Numba for n steps
                step += done
                if status is REBUILD: rebuild the list (resume a half-done Verlet step)
                if status is NONFINITE or OVERLAP: raise Unstable(diagnosis)
                at an energy-check step: raise Unstable if energy grew without work done
                recorders with step % every == 0 record the state
                if until is checked at this step and until(self): stop

        Recorders fire after the step whose index is a multiple of their ``every``; ``until``
        is evaluated every ``until_every`` steps. With ``spatial_sort`` the public state is
        current when they are called and at the end (also when Unstable is raised), and what
        they change in it is taken over.
        """
        self._pull()
        s = self._work
        rp = self.run_params
        start = s.step
        end = s.step + int(steps)
        t0 = time.perf_counter()
        try:
            while s.step < end:
                n = end - s.step
                triggers = [rp.energy_check_every] + [r.every for r in recorders]
                if until is not None:
                    triggers.append(until_every)
                for every in triggers:
                    n = min(n, every - s.step % every)
                if self.overdamped:
                    status, done, theta, om, iters = kernels.advance_overdamped(
                        s.pos, s.vel, self._force, self._ovl, s.com, s.angle, s.com_vel,
                        s.omega, s.grain_start, s.grain_of, s.body_offset, self._nbr_start,
                        self._nbr_idx, self._pos_ref, s.planes, self.kp, self._kp_damping,
                        s.gravity_angle, self.gravity_rate, self.move_walls, n, self.mode,
                        rp.skin,
                    )
                    self.counters.cg_iterations += int(iters)
                    phase = 0
                elif self.sleep:
                    status, done, theta, om, asleep = kernels.advance_sleep(
                        s.pos, s.vel, self._force, self._tau, self._ovl, s.com, s.angle,
                        s.com_vel, s.omega, s.acc, s.alpha, s.grain_start, s.grain_of,
                        s.body_offset, s.mass, s.inertia, self._nbr_start, self._nbr_idx,
                        self._pos_ref, s.planes, self._hist, s.plane_xi, s.anchor_xi, s.asleep,
                        s.rest_time, s.sleep_load, self.kp, self._sp, s.gravity_angle,
                        self.gravity_rate, self.move_walls, n, rp.skin,
                        self.mode == kernels.SERIAL_HALF,
                    )
                    self.asleep = int(asleep)
                    phase = 0
                elif self.friction:
                    status, done, theta, om = kernels.advance_friction(
                        s.pos, s.vel, self._force, self._tau, self._ovl, s.com, s.angle,
                        s.com_vel, s.omega, s.acc, s.alpha, s.grain_start, s.grain_of,
                        s.body_offset, s.mass, s.inertia, self._nbr_start, self._nbr_idx,
                        self._pos_ref, s.planes, self._hist, s.plane_xi, s.anchor_xi, self.kp,
                        s.gravity_angle, self.gravity_rate, self.move_walls, n, rp.skin,
                        self.mode == kernels.SERIAL_HALF,
                    )
                    phase = 0
                else:
                    status, done, theta, om, phase = kernels.advance(
                        s.pos, s.vel, self._force, self._ovl, s.com, s.angle, s.com_vel,
                        s.omega, s.acc, s.alpha, s.grain_start, s.body_offset, s.mass,
                        s.inertia, self._nbr_start, self._nbr_idx, self._pos_ref, s.planes,
                        self.kp, s.gravity_angle, self.gravity_rate, self.move_walls, n,
                        rp.integrator_code, self.mode, rp.skin, self._phase,
                        True if self.mode == kernels.PARALLEL_FULL else None,
                    )
                s.step += done
                s.time += done * rp.dt
                s.gravity_angle = float(theta)
                self.max_overlap = max(self.max_overlap, float(om))
                self._phase = int(phase)
                if status == Status.REBUILD:
                    self._rebuild()
                    if self._phase == 1:
                        continue
                elif status == Status.NONFINITE:
                    raise Unstable(
                        "nonfinite", s.step,
                        f"non-finite positions after {s.step} steps at dt = {rp.dt:g} "
                        f"(computed limit {self.dt_limit:.4g}); reduce dt or stiffness",
                    )
                elif status == Status.OVERLAP:
                    raise Unstable(
                        "overlap", s.step,
                        f"overlap {om:.4g} beyond {rp.overlap_max_fraction:g} r_g = "
                        f"{self.kp.overlap_max:.4g} at dt = {rp.dt:g} (computed limit "
                        f"{self.dt_limit:.4g}); the step is too large or k_g too soft for the load",
                    )
                elif status == Status.NOCONVERGE:
                    raise Unstable(
                        "noconverge", s.step,
                        f"the overdamped velocity solve did not converge in "
                        f"{kernels.OD_MAX_ITER} iterations at dt = {rp.dt:g} (computed limit "
                        f"{self.dt_limit:.4g}); the contact network is singular or the step "
                        "too large",
                    )
                if s.step % rp.energy_check_every == 0:
                    self._check_energy()
                    self._check_physical()
                due = [r for r in recorders if s.step % r.every == 0]
                check = until is not None and s.step % until_every == 0
                if due or check:
                    self._push()
                    for r in due:
                        r.record(self)
                    stop = until is not None and check and until(self)
                    self._pull()
                    if stop:
                        break
            self._check_physical()
        finally:
            self._push()
            done_steps = s.step - start
            self.counters.steps += done_steps
            self.counters.element_steps += done_steps * s.n_mobile
            self.counters.wall_time += time.perf_counter() - t0
        return s.step - start

    def _check_energy(self) -> None:
        """Energy growth without work done is a blow-up.

        With fixed walls and a fixed gravity direction the mechanical energy of this damped
        model can only fall. Allowed growth between checks: 10 % of the kinetic + elastic
        energy (discrete-time sampling of contacts), the work a rotating gravity can do
        (m g |x| |d theta| per grain) and 1e-12 per element; wall motion skips the check.
        Overdamped dynamics checks the potential (elastic + gravitational) energy alone, which its
        force balance can only lower, with 10 % of the elastic energy allowed.
        """
        if self.move_walls:
            self._energy_ref = None
            return
        e = self._energies()
        s = self._work
        # overdamped: the solved velocities carry no energy of their own; the potential energy
        # (elastic + gravitational) is what the force balance can only lower
        total = e.elastic + e.gravitational if self.overdamped else e.total
        soft = e.elastic if self.overdamped else e.kinetic + e.elastic
        if self._energy_ref is not None:
            ref, ref_soft, ref_theta = self._energy_ref
            dtheta = abs(s.gravity_angle - ref_theta)
            work = float(np.sum(s.mass * self.contact.gravity * np.hypot(s.com[:, 0], s.com[:, 1])))
            allowed = 0.1 * ref_soft + work * dtheta + 1e-12 * s.n_mobile
            if total - ref > allowed:
                raise Unstable(
                    "energy_growth", s.step,
                    f"{'potential' if self.overdamped else 'mechanical'} energy grew from "
                    f"{ref:.6g} to {total:.6g} (allowed "
                    f"{allowed:.3g}) without work done, at dt = {self.run_params.dt:g} "
                    f"(computed limit {self.dt_limit:.4g})",
                )
        if not np.isfinite(e.total):
            raise Unstable("nonfinite", s.step, "non-finite energy")
        self._energy_ref = (total, soft, s.gravity_angle)

    def _check_physical(self) -> None:
        """A run the numbers do not flag can still be meaningless: stop it as Unstable when an
        element is outside the box or moves further than TRAVEL_MAX r_g per step (issue 24: a
        large gravity passed every grain through the floor lining between two steps, with no
        overlap and no energy growth to see). Once per chunk, O(n_mobile)."""
        s = self._work
        if s.n_mobile == 0:
            return
        check_contained(s, s.step, self._load_text())
        v2 = np.einsum("ij,ij->i", s.vel[: s.n_mobile], s.vel[: s.n_mobile])
        i = int(np.argmax(v2))
        travel = float(np.sqrt(v2[i])) * self.run_params.dt
        if travel > TRAVEL_MAX * self.contact.radius:
            raise Unstable(
                "too_fast", s.step,
                f"an element moves {travel:.4g} per step, more than {TRAVEL_MAX:g} r_g per step "
                f"(r_g = {self.contact.radius:g}) at dt = {self.run_params.dt:g}: contacts are "
                f"not resolved (speed {np.sqrt(v2[i]):.4g}; gravity g = {self.contact.gravity:g}, "
                f"free fall g/eta = {self._fall_speed():.4g}); reduce dt or gravity",
            )

    def _load_text(self) -> str:
        c = self.contact
        return f"gravity g = {c.gravity:g}, k_g = {c.k_g:g}, dt = {self.run_params.dt:g}"

    def _fall_speed(self) -> float:
        eta = self.contact.eta
        return self.contact.gravity / eta if eta > 0 else float("inf")

    # --------------------------------------------------------------- queries
    def kinetic_per_element(self) -> float:
        """Mean kinetic energy per mobile element [mass length^2/time^2]."""
        s = self.state
        v2 = np.sum(s.vel[: s.n_mobile] ** 2, axis=1)
        return float(0.5 * self.contact.mass * v2.mean()) if s.n_mobile else 0.0

    def count_faster(self, speed: float) -> int:
        """Number of mobile elements faster than ``speed`` [length/time]."""
        s = self.state
        v2 = np.sum(s.vel[: s.n_mobile] ** 2, axis=1)
        return int(np.count_nonzero(v2 > speed * speed))

    def max_speed(self) -> float:
        """Largest mobile element speed [length/time]."""
        s = self.state
        if s.n_mobile == 0:
            return 0.0
        return float(np.sqrt(np.max(np.sum(s.vel[: s.n_mobile] ** 2, axis=1))))
