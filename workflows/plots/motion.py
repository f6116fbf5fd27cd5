"""What moved: the frames of a collapse or a tilt avalanche, and the step that fired.

Contract: plain arrays out of the engine's public API, no drawing (``animation`` draws them).
``collapse_clip`` and ``avalanche_clip`` turn one located case (``export.frames.locate``) into
a ``Clip``: element positions per frame, the pile they are measured from, the walls, stamps.
``failing_step`` recomputes the tilt's states on both sides of Θs (``engine.tilt_run``).

Frames of a collapse: the archive's trajectory windows (``windows``, every sample; the paper's
Fig. 3 lines), or with ``every`` a re-run of ``engine.collapse`` from the stored packing with one
window from the moment the wall moves (``frames`` samples ``every`` apart, not stopped at rest
or by the creep criterion, no quasi-static check).
Frames of an avalanche: the tilt is re-run from the stored packing to Θs; from the pile the
failing step started from (``TiltStates.before``) with gravity at Θfail, ``engine.Simulation``
runs the case's own dynamics (damped, the model's step) for ``(frames - 1) * every`` and a frame
is taken every ``every``. Both re-runs are deterministic (seeded packing, serial kernels).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

import engine
from engine.scene import RIGHT

from .. import protocols
from ..archive.dataset import open_archive
from ..archive.query import QueryError
from ..export.frames import Located, require_state

WHAT: tuple[str, ...] = protocols.ANIMATE_STATES  # the protocols' (``Protocol.animate``)


@dataclass(frozen=True)
class Clip:
    """The frames of one animation.

    Attributes:
        pos: (n_frame, n_mobile, 2) mobile element centres per frame [length].
        reference: (n_mobile, 2) the pile the displacements are measured from [length].
        walls: (n_wall, 2) wall element centres, fixed through the clip [length].
        grain_start: (n_grain + 1,) CSR offsets of the grains' elements.
        radius: element radius r_g [length].
        stamps: one text per frame: its time or angle.
        title: the case and what is shown.
        gravity_angle: direction of gravity, theta of SPEC §1 [rad].
        reference_text: what ``reference`` is, for the colour bar ("t = 0", "the last held
            pile").
    """

    pos: NDArray[np.float64]
    reference: NDArray[np.float64]
    walls: NDArray[np.float64]
    grain_start: NDArray[np.int64]
    radius: float
    stamps: tuple[str, ...]
    title: str
    gravity_angle: float
    reference_text: str

    @property
    def n_frames(self) -> int:
        return int(self.pos.shape[0])

    def displacement(self) -> NDArray[np.float64]:
        """(n_frame, n_mobile) distance of each element from ``reference`` [r_g]."""
        return np.linalg.norm(self.pos - self.reference[None], axis=2) / self.radius


def _every_steps(every: float, dt: float, name: str = "--every") -> int:
    if not (math.isfinite(every) and every > 0):
        raise QueryError(f"{name} {every!r}; allowed: a positive time [time]")
    return max(1, round(every / dt))


def _check_frames(frames: int) -> None:
    if frames < 2:
        raise QueryError(f"--frames {frames}; allowed: an integer >= 2")


def _evenly(n_have: int, frames: int | None, what: str) -> NDArray[np.int64]:
    """Indices of ``frames`` of ``n_have`` frames, evenly spread (all when None)."""
    if frames is None:
        return np.arange(n_have)
    _check_frames(frames)
    if frames > n_have:
        raise QueryError(f"--frames {frames}: {what} has {n_have} frames; allowed: 2 to "
                         f"{n_have}, or --every DT to re-run with frames DT apart")
    return np.unique(np.round(np.linspace(0, n_have - 1, frames)).astype(np.int64))


def collapse_walls(packing: engine.Packing) -> NDArray[np.float64]:
    """The walls as the collapse has them once it started: the right wall moved out to
    x = box.width (``engine.collapse``)."""
    s = packing.state
    walls = s.pos[s.n_mobile:].copy()
    walls[s.wall_id == RIGHT, 0] = packing.box.width
    return walls


def animate_state(located: Located, what: str | None) -> str:
    """What ``repose animate`` shows of the case: ``what`` (``--what``), by default the first
    clip its protocol makes (``Protocol.animate``).

    Raises:
        QueryError: the protocol makes none (no ``--what`` given).
    """
    if what is not None:
        return what
    p = located.case.spec.protocol
    if not p.animate:
        made = "; ".join(f"{s}: " + ", ".join(protocols.with_state("animate", s))
                         for s in WHAT)
        raise QueryError(f"animate: the case's protocol '{p.name}' has nothing to animate; "
                         f"allowed: a case of a protocol with a clip ({made})")
    return p.animate[0]


def collapse_clip(located: Located, archive: str | None = None, frames: int | None = None,
                  every: float | None = None) -> Clip:
    """The frames of a collapse case (module docstring).

    Args:
        located: the case (``export.frames.locate``).
        archive: the archive; its ``windows`` are the frames when ``every`` is None (else, or
            when it has none, the collapse is re-run).
        frames: number of frames; with the archive's windows an even selection of their
            samples (all when None), with ``every`` the length of the re-run (default 60).
        every: interval between frames of a re-run [time].
    """
    require_state(located, "animate", "collapse", "animate --what collapse")
    spec = located.case.spec
    pk = located.packing
    s = pk.state
    nm = s.n_mobile
    r = float(spec.contact.radius)
    dt = float(spec.run.dt)
    label = located.case.label()
    reference = s.pos[:nm].copy()  # the pile the moment the wall moves (t = 0)
    settings = spec.settings_as(engine.CollapseSettings)
    pos: NDArray[np.float64]
    times: NDArray[np.float64]
    if every is None:
        found = _archived_windows(located, archive) if archive else None
        kind = "the archived trajectory windows"
        if found is None:  # an archive without windows: the case's collapse again
            found = _windows_rerun(located)
            kind = "the trajectory windows, recomputed"
        keep = _evenly(found[0].shape[0], frames, kind)
        pos, times = found[0][keep], found[1][keep]
    else:
        n = 60 if frames is None else frames
        _check_frames(n)
        step = _every_steps(every, dt) * dt
        length = (n - 1) * step
        rerun = replace(settings, windows=(0.0,), window_length=length, window_every=step,
                        duration=length + step, stop_at_rest=False, stop_at_creep=False,
                        quasi_static=False)
        res = engine.collapse(pk, spec.contact, spec.run, rerun)
        # the engine samples a window after each step it ends on, so t = 0 is the packing
        pos = np.concatenate([reference[None], res.windows[0]], axis=0)[:n]
        times = step * np.arange(pos.shape[0], dtype=np.float64)
        kind = f"re-run, frames every {step:g}"
    return Clip(pos=np.ascontiguousarray(pos, dtype=np.float64), reference=reference,
                walls=collapse_walls(pk), grain_start=s.grain_start.copy(), radius=r,
                stamps=tuple(f"t = {t:.4g}" for t in times),
                title=f"collapse (right wall moved out at t = 0), {label}: {kind}",
                gravity_angle=0.0,
                reference_text="t = 0")


def collapse_window(located: Located, start: float, length: float, every: float = 1.0) -> Clip:
    """One trajectory window of a collapse case, recomputed: ``engine.collapse`` from the stored
    packing to ``start + length`` (not stopped at rest, no quasi-static check), the frames every
    ``every`` from ``start``; the clip's reference is the pile at ``start`` (the paper's Fig. 3:
    the trajectories over a short time).

    Raises:
        QueryError: not a collapse case, or a bad time.
    """
    require_state(located, "animate", "collapse", "plot collapse")
    spec = located.case.spec
    for name, v, low in (("--at", start, 0.0), ("--span", length, 1e-12)):
        if not (math.isfinite(v) and v >= low):
            raise QueryError(f"{name} {v!r}; allowed: a time >= {low:g} [time]")
    dt = float(spec.run.dt)
    step = _every_steps(every, dt) * dt
    rerun = replace(spec.settings_as(engine.CollapseSettings), windows=(float(start),),
                    window_length=float(length), window_every=step,
                    duration=float(start + length + step), stop_at_rest=False,
                    stop_at_creep=False, quasi_static=False)
    res = engine.collapse(located.packing, spec.contact, spec.run, rerun)
    pos = res.windows[0]
    s = located.packing.state
    if round(start / dt) == 0:  # the engine samples after a step: t = 0 is the packing
        pos = np.concatenate([s.pos[None, : s.n_mobile], pos], axis=0)
    times = start + step * np.arange(pos.shape[0])
    return Clip(pos=np.ascontiguousarray(pos, dtype=np.float64), reference=pos[0].copy(),
                walls=collapse_walls(located.packing), grain_start=s.grain_start.copy(),
                radius=float(spec.contact.radius),
                stamps=tuple(f"t = {t:.4g}" for t in times),
                title=f"collapse, {located.case.label()}", gravity_angle=0.0,
                reference_text=f"t = {start:g}")


def _windows_rerun(located: Located) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The case's trajectory windows from ``engine.collapse`` with its own settings."""
    spec = located.case.spec
    dt = float(spec.run.dt)
    settings = spec.settings_as(engine.CollapseSettings)
    res = engine.collapse(located.packing, spec.contact, spec.run, settings)
    w_every = _every_steps(settings.window_every, dt) * dt
    pos = np.concatenate([w for w in res.windows if w.shape[0]], axis=0)
    # a window from t = 0 starts one interval in (see _archived_windows)
    times = np.concatenate([
        round(t0 / dt) * dt + w_every * (np.arange(w.shape[0]) + (round(t0 / dt) == 0))
        for t0, w in zip(res.window_times, res.windows, strict=True) if w.shape[0]])
    return pos, times


