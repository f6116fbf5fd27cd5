"""Collapse protocol: the right wall is moved out at once and the pile slumps (SPEC §3).

The packing is prepared in a box whose right wall stands at ``box.inner_width`` (1/6 of the
full width in the paper's scene, 20 of 120 at our scale: SPEC §1) while the floor lining spans
the full width. At t = 0 the right wall's elements are moved to x = box.width and the pile runs
to the end of its motion:
  - rest: the preparation's rest criterion (fastest element < rest_vmax and kinetic energy per
    element < rest_ke, held for ``hold``), checked every ``rest.check_every``;
  - or arrest by creep (``stop_at_creep``): from ``creep_after`` on, at every sample of the
    log-time record, the flank slope, the pile's height and the x of its centre of mass each
    changed by less than ``creep_slope``, ``creep_height`` and ``creep_shift`` since the
    sample at half that time (one doubling of time); a pile that creeps slower than that
    would take many decades of time to change its slope by a degree;
  - or ``duration`` (the run says which: ``end_reason``).
The final slope is the dynamic angle of repose Theta_r (``slope_deg``), measured on the
pile's flank: a least-squares line through the columns whose height lies between 20 % and
80 % of the profile's maximum (above the floor level), i.e. the sloped flank without the
plateau and the one-layer tail.

With ``quasi_static`` the slumped pile is then minimised (engine.minimize, FIRE): a static
equilibrium of the model near it exists if the minimisation converges, and its slope is
``qs_slope_deg``; a pile that keeps spreading under the minimiser (no static pile with a finite
slope, e.g. monomers on a smooth floor) does not converge, or converges flat.

Recorded, besides (engine.flow defines each measure):
  - V_x(t) = sum of v_x over all mobile elements, the kinetic energy per element and the moving
    fraction, every ``sample_every``; the pulses of V_x (maxima with prominence of at least
    ``pulse_prominence`` x n_mobile x g / eta, the V_x of that share of the pile at the terminal
    speed), their count, the spread of their intervals, the autocorrelation's first peak of
    V_x less its running mean over ``detrend_window``, and the share of the kinetic energy in
    the largest pulse;
  - where the motion is: every ``flow_every`` the displacement of each element since the last
    snapshot; the elements that moved faster than ``moving_speed`` on average (by more than
    0.1 = r_g/4 in 100 time units by default, the tilt's d*) are the moving region; they are
    counted per layer below the free surface of the earlier snapshot, and their displacements
    pooled into the alignment with the lattice directions of the packing (the bond orientation
    at t = 0) and the correlation of bonded neighbours' displacements. Why 100 time units: a
    wedge moving at 4-7e-3 [length/time] then slides by about a lattice step (0.8), over which
    a slip along a lattice row is along the row (over a fraction of a step it climbs over the
    row beneath at 30° to it, engine.flow.lattice_alignment);
  - tumbling: the rotational share of the kinetic energy (time-integrated) and the fraction of
    grains that turned by more than 30° from t = 0 to the end;
  - the slope, height and centre of mass against log t (``log_time``: from ``log_start``,
    ``log_per_doubling`` samples per doubling of time, and the end);
  - trajectory windows: element positions every ``window_every`` during ``window_length``
    after each time in ``windows`` (the paper's Fig. 3 lines);
  - the final height profile (highest centre per column of width 2 r_g).
"""

from __future__ import annotations

import math
import time as _time
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from . import flow
from .compile import KernelUse, minimize_use, run_use
from .errors import ParameterError
from .minimization import MinimizeSettings, minimize
from .params import ContactParams, RunParams, check_positive, param
from .params import field_meta as _meta
from .preparation import Packing, PrepareSettings, surface_profile
from .scene import RIGHT, floor_level
from .simulation import Simulation
from .state import State
from .surface import delaunay_neighbors


