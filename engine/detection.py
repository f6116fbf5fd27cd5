"""Avalanche detectors of the tilt protocol: what counts as "the first avalanche" (SPEC §3).

The paper (Table I caption): "The angle of stability Θs was obtained by tipping the container and
identifying the first motion of the flat granular surface." Two detectors, both evaluated on
every check of one tilt, compare the pile with a reference configuration (the start of the
quasi-static increment or step; in a ramp the configuration ``window`` earlier):

  - 'surface' (the default): the free-surface grains of the pile at the start of the tilt
    (``engine.surface.free_surface``: elements on voids open to the outside, the hull), without
    the grains whose centre lies closer than ``wall_margin`` grain lengths (largest element
    distance + 2 r_g) to the inner face of a side wall's lining (the column against a wall
    rearranges on its own, and is not the flat surface). It fires when the surface grains
    whose centre of mass moved more than d*_s r_g cover at least L* r_g of the surface: the
    length of the union of their x-extents [x_min - r_g, x_max + r_g] (at the start of the
    tilt) along the floor. A length, not a fraction of N, so the same slip of the top row reads
    the same in a box of any size; when the whole eligible surface is shorter than L* it fires
    when all of it moved.
  - 'fraction' (the detector of earlier versions): f* of the mobile elements (at least
    ``min_elements``) each displaced more than d* r_g, anywhere in the pile.

``DetectorSettings.kind`` names the one that decides theta_s; with ``record_all`` the tilt goes
on after it until the other has fired too (or max_angle), so one run answers both definitions
(``TiltResult.theta_surface``, ``theta_fraction``). Why the surface length is measured at the
start: a slipping row moves downhill, and its extent then would count the length it slid into.
"""

from __future__ import annotations

import math
import typing
from collections import deque
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from .errors import ParameterError
from .params import check_choices, check_positive, check_range, param
from .scene import LEFT, RIGHT, Box
from .shapes import Shape
from .state import State
from .surface import delaunay_neighbors, free_surface

DetectorKind = Literal["surface", "fraction"]
DETECTOR_KINDS: tuple[str, ...] = typing.get_args(DetectorKind)


@dataclass(frozen=True)
class DetectorSettings:
    """Avalanche detector parameters (module docstring).

    Attributes:
        kind: the detector that decides theta_s: 'surface' or 'fraction'.
        surface_displacement: d*_s, centre-of-mass displacement of a surface grain, in units of
            r_g [1].
        surface_length: L*, surface length the moved surface grains must cover, in units of
            r_g [1].
        wall_margin: surface grains closer than this many grain lengths to a side wall are left
            out [1].
        record_all: go on tilting after theta_s until every detector has fired (False: the
            tilt stops at theta_s and the other detector's angle is nan).
        displacement: d*, 'fraction': displacement threshold in units of r_g [1].
        min_fraction: f*, 'fraction': fraction of mobile elements that must exceed it [1].
        min_elements: 'fraction': and at least this many elements [1].
        window: T_w, look-back time of the ramp reference [time].
        speed: speed threshold of the onset signal [length/time].
        check_every: detector interval [time].
        moving_at_cap: also fail a quasi-static step that still has the 'fraction' element
            count moving faster than rest_vmax when relax_max runs out.
    """

    kind: DetectorKind = param("surface", "1", "detector that decides Theta_s")
    surface_displacement: float = param(1.0, "1", "surface detector: grain displacement, in r_g")
    surface_length: float = param(10.0, "1", "surface detector: moved surface length, in r_g")
    wall_margin: float = param(1.0, "1", "surface detector: side-wall margin, in grain lengths")
    # off by default (issue 21): tilting on after Theta_s until the other detector fired cost
    # up to 2.3x the tilt's CPU on Table I's piles and changed the surface Theta_s of 3 of 12
    # (a coarse increment the 'fraction' detector alone fails is halved: another path);
    # benchmarks/minimizer.md
    record_all: bool = param(False, "1", "tilt on until every detector has fired")
    displacement: float = param(0.25, "1", "avalanche displacement threshold, in r_g")
    min_fraction: float = param(0.02, "1", "fraction of elements beyond the threshold")
    min_elements: int = param(3, "1", "least number of elements beyond the threshold")
    window: float = param(50.0, "time", "look-back time of the ramp reference")
    speed: float = param(1e-4, "length/time", "speed threshold of the onset signal")
    check_every: float = param(5.0, "time", "detector interval")
    moving_at_cap: bool = param(False, "1", "fail a step still moving at relax_max")

    def __post_init__(self) -> None:
        own = "DetectorSettings"
        check_choices(self)
        check_positive(self, "displacement", "min_fraction", "window", "speed", "check_every",
                       "surface_displacement", "surface_length")
        if self.min_fraction > 1:
            raise ParameterError(own, "min_fraction", self.min_fraction, "(0, 1]")
        check_range(own, "wall_margin", self.wall_margin, 0.0)
        if self.window < self.check_every:
            raise ParameterError(own, "window", self.window,
                                 f">= check_every = {self.check_every!r}")