def _archived_windows(located: Located, archive: str) -> tuple[
        NDArray[np.float64], NDArray[np.float64]] | None:
    """The case's archived trajectory windows as (n_sample, n_mobile, 2) positions and their
    times, or None when the archive has none (NaN-padded samples dropped)."""
    full = open_archive(archive)
    if "windows" not in full.data_vars:
        return None
    # the grid point by index: case_id's dimensions are the study grid's, in its order
    case = full.isel(dict(zip(full["case_id"].dims, located.case.index, strict=True)))
    win = np.asarray(case["windows"].values, dtype=np.float64)  # window, sample, element, xy
    starts = np.asarray(case["window_times"].values, dtype=np.float64).reshape(-1)
    spec = located.case.spec
    dt = float(spec.run.dt)
    w_every = _every_steps(spec.settings_as(engine.CollapseSettings).window_every, dt) * dt
    win = win.reshape(starts.size, -1, win.shape[-2], 2)
    nm = located.packing.state.n_mobile
    pos, times = [], []
    for k in range(starts.size):
        t0 = round(starts[k] / dt) * dt
        # the engine samples after the steps it takes, so a window from t = 0 starts one
        # interval in (its t = 0 would be the packing itself)
        first = 1 if round(starts[k] / dt) == 0 else 0
        for j in range(win.shape[1]):
            p = win[k, j, :nm]
            if np.isfinite(p).all():
                pos.append(p)
                times.append(t0 + (j + first) * w_every)
    if not pos:
        return None
    return np.array(pos), np.array(times)