@dataclass(frozen=True)
class CollapseSettings:
    """Collapse protocol parameters (module docstring).

    Attributes:
        duration: longest run after the wall moves [time].
        sample_every: interval of the V_x, kinetic-energy and moving-fraction samples [time].
        windows: start times of the trajectory windows [time].
        window_length: length of each window [time].
        window_every: sampling interval inside a window [time].
        stop_at_rest: stop once the pile is at rest (rest criterion of ``rest``).
        stop_at_creep: stop once the creep criterion holds (``creep_*``).
        creep_after: earliest time the creep criterion may stop the run [time].
        creep_slope: the flank slope changed less than this over the last doubling [degree].
        creep_height: the pile's height changed less than this over the last doubling
            [length].
        creep_shift: the x of the centre of mass moved less than this over the last
            doubling [length].
        log_start: first sample of the log-time record [time].
        log_per_doubling: samples of the log-time record per doubling of time [1].
        detrend_window: running-mean window removed from V_x before its autocorrelation and
            spectrum [time].
        pulse_prominence: least prominence of a V_x pulse, as a fraction of n_mobile g / eta
            (the V_x of the whole pile at the terminal speed) [1].
        moving_speed: an element is moving when faster than this (its mean speed between two
            flow snapshots, or its speed at a sample) [length/time].
        flow_every: interval of the flow snapshots (depth, alignment) [time].
        turn_threshold: a grain tumbled if it turned by more than this [degree].
        quasi_static: minimise the slumped pile at the end (the static equilibrium near it).
        minimize: the minimiser of the quasi-static check.
        rest: rest criterion (rest_vmax, rest_ke, hold, check_every of a PrepareSettings).
        sleep: grains at rest sleep during the collapse (RunParams.sleep with the model's
            thresholds, kernels section 10; the model's integrator must then be Euler).
    """

    duration: float = param(20000.0, "time", "longest run after the wall moves")
    sample_every: float = param(1.0, "time", "V_x sampling interval")
    windows: tuple[float, ...] = param((50.0, 150.0, 400.0), "time",
                                       "start times of the trajectory windows")
    window_length: float = param(20.0, "time", "length of a trajectory window")
    window_every: float = param(1.0, "time", "sampling interval in a window")
    stop_at_rest: bool = param(True, "1", "stop once the pile is at rest")
    stop_at_creep: bool = param(True, "1", "stop once the creep criterion holds")
    creep_after: float = param(1000.0, "time", "earliest stop by the creep criterion")
    creep_slope: float = param(0.5, "degree", "creep criterion: slope change per doubling")
    creep_height: float = param(0.4, "length", "creep criterion: height change per doubling")
    creep_shift: float = param(0.04, "length",
                               "creep criterion: centre-of-mass shift per doubling")
    log_start: float = param(10.0, "time", "first sample of the log-time record")
    log_per_doubling: int = param(4, "1", "log-time samples per doubling of time")
    detrend_window: float = param(100.0, "time", "running-mean window removed from V_x")
    pulse_prominence: float = param(0.005, "1",
                                    "least V_x pulse prominence, in n_mobile g / eta")
    moving_speed: float = param(1e-3, "length/time", "speed above which an element moves")
    flow_every: float = param(100.0, "time", "interval of the flow snapshots")
    turn_threshold: float = param(30.0, "degree", "turn of a tumbling grain")
    quasi_static: bool = param(True, "1", "minimise the slumped pile at the end")
    minimize: MinimizeSettings = field(default_factory=MinimizeSettings)
    rest: PrepareSettings = field(default_factory=PrepareSettings)
    sleep: bool = param(False, "1", "grains at rest sleep")

    def __post_init__(self) -> None:
        check_positive(self, "duration", "sample_every", "window_length", "window_every",
                       "detrend_window", "creep_after", "creep_slope", "creep_height",
                       "creep_shift", "log_start", "pulse_prominence", "moving_speed",
                       "flow_every", "turn_threshold")
        if any(not (0 <= w < self.duration) for w in self.windows):
            raise ParameterError("CollapseSettings", "windows", self.windows,
                                 "times in [0, duration)")
        if isinstance(self.log_per_doubling, bool) or int(self.log_per_doubling) != (
                self.log_per_doubling) or not 1 <= self.log_per_doubling <= 64:
            raise ParameterError("CollapseSettings", "log_per_doubling", self.log_per_doubling,
                                 "an integer in [1, 64]")