def grain_length(shape: Shape, radius: float) -> float:
    """Length of a grain: its largest element distance + 2 r_g [length] (the wall margin's
    unit)."""
    d = shape.offsets[:, None, :] - shape.offsets[None, :, :]
    return math.sqrt(float(np.max(np.sum(d * d, axis=2)))) + 2.0 * radius


def check_watched(settings: DetectorSettings, box: Box, shape: Shape, radius: float) -> None:
    """Refuse a surface detector whose wall margins leave no place for a grain it watches.

    A watched grain's centre is at least ``wall_margin`` grain lengths from the inner face of
    both side linings (r_g inside their centre lines at x = 0 and x = right_x): possible only
    when 2 wall_margin L <= right_x - 2 r_g. Only when the surface detector is used (it decides
    theta_s, or ``record_all`` asks for its angle too).

    Raises:
        ParameterError: naming DetectorSettings.wall_margin.
    """
    if settings.kind != "surface" and not settings.record_all:
        return
    length = grain_length(shape, radius)
    limit = (box.right_x - 2.0 * radius) / (2.0 * length)
    if settings.wall_margin > limit:
        raise ParameterError(
            "DetectorSettings", "wall_margin", settings.wall_margin,
            f"<= {limit:.3g} here: the surface detector watches grains farther than wall_margin "
            f"grain lengths ({length:g}) from both side walls of a box {box.right_x:g} wide "
            f"(r_g = {radius:g})")