@dataclass(frozen=True)
class FailingStep:
    """The tilt's failing step, recomputed: the pile it started from and where it ended.

    Attributes:
        result: the tilt's result (theta_s, theta_fail, theta_stable [degree]).
        before: ``TiltStates.before`` (the last held pile).
        after: ``TiltStates.after`` (the pile when the detector fired).
        threshold: the detector's displacement threshold d* [r_g].
    """

    result: engine.TiltResult
    before: engine.State
    after: engine.State
    threshold: float


def failing_step(located: Located) -> FailingStep:
    """Re-run the located tilt case to Θs (``engine.tilt_run``).

    Raises:
        QueryError: the case is not a tilt, or it held up to max_angle (no avalanche).
    """
    require_state(located, "animate", "avalanche", "an avalanche",
                  "an avalanche is the failing step of a tilt")
    spec = located.case.spec
    settings = spec.settings_as(engine.TiltSettings)
    result, states = engine.tilt_run(located.packing, spec.contact, spec.run, settings)
    if not result.found:
        raise QueryError(f"{located.case.label()}: no avalanche below max_angle = "
                         f"{settings.max_angle:g}° (found = 0); allowed: a case that "
                         "failed (found = 1)")
    return FailingStep(result, states.before, states.after,
                       float(settings.detector.displacement))


def _at_theta_fail(located: Located, fail: FailingStep) -> engine.Simulation:
    """A Simulation of the pile the failing step started from, gravity at Θfail, the case's
    own contact law, step and dynamics."""
    spec = located.case.spec
    state = fail.before.copy()
    state.gravity_angle = math.radians(float(fail.result.theta_fail))
    return engine.Simulation(state, spec.contact, spec.run)