# the archive dimensions of the trajectory windows: window k, sample j (window_every apart)
WINDOW_DIMS = ("window", "window_sample")
END_REASONS = ("rest", "creep", "duration")


@dataclass(frozen=True, eq=False)
class CollapseResult:
    """What the collapse protocol recorded (archived per case; module docstring)."""

    time: NDArray[np.float64] = field(metadata=_meta("time", "time since the wall moved",
                                                     ("time",)))
    v_x: NDArray[np.float64] = field(
        metadata=_meta("length/time", "net x velocity of all mobile elements, sum of v_x",
                       ("time",))
    )
    ke: NDArray[np.float64] = field(metadata=_meta(
        "mass length^2/time^2", "kinetic energy of the grains per element", ("time",)))
    moving_fraction: NDArray[np.float64] = field(
        metadata=_meta("1", "fraction of elements faster than moving_speed", ("time",)))
    profile_x: NDArray[np.float64] = field(metadata=_meta("length", "column centre", ("profile",)))
    profile_h: NDArray[np.float64] = field(
        metadata=_meta("length", "final height of the highest element centre per column",
                       ("profile",))
    )
    slope_deg: float = field(metadata=_meta(
        "degree", "final slope of the pile's flank: the dynamic angle of repose Theta_r"))
    height: float = field(metadata=_meta("length", "final height of the pile above the floor"))
    end_reason: str = field(metadata=_meta("", "how the run ended: rest, creep or duration"))
    log_time: NDArray[np.float64] = field(metadata=_meta(
        "time", "times of the log-time record", ("log_sample",)))
    log_slope: NDArray[np.float64] = field(metadata=_meta(
        "degree", "flank slope against log time", ("log_sample",)))
    log_height: NDArray[np.float64] = field(metadata=_meta(
        "length", "pile height above the floor against log time", ("log_sample",)))
    log_com_x: NDArray[np.float64] = field(metadata=_meta(
        "length", "x of the centre of mass against log time", ("log_sample",)))
    creep_rate: float = field(metadata=_meta(
        "degree", "change of the slope over the last doubling of time, per doubling"))
    height_rate: float = field(metadata=_meta(
        "length", "change of the height over the last doubling of time, per doubling"))
    windows: tuple[NDArray[np.float64], ...] = field(metadata=_meta(
        "length", "element positions (n_sample, n_mobile, 2) in each trajectory window",
        (*WINDOW_DIMS, "element", "xy")))
    window_velocities: tuple[NDArray[np.float64], ...] = field(metadata=_meta(
        "length/time", "element velocities (n_sample, n_mobile, 2) in each trajectory window",
        (*WINDOW_DIMS, "element", "xy")))
    window_angles: tuple[NDArray[np.float64], ...] = field(metadata=_meta(
        "rad", "grain orientations (n_sample, n_grain) in each trajectory window",
        (*WINDOW_DIMS, "grain")))
    window_times: tuple[float, ...] = field(
        metadata=_meta("time", "start of each trajectory window", ("window",)))
    vx_std: float = field(metadata=_meta("length/time", "standard deviation of V_x(t)"))
    vx_max: float = field(metadata=_meta("length/time", "largest V_x(t)"))
    vx_peak: float = field(metadata=_meta(
        "length/time", "largest V_x(t) per element (mean x velocity at the peak)"))
    vx_pulse: float = field(
        metadata=_meta("length/time", "std of V_x minus its running mean")
    )
    vx_peak_frequency: float = field(
        metadata=_meta("1/time", "frequency of the largest peak of the detrended V_x spectrum")
    )
    pulse_count: int = field(metadata=_meta("1", "number of V_x pulses"))
    pulse_amplitude: float = field(metadata=_meta(
        "length/time", "mean prominence of the V_x pulses per element"))
    pulse_interval: float = field(metadata=_meta(
        "time", "mean interval between consecutive pulses"))
    pulse_interval_cv: float = field(metadata=_meta(
        "1", "spread of the pulse intervals: std / mean (0 periodic, ~1 random)"))
    pulse_ke_share: float = field(metadata=_meta(
        "1", "share of the time-integrated kinetic energy in the largest pulse"))
    vx_autocorr_peak: float = field(metadata=_meta(
        "1", "first peak of the autocorrelation of the detrended V_x"))
    vx_autocorr_lag: float = field(metadata=_meta(
        "time", "lag of the first autocorrelation peak of the detrended V_x"))
    motion_time: float = field(metadata=_meta(
        "time", "time by which 95 % of the time-integrated kinetic energy was reached"))
    moving_fraction_mean: float = field(metadata=_meta(
        "1", "mean moving fraction until motion_time"))
    moving_fraction_max: float = field(metadata=_meta("1", "largest moving fraction"))
    flow_speed: float = field(metadata=_meta(
        "length/time", "mean speed of the moving elements between flow snapshots"))
    depth_share: NDArray[np.float64] = field(metadata=_meta(
        "1", "share of the moving elements per layer below the free surface (all snapshots)",
        ("depth",)))
    motion_thickness: float = field(metadata=_meta(
        "1", "layers below the surface holding 95 % of the moving elements"))
    surface_share: float = field(metadata=_meta(
        "1", "share of the moving elements in the top two layers"))
    rotational_share: float = field(metadata=_meta(
        "1", "rotational share of the time-integrated kinetic energy"))
    turned_fraction: float = field(metadata=_meta(
        "1", "fraction of the rotating grains that turned by more than turn_threshold"))
    shear_alignment: float = field(metadata=_meta(
        "1", "alignment of the moving elements' displacements with the lattice directions"))
    displacement_correlation: float = field(metadata=_meta(
        "1", "correlation of bonded moving neighbours' displacements"))
    lattice_angle: float = field(metadata=_meta(
        "degree", "lattice orientation of the packing at t = 0 (bond orientation)"))
    lattice_order: float = field(metadata=_meta(
        "1", "bond-orientational order |Psi6| of the packing at t = 0"))
    final_pos: NDArray[np.float64] = field(metadata=_meta(
        "length", "element centres (n_mobile, 2) at the end", ("element", "xy"),
        archived=False))
    at_rest: int = field(metadata=_meta("1", "1 if the pile came to rest before duration"))
    arrested: int = field(metadata=_meta("1", "1 if the pile came to rest or met the creep "
                                              "criterion"))
    qs_converged: int = field(metadata=_meta(
        "1", "quasi-static check: 1 if the minimisation of the slumped pile converged"))
    qs_status: str = field(metadata=_meta("", "quasi-static check: how the minimisation ended"))
    qs_slope_deg: float = field(metadata=_meta(
        "degree", "quasi-static check: flank slope of the minimised pile"))
    qs_height: float = field(metadata=_meta(
        "length", "quasi-static check: height of the minimised pile"))
    qs_shift: float = field(metadata=_meta(
        "length", "quasi-static check: shift of the centre of mass x in the minimisation"))
    qs_moved_fraction: float = field(metadata=_meta(
        "1", "quasi-static check: fraction of elements moved by more than r_g"))
    qs_iterations: int = field(metadata=_meta("1", "quasi-static check: FIRE iterations"))
    qs_residual: float = field(metadata=_meta(
        "1", "quasi-static check: final max grain force / weight"))
    collapse_time: float = field(metadata=_meta("time", "simulated time after the wall moved"))
    collapse_steps: int = field(metadata=_meta("1", "steps of the collapse"))
    collapse_element_steps: float = field(metadata=_meta("1", "element-steps of the collapse"))
    collapse_wall_time: float = field(metadata=_meta("s", "wall-clock time of the collapse"))