class AvalancheDetector:
    """The 'fraction' detector, with the ramp's look-back reference (module docstring).

    Args:
        settings: thresholds and window.
        radius: r_g [length].
        n_mobile: number of mobile elements.
    """

    def __init__(self, settings: DetectorSettings, radius: float, n_mobile: int) -> None:
        self.settings = settings
        self.limit = settings.displacement * radius
        self.need = max(int(settings.min_elements), math.ceil(settings.min_fraction * n_mobile))
        self.n_mobile = n_mobile
        depth = max(1, round(settings.window / settings.check_every))
        self._history: deque[NDArray[np.float64]] = deque(maxlen=depth + 1)
        self.moved: NDArray[np.bool_] = np.zeros(n_mobile, dtype=bool)
        self.distance: NDArray[np.float64] = np.zeros(n_mobile)
        self.start: NDArray[np.float64] | None = None

    def _distance(self, pos: NDArray[np.float64], reference: NDArray[np.float64]
                  ) -> NDArray[np.float64]:
        d = pos[: self.n_mobile] - reference
        return np.hypot(d[:, 0], d[:, 1])

    def cumulative(self, pos: NDArray[np.float64]) -> bool:
        """True when enough elements moved beyond the limit since the first reset."""
        if self.start is None:
            return False
        return int(np.count_nonzero(self._distance(pos, self.start) > self.limit)) >= self.need

    def reset(self, pos: NDArray[np.float64]) -> None:
        """Start over with ``pos`` as the only reference."""
        self._history.clear()
        self._history.append(pos[: self.n_mobile].copy())
        self.moved[:] = False
        self.distance[:] = 0.0
        if self.start is None:
            self.start = pos[: self.n_mobile].copy()

    def reference(self) -> NDArray[np.float64]:
        """The ramp's reference: the oldest configuration in the window."""
        return self._history[0]

    def push(self, pos: NDArray[np.float64]) -> None:
        """Store ``pos`` as the newest configuration of the window."""
        self._history.append(pos[: self.n_mobile].copy())

    def displaced(self, pos: NDArray[np.float64], reference: NDArray[np.float64]) -> bool:
        """Mark elements displaced beyond the limit from ``reference``; True if enough are."""
        self.distance = self._distance(pos, reference)
        self.moved = self.distance > self.limit
        return int(self.moved.sum()) >= self.need

    def update(self, pos: NDArray[np.float64]) -> bool:
        """Compare with the oldest configuration in the window, then store ``pos``."""
        if not self._history:
            self.reset(pos)
            return False
        fired = self.displaced(pos, self._history[0])
        self.push(pos)
        return fired

    def fractions(self) -> tuple[float, float]:
        """Fractions displaced beyond the limit and beyond a quarter of it, at the last check."""
        n = max(1, self.n_mobile)
        return (float(np.count_nonzero(self.distance > self.limit)) / n,
                float(np.count_nonzero(self.distance > 0.25 * self.limit)) / n)


def union_length(lo: NDArray[np.float64], hi: NDArray[np.float64]) -> float:
    """Length of the union of the intervals [lo_k, hi_k] [length]."""
    if lo.size == 0:
        return 0.0
    order = np.argsort(lo)
    lo, hi = lo[order], hi[order]
    # an interval starts a new stretch where it begins after every earlier one has ended
    reach = np.maximum.accumulate(hi)
    start = np.concatenate([[True], lo[1:] > reach[:-1]])
    begin = lo[start]
    end = np.maximum.reduceat(hi, np.flatnonzero(start))
    return float(np.sum(end - begin))


