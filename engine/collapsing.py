"""Collapse protocol: the right wall is moved out at once and the pile slumps (SPEC §3).

The packing is prepared in a box whose right wall stands at ``box.inner_width`` (1/6 of the
full width by default scene: 20 of 120) while the floor lining spans the full width. At t = 0
the right wall's elements are moved to x = box.width and the pile runs until it is at rest
(the preparation's rest criterion) or ``duration`` has passed. Recorded:
  - V_x(t) = sum of v_x over all mobile elements, every ``sample_every`` [length/time];
  - trajectory windows: element positions every ``window_every`` during ``window_length``
    after each time in ``windows`` (the paper's Fig. 3 lines);
  - pulses: V_x minus its running mean over ``detrend_window`` (the slow slump removed); its
    standard deviation is the pulse amplitude and its spectral peak the pulse frequency;
  - the final height profile (highest centre per column of width 2 r_g) and its slope angle:
    a least-squares line through the columns whose height lies between 20 % and 80 % of the
    profile's maximum (above the floor level), i.e. the sloped flank without the plateau and the
    one-layer tail.
"""

from __future__ import annotations

import math
import time as _time
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import NDArray

from .errors import ParameterError
from .params import ContactParams, RunParams, check_positive, param
from .params import field_meta as _meta
from .preparation import Packing, PrepareSettings, surface_profile
from .scene import RIGHT, floor_level
from .simulation import Simulation


@dataclass(frozen=True)
class CollapseSettings:
    """Collapse protocol parameters.

    Attributes:
        duration: longest run after the wall moves [time].
        sample_every: V_x sampling interval [time].
        windows: start times of the trajectory windows [time].
        window_length: length of each window [time].
        window_every: sampling interval inside a window [time].
        stop_at_rest: stop once the pile is at rest (rest criterion of ``rest``).
        detrend_window: running-mean window removed from V_x before measuring pulses [time].
        rest: rest criterion (rest_vmax, rest_ke, hold, check_every of a PrepareSettings).
        sleep: grains at rest sleep during the collapse (RunParams.sleep with the model's
            thresholds, kernels section 10; the model's integrator must then be Euler).
    """

    duration: float = param(3000.0, "time", "longest run after the wall moves")
    sample_every: float = param(1.0, "time", "V_x sampling interval")
    windows: tuple[float, ...] = param((50.0, 150.0, 400.0), "time",
                                       "start times of the trajectory windows")
    window_length: float = param(20.0, "time", "length of a trajectory window")
    window_every: float = param(1.0, "time", "sampling interval in a window")
    stop_at_rest: bool = param(True, "1", "stop once the pile is at rest")
    detrend_window: float = param(100.0, "time", "running-mean window removed from V_x")
    rest: PrepareSettings = field(default_factory=PrepareSettings)
    sleep: bool = param(False, "1", "grains at rest sleep")

    def __post_init__(self) -> None:
        check_positive(self, "duration", "sample_every", "window_length", "window_every",
                       "detrend_window")
        if any(not (0 <= w < self.duration) for w in self.windows):
            raise ParameterError("CollapseSettings", "windows", self.windows,
                                 "times in [0, duration)")



# the archive dimensions of the trajectory windows: window k, sample j (window_every apart)
WINDOW_DIMS = ("window", "window_sample")