def flank_slope(x: NDArray[np.float64], h: NDArray[np.float64], base: float) -> float:
    """Slope angle [degree] of the flank: columns between 20 % and 80 % of the peak height.

    Args:
        x, h: (n_bin,) column centres and heights [length] (nan for empty columns).
        base: height of the floor level [length]; heights are measured from it.
    """
    ok = np.isfinite(h)
    if ok.sum() < 2:
        return math.nan
    hh = h[ok] - base
    xx = x[ok]
    top = float(hh.max())
    sel = (hh >= 0.2 * top) & (hh <= 0.8 * top)
    if sel.sum() < 2:
        return math.nan
    slope = np.polyfit(xx[sel], hh[sel], 1)[0]
    return float(math.degrees(math.atan(abs(slope))))


def detrended(v: NDArray[np.float64], n_window: int) -> NDArray[np.float64]:
    """v minus its centred running mean over n_window samples (edges: shorter windows)."""
    n_window = max(1, min(int(n_window), v.shape[0]))
    kernel = np.ones(n_window)
    mean = np.convolve(v, kernel, mode="same") / np.convolve(np.ones_like(v), kernel, mode="same")
    return v - mean


def spectral_peak(t: NDArray[np.float64], v: NDArray[np.float64]) -> float:
    """Frequency of the largest non-zero peak of ``|FFT(v - mean v)|`` [1/time]."""
    if t.shape[0] < 4:
        return math.nan
    dt = float(t[1] - t[0])
    spec = np.abs(np.fft.rfft(v - v.mean()))
    freq = np.fft.rfftfreq(v.shape[0], dt)
    k = int(np.argmax(spec[1:])) + 1
    return float(freq[k])