class SurfaceDetector:
    """The 'surface' detector (module docstring): surface grains of the pile at the start.

    Args:
        settings: d*_s, L*, wall margin.
        radius: r_g [length].
        state: the pile at the start of the tilt (its free surface and side walls).

    Attributes:
        grains: (n_surf,) eligible surface grains (free surface, away from the side walls).
        lo, hi: (n_surf,) their x-extent at the start, element edges [length].
        total: surface length of all of them [r_g].
        need: the length that must move: min(L*, total) [r_g].
        covered: moved surface length at the last check [r_g].
        moved: (n_surf,) bool, which of them moved beyond d*_s r_g at the last check.
    """

    def __init__(self, settings: DetectorSettings, radius: float, state: State) -> None:
        self.radius = radius
        self.limit = settings.surface_displacement * radius
        n = state.n_mobile
        start = state.grain_start
        pos = state.pos
        surface = free_surface(pos, delaunay_neighbors(pos, radius), n, radius,
                               planes=state.planes)
        on_surface = np.logical_or.reduceat(surface[:n], start[:-1]) if n else np.zeros(0, bool)
        x = pos[:n, 0]
        x_min = np.minimum.reduceat(x, start[:-1]) if n else np.zeros(0)
        x_max = np.maximum.reduceat(x, start[:-1]) if n else np.zeros(0)
        length = self._grain_lengths(state, radius)  # (see grain_length: the shape's)
        com_x = np.add.reduceat(x, start[:-1]) / np.maximum(np.diff(start), 1) if n else x
        keep = on_surface.copy()
        walls = state.pos[n:, 0]
        for wall, side in ((LEFT, 1.0), (RIGHT, -1.0)):
            at = walls[state.wall_id == wall]
            if at.size == 0:
                continue
            # distance of the grain's centre from the lining's inner face
            face = (at.max() + radius) if side > 0 else (at.min() - radius)
            keep &= side * (com_x - face) >= settings.wall_margin * length
        self.grains = np.flatnonzero(keep)
        self.lo = x_min[self.grains] - radius
        self.hi = x_max[self.grains] + radius
        self._start = start
        self._com0 = self._com(pos[:n])
        self.total = union_length(self.lo, self.hi) / radius
        self.need = min(float(settings.surface_length), self.total)
        self.covered = 0.0
        self.moved: NDArray[np.bool_] = np.zeros(self.grains.shape[0], dtype=bool)

    @staticmethod
    def _grain_lengths(state: State, radius: float) -> NDArray[np.float64]:
        """(n_grain,) length of each grain: largest element distance + 2 r_g [length]."""
        start = state.grain_start
        pos = state.pos
        out = np.empty(start.shape[0] - 1)
        for g in range(out.shape[0]):
            p = pos[start[g]:start[g + 1]]
            d = p[:, None, :] - p[None, :, :]
            out[g] = math.sqrt(float(np.max(np.sum(d * d, axis=2)))) + 2.0 * radius
        return out

    def _com(self, mobile: NDArray[np.float64]) -> NDArray[np.float64]:
        """(n_grain, 2) centres of mass (elements have equal mass) [length]."""
        start = self._start
        count = np.diff(start)[:, None]
        return np.add.reduceat(mobile, start[:-1], axis=0) / count

    def displaced(self, pos: NDArray[np.float64], reference: NDArray[np.float64]) -> bool:
        """Mark the surface grains displaced beyond d*_s r_g from ``reference`` (mobile
        element positions); True if they cover the length L*."""
        if self.grains.size == 0:
            self.covered = 0.0
            self.moved = np.zeros(0, dtype=bool)
            return False
        n = reference.shape[0]
        d = self._com(pos[:n])[self.grains] - self._com(reference)[self.grains]
        self.moved = np.hypot(d[:, 0], d[:, 1]) > self.limit
        self.covered = union_length(self.lo[self.moved], self.hi[self.moved]) / self.radius
        return bool(self.moved.any()) and self.covered >= self.need - 1e-9


class Detectors:
    """Both detectors of one tilt, and the angle at which each first fired.

    Args:
        settings: the detector parameters.
        radius: r_g [length].
        state: the pile at the start of the tilt.
    """

    def __init__(self, settings: DetectorSettings, radius: float, state: State) -> None:
        self.settings = settings
        self.fraction = AvalancheDetector(settings, radius, state.n_mobile)
        self.surface = SurfaceDetector(settings, radius, state)
        self.theta: dict[str, float] = {k: math.nan for k in DETECTOR_KINDS}
        self.reason: dict[str, str] = {k: "max_angle" for k in DETECTOR_KINDS}
        if self.surface.grains.size == 0:  # (a pile narrower than its wall margins) say why
            self.reason["surface"] = "no_surface_grains"

    @property
    def decisive(self) -> str:
        return self.settings.kind

    def pending(self) -> tuple[str, ...]:
        """Detectors still to fire (only the decisive one when not ``record_all``)."""
        kinds = DETECTOR_KINDS if self.settings.record_all else (self.decisive,)
        return tuple(k for k in kinds if math.isnan(self.theta[k]))

    def check(self, pos: NDArray[np.float64], reference: NDArray[np.float64]) -> tuple[str, ...]:
        """Compare ``pos`` with ``reference``; the pending detectors that fire."""
        out = []
        if self.fraction.displaced(pos, reference) and "fraction" in self.pending():
            out.append("fraction")
        if self.surface.displaced(pos, reference) and "surface" in self.pending():
            out.append("surface")
        return tuple(out)

    def record(self, kinds: typing.Iterable[str], theta: float, reason: str) -> None:
        for k in kinds:
            if math.isnan(self.theta[k]):
                self.theta[k] = theta
                self.reason[k] = reason

    def done(self) -> bool:
        return not self.pending()