def avalanche_time(located: Located, fail: FailingStep, until_moved: float,
                   max_time: float) -> tuple[float, float, str]:
    """How long the damped dynamics at Θfail take to make the avalanche, checked every time
    unit: until some element moved ``until_moved`` r_g from where the failing step started
    ('moved'), or, once some element moved more than the detector's d*, the pile is at rest
    again (no element faster than the tilt's rest_vmax: 'stopped'), or ``max_time`` ('time').

    Returns:
        (the time [time], the largest displacement then [r_g], which of the three ended it).
    """
    if not (math.isfinite(until_moved) and until_moved > 0):
        raise QueryError(f"--until-moved {until_moved!r}; allowed: a positive distance [r_g]")
    if not (math.isfinite(max_time) and max_time > 0):
        raise QueryError(f"--max-time {max_time!r}; allowed: a positive time [time]")
    spec = located.case.spec
    dt = float(spec.run.dt)
    r = float(spec.contact.radius)
    rest_vmax = float(spec.settings_as(engine.TiltSettings).rest.rest_vmax)
    sim = _at_theta_fail(located, fail)
    s = sim.state
    nm = s.n_mobile
    start = s.pos[:nm].copy()
    chunk = max(1, round(1.0 / dt))
    n_max = max(1, round(max_time / dt))
    done, moved = 0, 0.0
    while done < n_max:
        done += sim.run(min(chunk, n_max - done))
        moved = float(np.linalg.norm(s.pos[:nm] - start, axis=1).max()) / r
        if moved >= until_moved:
            return done * dt, moved, "moved"
        if moved > fail.threshold and sim.max_speed() < rest_vmax:
            return done * dt, moved, "stopped"
    return done * dt, moved, "time"


def avalanche_clip(located: Located, frames: int = 60, every: float | None = None,
                   until_moved: float = 2.0, max_time: float = 5000.0) -> Clip:
    """The avalanche of a tilt case as damped dynamics at Θfail (module docstring).

    A pile just past its stability limit can take thousands of time units to slide (the
    instability grows from rest), so by default the clip spans the avalanche as
    ``avalanche_time`` finds it (some element moved ``until_moved`` r_g, or the pile stopped
    again, or ``max_time``) and ``every`` is that time over ``frames - 1``, rounded up to whole
    steps.

    Args:
        located: the case (``export.frames.locate``).
        frames: number of frames (the first is the pile the failing step started from).
        every: interval between frames [time]; None: from ``until_moved``.
        until_moved: largest displacement the clip runs to when ``every`` is None [r_g].
        max_time: longest clip when ``every`` is None [time].
    """
    _check_frames(frames)
    fail = failing_step(located)
    spec = located.case.spec
    dt = float(spec.run.dt)
    theta = float(fail.result.theta_fail)
    if every is None:
        span, moved, end = avalanche_time(located, fail, until_moved, max_time)
        n = max(1, math.ceil(round(span / dt) / (frames - 1)))
        how = {"moved": f"until some element moved {until_moved:g} r_g",
               "stopped": f"until it stopped, largest |Δr| {moved:.2g} r_g",
               "time": f"to t = {span:g}, largest |Δr| {moved:.2g} r_g"}[end]
    else:
        n = _every_steps(every, dt)
        how = f"frames every {n * dt:g}"
    sim = _at_theta_fail(located, fail)
    state = sim.state
    nm = state.n_mobile
    pos = [state.pos[:nm].copy()]
    for _ in range(frames - 1):
        sim.run(n)
        pos.append(state.pos[:nm].copy())  # the public state is current after run
    step = n * dt
    return Clip(pos=np.array(pos), reference=pos[0].copy(), walls=state.pos[nm:].copy(),
                grain_start=state.grain_start.copy(), radius=float(spec.contact.radius),
                stamps=tuple(f"θ = {theta:.4g}°, t = {k * step:.4g}" for k in range(frames)),
                title=f"{located.case.label()}\navalanche at Θfail = {theta:.4g}° ({how})",
                gravity_angle=state.gravity_angle,
                reference_text=f"the pile held at Θstable = {fail.result.theta_stable:.4g}°")