def pile_shape(state: State, box_width: float, radius: float, base: float
               ) -> tuple[float, float, float]:
    """(flank slope [degree], height above ``base`` [length], x of the centre of mass of the
    elements [length]) of a pile."""
    px, ph = surface_profile(state, radius, 0.0, box_width)
    height = float(np.nanmax(ph) - base) if np.isfinite(ph).any() else math.nan
    com_x = float(state.pos[: state.n_mobile, 0].mean())
    return flank_slope(px, ph, base), height, com_x


def log_steps(start: float, per_doubling: int, end: float, dt: float) -> list[int]:
    """Step numbers of the log-time record: start 2^(k / per_doubling) up to ``end`` [time]."""
    n = math.floor(per_doubling * math.log2(max(end, start) / start) + 1e-9)
    steps = {max(1, round(start * 2.0 ** (k / per_doubling) / dt)) for k in range(n + 1)}
    return sorted(steps)


class _FlowLog:
    """The flow snapshots of one collapse: per-layer displacement sums and pooled alignment
    and neighbour-correlation sums (engine.flow)."""

    def __init__(self, state: State, radius: float, moving_speed: float) -> None:
        self.radius = radius
        self.moving_speed = moving_speed
        self.prev = state.pos.copy()
        self.prev_time = state.time
        graph = delaunay_neighbors(self.prev, radius)
        self.phi0, self.order = flow.bond_orientation(self.prev, graph, state.n_mobile)
        self.layers = np.zeros(flow.N_LAYERS)
        self.align = np.zeros(2)
        self.corr = np.zeros(2)
        self.path = 0.0  # summed |displacement| of moving elements [length]
        self.moving_time = 0.0  # summed (moving elements x interval) [time]

    def snapshot(self, state: State) -> None:
        n = state.n_mobile
        interval = state.time - self.prev_time
        if interval <= 0.0:
            return
        u = state.pos[:n] - self.prev[:n]
        mag = np.hypot(u[:, 0], u[:, 1])
        moving = mag > self.moving_speed * interval
        if moving.any():
            graph = delaunay_neighbors(self.prev, self.radius)
            depth = flow.surface_depth(self.prev, graph, n, self.radius, state.planes)
            self.layers += flow.depth_sums(depth[moving])
            self.align += flow.alignment_sums(u[moving], self.phi0)
            self.corr += flow.displacement_correlation(u, graph, moving)
            self.path += float(mag[moving].sum())
            self.moving_time += float(np.count_nonzero(moving)) * interval
        self.prev = state.pos.copy()
        self.prev_time = state.time