@dataclass(frozen=True, eq=False)
class CollapseResult:
    """What the collapse protocol recorded (archived per case)."""

    time: NDArray[np.float64] = field(metadata=_meta("time", "time since the wall moved"))
    v_x: NDArray[np.float64] = field(
        metadata=_meta("length/time", "net x velocity of all mobile elements, sum of v_x")
    )
    profile_x: NDArray[np.float64] = field(metadata=_meta("length", "column centre"))
    profile_h: NDArray[np.float64] = field(
        metadata=_meta("length", "final height of the highest element centre per column")
    )
    slope_deg: float = field(metadata=_meta("degree", "final slope angle of the pile's flank"))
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
    vx_pulse: float = field(
        metadata=_meta("length/time", "pulse amplitude: std of V_x minus its running mean")
    )
    vx_peak_frequency: float = field(
        metadata=_meta("1/time", "frequency of the largest peak of the detrended V_x spectrum")
    )
    final_pos: NDArray[np.float64] = field(
        metadata=_meta("length", "element centres (n_mobile, 2) at the end")
    )
    at_rest: int = field(metadata=_meta("1", "1 if the pile came to rest before duration"))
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
    n_mobile = state.n_mobile
    right = np.flatnonzero(state.wall_id == RIGHT) + n_mobile
    state.pos[right, 0] = box.width
    state.wake_all()
    sim = Simulation(state, contact, replace(run, sleep=run.sleep or settings.sleep))
    dt = run.dt
    sample = max(1, round(settings.sample_every / dt))
    win_every = max(1, round(settings.window_every / dt))
    n_total = math.ceil(settings.duration / dt)
    win_starts = [round(w / dt) for w in settings.windows]
    win_len = max(1, round(settings.window_length / dt))
    windows: list[list[NDArray[np.float64]]] = [[] for _ in win_starts]
    win_vel: list[list[NDArray[np.float64]]] = [[] for _ in win_starts]
    win_angle: list[list[NDArray[np.float64]]] = [[] for _ in win_starts]
    rest = settings.rest
    rest_every = max(1, round(rest.check_every / dt))
    need_hold = max(1, math.ceil(rest.hold / rest.check_every))
    times = [0.0]
    vx = [float(state.vel[:n_mobile, 0].sum())]
    t0 = _time.perf_counter()
    held = 0
    done = 0
    at_rest = False
    while done < n_total:
        # next stop: a V_x sample, a window sample or a rest check
        n = min(sample - done % sample, rest_every - done % rest_every, n_total - done)
        for w0 in win_starts:
            if done < w0 + win_len:
                rel = done - w0
                n = min(n, w0 - done if rel < 0 else win_every - rel % win_every)
        n = max(1, n)
        done += sim.run(n)
        if done % sample == 0:
            times.append(done * dt)
            vx.append(float(state.vel[:n_mobile, 0].sum()))
        for k, w0 in enumerate(win_starts):
            rel = done - w0
            if 0 <= rel <= win_len and rel % win_every == 0:
                windows[k].append(state.pos[:n_mobile].copy())
                win_vel[k].append(state.vel[:n_mobile].copy())
                win_angle[k].append(state.angle.copy())
        if done % rest_every == 0:
            ok = sim.max_speed() < rest.rest_vmax and sim.kinetic_per_element() < rest.rest_ke
            held = held + 1 if ok else 0
            if settings.stop_at_rest and held >= need_hold:
                at_rest = True
                break
    px, ph = surface_profile(state, contact.radius, 0.0, box.width)
    t_arr = np.array(times)
    v_arr = np.array(vx)
    fluct = detrended(v_arr, round(settings.detrend_window / settings.sample_every))
    return CollapseResult(
        time=t_arr,
        v_x=v_arr,
        profile_x=px,
        profile_h=ph,
        slope_deg=flank_slope(px, ph, floor_level(box, contact.radius)),
        windows=tuple(np.array(w) if w else np.zeros((0, n_mobile, 2)) for w in windows),
        window_velocities=tuple(np.array(w) if w else np.zeros((0, n_mobile, 2))
                                for w in win_vel),
        window_angles=tuple(np.array(w) if w else np.zeros((0, state.n_grain))
                            for w in win_angle),
        window_times=tuple(float(w) for w in settings.windows),
        vx_std=float(v_arr.std()),
        vx_max=float(v_arr.max()),
        vx_pulse=float(fluct.std()),
        vx_peak_frequency=spectral_peak(t_arr, fluct),
        final_pos=state.pos[:n_mobile].copy(),
        at_rest=int(at_rest),
        collapse_time=float(done * dt),
        collapse_steps=int(sim.counters.steps),
        collapse_element_steps=float(sim.counters.element_steps),
        collapse_wall_time=float(_time.perf_counter() - t0),
    )
