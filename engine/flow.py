"""Measures of how a pile flows or fails (paper Fig. 3 and 4): pure functions over plain arrays.

Contract: numpy and scipy only, with ``engine.surface``'s bond and free-surface rules; arrays
in, numbers out; nothing here runs a simulation. The collapse protocol (``engine.collapsing``)
calls them on the worker while the pile slumps, the tilt's failure outputs
(``engine.tilting.failure_style``) on the pile on both sides of Theta_s. Lengths [length], times
[time], angles [rad], in the paper's units (SPEC §1).

What the paper says, and the measure that reads it:
  - "large pulses" of V_x (Fig. 4): ``find_pulses`` (maxima of V_x(t) standing out by a stated
    prominence), their number, the spread of the intervals between them (``interval_spread``),
    the autocorrelation's first peak (``autocorrelation_peak``), the share of the kinetic
    energy in the largest one (``largest_share``);
  - "a relatively small portion of the bead pack is moving" / "a large portion": the moving
    fraction over time (``moving_fraction``);
  - "limited to the surface" / "throughout the bulk": the depth of each element below the free
    surface in layers (``surface_depth``) and the share of the motion per layer
    (``depth_shares``, ``motion_thickness``, ``surface_share``);
  - "tumbling": the rotational share of the kinetic energy (``kinetic_split``) and the fraction
    of grains that turned by more than 30° (``turned_fraction``);
  - "wedges of grains displace along their lattice vectors" / "disorderly": the alignment of
    the displacement field with the three lattice directions (``lattice_alignment``, about the
    pile's own lattice orientation ``bond_orientation``) and the correlation of neighbouring
    displacements (``displacement_correlation``).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.signal import find_peaks
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

from .surface import DelaunayGraph, free_surface

# sixfold: the three lattice directions of a triangular lattice and their opposites
LATTICE_SYMMETRY = 6
# depth bins of the archived profiles: layers 0 .. N_LAYERS - 2, and one bin for all deeper
N_LAYERS = 32


def bond_orientation(pos: ArrayLike, graph: DelaunayGraph, n_mobile: int) -> tuple[float, float]:
    """Orientation of the pile's triangular lattice, read off its bonds.

    Psi6 = mean over the bonds (i, j) between two mobile elements of exp(6 i theta_ij), theta_ij
    the bond's angle to the x axis; the lattice directions are then phi0 + k 60°.

    Args:
        pos: (n_elem, 2) element centres, mobile first [length].
        graph: ``surface.delaunay_neighbors(pos, r_g)``.
        n_mobile: number of mobile elements.

    Returns:
        phi0 = arg(Psi6) / 6 in (-30°, 30°] [rad] (0 for rows parallel to the floor) and |Psi6|
        [1] (1 for a perfect crystal, near 0 without bond-orientational order); (0, 0) without
        bonds.
    """
    p = np.asarray(pos, dtype=np.float64)
    b = graph.bonds
    b = b[(b[:, 0] < n_mobile) & (b[:, 1] < n_mobile)]
    if b.shape[0] == 0:
        return 0.0, 0.0
    d = p[b[:, 1]] - p[b[:, 0]]
    psi = np.exp(1j * LATTICE_SYMMETRY * np.arctan2(d[:, 1], d[:, 0])).mean()
    return float(np.angle(psi) / LATTICE_SYMMETRY), float(abs(psi))


def lattice_alignment(disp: ArrayLike, phi0: float = 0.0) -> float:
    """Alignment of a displacement field with the three lattice directions.

    A = mean over the displacements u_i of cos(6 (phi_i - phi0)), phi_i the direction of u_i
    (each moving element counts once, so that a few far movers do not outweigh the region): 1
    when every displacement runs along a lattice direction (either sense), -1 when every one
    runs 30° off them, 0 on average for random directions (scatter 1/sqrt(2 n)) [1]. A row of
    a triangular crystal sliding over the next one first climbs over its bumps at 30° to the
    row (A = -1 at the onset of the slip) and moves along the row only over a whole lattice
    step; so a displacement field read over less than a lattice step of slip scores low.

    Args:
        disp: (n, 2) displacements (or velocities) of the moving elements [length].
        phi0: lattice orientation (``bond_orientation``) [rad].

    Returns:
        A in [-1, 1]; nan without displacements.
    """
    total, count = alignment_sums(disp, phi0)
    return total / count if count > 0 else math.nan


def alignment_sums(disp: ArrayLike, phi0: float = 0.0) -> tuple[float, float]:
    """The sum of cos(6 (phi_i - phi0)) and the number of displacements (``lattice_alignment``
    is their ratio; sums, so that several snapshots pool)."""
    u = np.asarray(disp, dtype=np.float64).reshape(-1, 2)
    phi = np.arctan2(u[:, 1], u[:, 0])
    return float(np.sum(np.cos(LATTICE_SYMMETRY * (phi - phi0)))), float(u.shape[0])


def coherence(disp: ArrayLike) -> float:
    """How much a displacement field moves as one: |sum_i u_i| / sum_i |u_i| [1]; 1 for a rigid
    translation, near 0 for random directions (1/sqrt(n)); nan when nothing moved."""
    u = np.asarray(disp, dtype=np.float64).reshape(-1, 2)
    total = float(np.hypot(u[:, 0], u[:, 1]).sum())
    if not total > 0.0:
        return math.nan
    net = u.sum(axis=0)
    return float(math.hypot(float(net[0]), float(net[1])) / total)


def displacement_correlation(disp: ArrayLike, graph: DelaunayGraph,
                             moving: ArrayLike) -> tuple[float, float]:
    """How alike the displacements of bonded moving neighbours are.

    C = sum over bonds (i, j) with both ends moving of u_i . u_j / sum of |u_i| |u_j|: 1 for a
    rigid translation or a smooth shear (neighbours move alike), near 0 for directions that
    change from grain to grain (disorder, tumbling) [1].

    Args:
        disp: (n_mobile, 2) displacements of every mobile element [length].
        graph: the triangulation the bonds come from.
        moving: (n_mobile,) bool, the elements that moved.

    Returns:
        (sum u_i . u_j, sum |u_i| |u_j|) over those bonds [length^2]: C is their ratio (sums,
        so that several snapshots pool).
    """
    u = np.asarray(disp, dtype=np.float64).reshape(-1, 2)
    mv = np.asarray(moving, dtype=bool)
    n = u.shape[0]
    b = graph.bonds
    b = b[(b[:, 0] < n) & (b[:, 1] < n)]
    b = b[mv[b[:, 0]] & mv[b[:, 1]]]
    if b.shape[0] == 0:
        return 0.0, 0.0
    ui, uj = u[b[:, 0]], u[b[:, 1]]
    dot = float(np.sum(ui * uj))
    norm = float(np.sum(np.hypot(ui[:, 0], ui[:, 1]) * np.hypot(uj[:, 0], uj[:, 1])))
    return dot, norm


def surface_depth(pos: ArrayLike, graph: DelaunayGraph, n_mobile: int, r_g: float,
                  planes: ArrayLike | None = None) -> NDArray[np.int64]:
    """Depth of each mobile element below the free surface, in layers.

    The number of bonds (``engine.surface`` bond rule) on the shortest path from the element to
    a free-surface element (``engine.surface.free_surface``), through mobile elements only (a
    path along the floor lining would make the bottom of a pile shallow): 0 for the surface
    layer, 1 for the layer under it, ... In a crystal with a flat top it is the row counted
    from the top.

    Args:
        pos: (n_elem, 2) element centres, mobile first [length].
        graph: ``surface.delaunay_neighbors(pos, r_g)``.
        n_mobile: number of mobile elements.
        r_g: element radius [length].
        planes: flat walls of the scene (``State.planes``), or None.

    Returns:
        (n_mobile,) int64 layers; -1 for an element no bond path joins to the surface.
    """
    surf = free_surface(pos, graph, n_mobile, r_g, planes=planes)[:n_mobile]
    depth = np.full(n_mobile, -1, dtype=np.int64)
    if not surf.any():
        return depth
    b = graph.bonds
    b = b[(b[:, 0] < n_mobile) & (b[:, 1] < n_mobile)]
    # one extra node joined to every surface element: the distance from it, less one
    src = np.flatnonzero(surf)
    rows = np.concatenate([b[:, 0], b[:, 1], np.full(src.shape[0], n_mobile)])
    cols = np.concatenate([b[:, 1], b[:, 0], src])
    adj = coo_matrix((np.ones(rows.shape[0]), (rows, cols)),
                     shape=(n_mobile + 1, n_mobile + 1)).tocsr()
    dist = dijkstra(adj, directed=False, indices=n_mobile, unweighted=True)[:n_mobile]
    ok = np.isfinite(dist)
    depth[ok] = dist[ok].astype(np.int64) - 1
    return depth


def depth_sums(depth: ArrayLike, weight: ArrayLike | None = None, n_layers: int = N_LAYERS
               ) -> NDArray[np.float64]:
    """Number of elements (or sum of ``weight``) per layer 0 .. n_layers - 2 and, in the last
    bin, all deeper ones.

    Elements of depth -1 (not joined to the surface) go to the last bin. Sums, so that several
    snapshots pool; ``depth_shares`` normalises them.

    Args:
        depth: (n,) layers of the moving elements (``surface_depth``).
        weight: (n,) weights, or None to count each element once.
    """
    d = np.asarray(depth, dtype=np.int64)
    d = np.where((d < 0) | (d >= n_layers - 1), n_layers - 1, d)
    w = None if weight is None else np.asarray(weight, dtype=np.float64)
    return np.bincount(d, weights=w, minlength=n_layers).astype(np.float64)


def depth_shares(sums: ArrayLike) -> NDArray[np.float64]:
    """Per-layer sums (``depth_sums``) as shares of their total [1] (nan when it is 0)."""
    s = np.asarray(sums, dtype=np.float64)
    total = float(s.sum())
    return s / total if total > 0 else np.full(s.shape, np.nan)


def motion_thickness(sums: ArrayLike, share: float = 0.95) -> float:
    """Thickness of the moving region in layers: the smallest D such that the layers above
    depth D (0 .. D - 1) hold at least ``share`` of the moving elements (per-layer counts,
    ``depth_sums``). A block of the top k rows gives k, one rolling surface grain 1 [layers];
    nan when nothing moved."""
    s = np.asarray(sums, dtype=np.float64)
    total = float(s.sum())
    if total <= 0.0:
        return math.nan
    return float(np.searchsorted(np.cumsum(s) / total, share - 1e-12) + 1)


def surface_share(sums: ArrayLike, layers: int = 2) -> float:
    """Share of the moving elements (per-layer counts, ``depth_sums``) in the top ``layers``
    layers [1] (nan when nothing moved)."""
    s = np.asarray(sums, dtype=np.float64)
    total = float(s.sum())
    return float(s[:layers].sum() / total) if total > 0 else math.nan


def moving_fraction(vel: ArrayLike, speed: float) -> float:
    """Fraction of the elements faster than ``speed`` [length/time]: (n, 2) velocities -> [1]."""
    v = np.asarray(vel, dtype=np.float64).reshape(-1, 2)
    if v.shape[0] == 0:
        return 0.0
    return float(np.count_nonzero(np.sum(v * v, axis=1) > speed * speed) / v.shape[0])


def kinetic_split(mass: ArrayLike, inertia: ArrayLike, com_vel: ArrayLike,
                  omega: ArrayLike) -> tuple[float, float]:
    """Translational and rotational kinetic energy of the grains.

    K_t = sum_g M_g |V_g|^2 / 2, K_r = sum_g I_g omega_g^2 / 2 (rigid grains; a monomer does
    not rotate, SPEC §1) [mass length^2/time^2].

    Args:
        mass: (n_grain,) [mass]; inertia: (n_grain,) [mass length^2];
        com_vel: (n_grain, 2) [length/time]; omega: (n_grain,) [rad/time].
    """
    m = np.asarray(mass, dtype=np.float64)
    v = np.asarray(com_vel, dtype=np.float64).reshape(-1, 2)
    w = np.asarray(omega, dtype=np.float64)
    trans = 0.5 * float(np.sum(m * np.sum(v * v, axis=1)))
    rot = 0.5 * float(np.sum(np.asarray(inertia, dtype=np.float64) * w * w))
    return trans, rot


def turned_fraction(angle_start: ArrayLike, angle_end: ArrayLike, sizes: ArrayLike,
                    threshold_deg: float = 30.0) -> float:
    """Fraction of the rotating grains (two or more elements) whose orientation changed by
    more than ``threshold_deg`` between the two times (angles unwrapped, as the engine
    integrates them: a half turn of a dimer counts as 180°) [1]; 0 for monomers, which do not
    rotate (SPEC §1)."""
    a0 = np.asarray(angle_start, dtype=np.float64)
    a1 = np.asarray(angle_end, dtype=np.float64)
    rot = np.asarray(sizes) > 1
    if not rot.any():
        return 0.0
    return float(np.mean(np.abs(a1[rot] - a0[rot]) > math.radians(threshold_deg)))


@dataclass(frozen=True, eq=False)
class Pulses:
    """The pulses of a time series (``find_pulses``).

    Attributes:
        peaks: (n,) int64 sample index of each pulse's maximum.
        prominence: (n,) how far each maximum stands out (series units).
        bounds: (n + 1,) int64 sample indices splitting the series into the pulses' spans:
            pulse k is samples bounds[k] .. bounds[k + 1] - 1.
    """

    peaks: NDArray[np.int64]
    prominence: NDArray[np.float64]
    bounds: NDArray[np.int64]

    @property
    def count(self) -> int:
        return int(self.peaks.shape[0])


def find_pulses(v: ArrayLike, min_prominence: float) -> Pulses:
    """The pulses of V_x(t): its maxima whose prominence is at least ``min_prominence``.

    Prominence (scipy.signal.find_peaks): the height of a maximum above the higher of the two
    lowest points between it and the nearest higher samples on either side (the series' ends
    count as such points), so a pulse is a rise and fall by at least min_prominence, whatever
    the slow trend under it. The spans: pulse k runs from the lowest sample between peaks k - 1
    and k to the lowest sample between peaks k and k + 1 (the first from sample 0, the last to
    the end).

    Args:
        v: (n,) the series, sampled evenly (V_x [length/time]).
        min_prominence: the least prominence of a pulse (series units), > 0.

    Returns:
        ``Pulses``.
    """
    x = np.asarray(v, dtype=np.float64)
    if not min_prominence > 0:
        raise ValueError(f"find_pulses: min_prominence = {min_prominence!r}; allowed: > 0")
    if x.shape[0] < 3:
        return Pulses(np.zeros(0, np.int64), np.zeros(0), np.array([0, x.shape[0]], np.int64))
    peaks, props = find_peaks(x, prominence=min_prominence)
    cuts = [int(a + np.argmin(x[a:b + 1])) for a, b in itertools.pairwise(peaks)]
    bounds = np.array([0, *cuts, x.shape[0]], dtype=np.int64)
    return Pulses(peaks.astype(np.int64), np.asarray(props["prominences"], np.float64), bounds)


def interval_spread(t: ArrayLike, peaks: ArrayLike) -> float:
    """Spread of the intervals between consecutive pulses: their coefficient of variation
    std(dt) / mean(dt) [1] — 0 for a periodic train, about 1 for pulses at random (Poisson)
    times; nan with fewer than three pulses (two intervals)."""
    tt = np.asarray(t, dtype=np.float64)[np.asarray(peaks, dtype=np.int64)]
    if tt.shape[0] < 3:
        return math.nan
    dt = np.diff(tt)
    return float(dt.std() / dt.mean())


def largest_share(weight: ArrayLike, pulses: Pulses) -> float:
    """Largest share of sum(weight) in one pulse's span (``Pulses.bounds``) [1]: with the
    kinetic energy per sample as weight, the share of the run's time-integrated kinetic
    energy carried by its largest pulse; nan without pulses or energy."""
    w = np.asarray(weight, dtype=np.float64)
    total = float(w.sum())
    if pulses.count == 0 or not total > 0.0:
        return math.nan
    spans = np.add.reduceat(w, pulses.bounds[:-1])
    return float(spans.max() / total)


def autocorrelation_peak(v: ArrayLike) -> tuple[float, int]:
    """The main peak of the autocorrelation of a series beyond its first zero (its regularity).

    R(k) = sum_i x_i x_(i+k) / sum_i x_i^2 with x = v - mean(v) (the biased estimator: |R| <= 1);
    the peak is the largest R(k) from the lag where R first drops below 0 up to n / 2: for a
    periodic series of period P samples it is R(P) = 1 - P/n (the first of its peaks, the
    highest), for noise a few times 1/sqrt(n).

    Args:
        v: (n,) evenly sampled series (detrended V_x: the slow slump removed).

    Returns:
        (R at the peak [1], its lag in samples); (nan, 0) when R does not drop below 0 before
        n / 2.
    """
    x = np.asarray(v, dtype=np.float64)
    x = x - x.mean()
    n = x.shape[0]
    norm = float(np.dot(x, x))
    if n < 4 or norm <= 0.0:
        return math.nan, 0
    f = np.fft.rfft(x, 2 * n)
    r = np.fft.irfft(f * np.conj(f))[: n // 2 + 1] / norm
    neg = np.flatnonzero(r < 0)
    if neg.shape[0] == 0:
        return math.nan, 0
    k = int(neg[0]) + int(np.argmax(r[neg[0]:]))
    return float(r[k]), k


# failure kinds of a tilted pile (``failure_kind``) and the thresholds between them
FAILURE_KINDS = ("none", "surface", "block", "bulk")
SURFACE_LAYERS = 2
BLOCK_COHERENCE = 0.8


def failure_kind(thickness: float, coherence_: float) -> str:
    """How a pile failed, from its moving region (``motion_thickness``, ``coherence``).

    'none': nothing moved (thickness nan); 'surface': 95 % of the moving elements in the top
    SURFACE_LAYERS (2) layers (surface grains sliding or rolling); 'block': a thicker region
    that moves as one (coherence >= BLOCK_COHERENCE, 0.8; a rigid translation is 1), i.e. a
    sheared block; 'bulk': a thicker region whose parts move in different directions. Why not
    the lattice alignment: a crystal block starts its slip by climbing over the row beneath at
    30° to the lattice direction (``lattice_alignment``), so at the onset a sheared block and
    a disordered region are told apart by their coherence, not by their direction.
    """
    if not math.isfinite(thickness):
        return "none"
    if thickness <= SURFACE_LAYERS:
        return "surface"
    return "block" if coherence_ >= BLOCK_COHERENCE else "bulk"