def _ratio(a: float, b: float) -> float:
    return a / b if b > 0 else math.nan


def _quasi_static(sim: Simulation, settings: CollapseSettings, box_width: float,
                  base: float) -> dict[str, Any]:
    """Minimise the slumped pile (module docstring); the qs_* fields."""
    if not settings.quasi_static:
        return {"qs_converged": 0, "qs_status": "", "qs_slope_deg": math.nan,
                "qs_height": math.nan, "qs_shift": math.nan, "qs_moved_fraction": math.nan,
                "qs_iterations": 0, "qs_residual": math.nan}
    s = sim.state
    n = s.n_mobile
    start = s.pos[:n].copy()
    res = minimize(sim, settings.minimize)
    slope, height, com_x = pile_shape(s, box_width, sim.contact.radius, base)
    moved = np.hypot(*(s.pos[:n] - start).T) > sim.contact.radius
    return {"qs_converged": int(res.converged), "qs_status": res.status,
            "qs_slope_deg": slope, "qs_height": height,
            "qs_shift": com_x - float(start[:, 0].mean()),
            "qs_moved_fraction": float(moved.mean()) if n else math.nan,
            "qs_iterations": int(res.iterations), "qs_residual": float(res.residual)}


def collapse_use(contact: ContactParams, run: RunParams, settings: CollapseSettings,
                 n_mobile: int | None = None) -> KernelUse:
    """The kernels a collapse of a pile of ``n_mobile`` elements reaches (``warm_up``): the
    model's dynamics (sleeping if asked) and the quasi-static minimisation."""
    use = run_use(contact, replace(run, sleep=run.sleep or settings.sleep), n_mobile)
    if settings.quasi_static:
        use = use | minimize_use(contact, run, settings.minimize, n_mobile)
    return use


def collapse(
    packing: Packing,
    contact: ContactParams | None = None,
    run: RunParams | None = None,
    settings: CollapseSettings | None = None,
) -> CollapseResult:
    """Move the right wall out to box.width and record the slump (packing not changed)."""
    contact = contact or ContactParams()
    run = run or RunParams()
    settings = settings or CollapseSettings()
    state = packing.state.copy()
    box = packing.box
    radius = contact.radius
    n_mobile = state.n_mobile
    right = np.flatnonzero(state.wall_id == RIGHT) + n_mobile
    state.pos[right, 0] = box.width
    base = floor_level(box, radius)
    state.wake_all()
    sim = Simulation(state, contact, replace(run, sleep=run.sleep or settings.sleep))
    dt = run.dt
    sample = max(1, round(settings.sample_every / dt))
    win_every = max(1, round(settings.window_every / dt))
    flow_every = max(1, round(settings.flow_every / dt))
    n_total = math.ceil(settings.duration / dt)
    win_starts = [round(w / dt) for w in settings.windows]
    win_len = max(1, round(settings.window_length / dt))
    windows: list[list[NDArray[np.float64]]] = [[] for _ in win_starts]
    win_vel: list[list[NDArray[np.float64]]] = [[] for _ in win_starts]
    win_angle: list[list[NDArray[np.float64]]] = [[] for _ in win_starts]
    rest = settings.rest
    rest_every = max(1, round(rest.check_every / dt))
    need_hold = max(1, math.ceil(rest.hold / rest.check_every))
    log_at = log_steps(settings.log_start, settings.log_per_doubling, settings.duration, dt)
    lag = settings.log_per_doubling  # samples back to half the time
    angle0 = state.angle.copy()
    sizes = state.grain_sizes()
    flows = _FlowLog(state, radius, settings.moving_speed)

    def sample_values() -> tuple[float, float, float, float]:
        """V_x, kinetic energy per element (all, rotational), moving fraction."""
        trans, rot = flow.kinetic_split(state.mass, state.inertia, state.com_vel, state.omega)
        per = 1.0 / max(1, n_mobile)
        return (float(state.vel[:n_mobile, 0].sum()), (trans + rot) * per, rot * per,
                flow.moving_fraction(state.vel[:n_mobile], settings.moving_speed))

    times = [0.0]
    vx, ke, ke_rot, moving = (list(v) for v in zip(sample_values(), strict=True))
    logs: list[tuple[float, float, float, float]] = []
    t0 = _time.perf_counter()
    held = 0
    done = 0
    reason = "duration"
    while done < n_total:
        # next stop: a sample, a window sample, a rest check, a flow snapshot or a log sample
        n = min(sample - done % sample, rest_every - done % rest_every,
                flow_every - done % flow_every, n_total - done)
        if len(logs) < len(log_at):
            n = min(n, log_at[len(logs)] - done)
        for w0 in win_starts:
            if done < w0 + win_len:
                rel = done - w0
                n = min(n, w0 - done if rel < 0 else win_every - rel % win_every)
        n = max(1, n)
        done += sim.run(n)
        if done % sample == 0:
            times.append(done * dt)
            for series, value in zip((vx, ke, ke_rot, moving), sample_values(), strict=True):
                series.append(value)
        for k, w0 in enumerate(win_starts):
            rel = done - w0
            if 0 <= rel <= win_len and rel % win_every == 0:
                windows[k].append(state.pos[:n_mobile].copy())
                win_vel[k].append(state.vel[:n_mobile].copy())
                win_angle[k].append(state.angle.copy())
        if done % flow_every == 0:
            flows.snapshot(state)
        if len(logs) < len(log_at) and done == log_at[len(logs)]:
            logs.append((done * dt, *pile_shape(state, box.width, radius, base)))
            if (settings.stop_at_creep and done * dt >= settings.creep_after
                    and len(logs) > lag and _crept(logs[-1], logs[-1 - lag], settings)):
                reason = "creep"
                break
        if done % rest_every == 0:
            ok = sim.max_speed() < rest.rest_vmax and sim.kinetic_per_element() < rest.rest_ke
            held = held + 1 if ok else 0
            if settings.stop_at_rest and held >= need_hold:
                reason = "rest"
                break
    flows.snapshot(state)
    px, ph = surface_profile(state, radius, 0.0, box.width)
    slope, height, com_x = pile_shape(state, box.width, radius, base)
    if not logs or logs[-1][0] < done * dt:
        logs.append((done * dt, slope, height, com_x))
    log_arr = np.array(logs, dtype=np.float64).reshape(-1, 4)
    half = _at_half(log_arr)
    t_arr = np.array(times)
    v_arr = np.array(vx)
    ke_arr = np.array(ke)
    mv_arr = np.array(moving)
    fluct = detrended(v_arr, round(settings.detrend_window / settings.sample_every))
    pulses = flow.find_pulses(
        v_arr, settings.pulse_prominence * n_mobile * contact.gravity / max(contact.eta, 1e-12))
    acf, acf_lag = flow.autocorrelation_peak(fluct)
    cum = np.cumsum(ke_arr)
    active = (int(np.searchsorted(cum / cum[-1], 0.95)) + 1 if cum[-1] > 0
              else t_arr.shape[0])
    ke_total = float(ke_arr.sum())
    final_pos = state.pos[:n_mobile].copy()
    turned = flow.turned_fraction(angle0, state.angle, sizes, settings.turn_threshold)
    qs = _quasi_static(sim, settings, box.width, base)  # changes the state: last
    return CollapseResult(
        time=t_arr,
        v_x=v_arr,
        ke=ke_arr,
        moving_fraction=mv_arr,
        profile_x=px,
        profile_h=ph,
        slope_deg=slope,
        height=height,
        end_reason=reason,
        log_time=log_arr[:, 0].copy(),
        log_slope=log_arr[:, 1].copy(),
        log_height=log_arr[:, 2].copy(),
        log_com_x=log_arr[:, 3].copy(),
        creep_rate=float(log_arr[-1, 1] - half[1]) if half is not None else math.nan,
        height_rate=float(log_arr[-1, 2] - half[2]) if half is not None else math.nan,
        windows=tuple(np.array(w) if w else np.zeros((0, n_mobile, 2)) for w in windows),
        window_velocities=tuple(np.array(w) if w else np.zeros((0, n_mobile, 2))
                                for w in win_vel),
        window_angles=tuple(np.array(w) if w else np.zeros((0, state.n_grain))
                            for w in win_angle),
        window_times=tuple(float(w) for w in settings.windows),
        vx_std=float(v_arr.std()),
        vx_max=float(v_arr.max()),
        vx_peak=float(v_arr.max()) / max(1, n_mobile),
        vx_pulse=float(fluct.std()),
        vx_peak_frequency=spectral_peak(t_arr, fluct),
        pulse_count=pulses.count,
        pulse_amplitude=(float(pulses.prominence.mean()) / max(1, n_mobile) if pulses.count
                         else math.nan),
        pulse_interval=(float(np.diff(t_arr[pulses.peaks]).mean()) if pulses.count > 1
                        else math.nan),
        pulse_interval_cv=flow.interval_spread(t_arr, pulses.peaks),
        pulse_ke_share=flow.largest_share(ke_arr, pulses),
        vx_autocorr_peak=acf,
        vx_autocorr_lag=acf_lag * settings.sample_every if acf_lag else math.nan,
        motion_time=float(t_arr[min(active, t_arr.shape[0]) - 1]),
        moving_fraction_mean=float(mv_arr[:active].mean()),
        moving_fraction_max=float(mv_arr.max()),
        flow_speed=_ratio(flows.path, flows.moving_time),
        depth_share=flow.depth_shares(flows.layers),
        motion_thickness=flow.motion_thickness(flows.layers),
        surface_share=flow.surface_share(flows.layers),
        rotational_share=_ratio(float(np.sum(ke_rot)), ke_total),
        turned_fraction=turned,
        shear_alignment=_ratio(*flows.align),
        displacement_correlation=_ratio(*flows.corr),
        lattice_angle=math.degrees(flows.phi0),
        lattice_order=flows.order,
        final_pos=final_pos,
        at_rest=int(reason == "rest"),
        arrested=int(reason in ("rest", "creep")),
        **qs,
        collapse_time=float(done * dt),
        collapse_steps=int(sim.counters.steps),
        collapse_element_steps=float(sim.counters.element_steps),
        collapse_wall_time=float(_time.perf_counter() - t0),
    )


def _crept(now: tuple[float, ...], before: tuple[float, ...], s: CollapseSettings) -> bool:
    """The creep criterion between two log samples (t, slope, height, com_x) a doubling
    apart; a nan slope (no flank) counts as unchanged only if it was nan before too."""
    d_slope = abs(now[1] - before[1])
    slope_ok = d_slope <= s.creep_slope if math.isfinite(d_slope) else (
        math.isnan(now[1]) and math.isnan(before[1]))
    return bool(slope_ok and abs(now[2] - before[2]) <= s.creep_height
                and abs(now[3] - before[3]) <= s.creep_shift)


def _at_half(log: NDArray[np.float64]) -> NDArray[np.float64] | None:
    """The log sample nearest half the last one's time (None before a doubling)."""
    t_end = float(log[-1, 0])
    if log.shape[0] < 2 or log[0, 0] > 0.5 * t_end:
        return None
    k = int(np.argmin(np.abs(log[:, 0] - 0.5 * t_end)))
    row: NDArray[np.float64] = log[k]
    return row
