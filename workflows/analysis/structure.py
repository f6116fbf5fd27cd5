"""Structure of a packing: Delaunay bonds, free surface, P_d, psi6 and grain-axis order.

Contract: plain arrays in (element centres, the grain CSR of ``engine.State``), frozen results
out; numpy and scipy only (no engine kernels, no matplotlib). Elements [0, n_mobile) belong to
grains, elements [n_mobile, n_elem) are immobile wall elements (``grain_of == -1``). Paper
units: lengths in [length], r_g given (``Packing.radius``), lattice spacing a = 2 r_g (SPEC §1, §3).

The rules, stated once (SPEC §3 "Analyses"; paper Table I, Fig. 2):

Triangulation, bond rule and surface rule: ``engine.surface`` (shared with the tilt
protocol's surface detector).

Wall layer and commensurability.
    A mobile element is in the *wall layer* if it shares a Delaunay edge (bond or not) with a
    wall element, or lies within bond_factor * r_g of a flat wall. A rough floor (elements at
    x = 0, a, 2a, ...) is commensurate with horizontal crystal rows. A straight side-wall column
    at spacing a is not (row spacing sqrt(3) r_g = 0.69 vs 0.8): elements next to it have
    5 or 7 bonds although the crystal is perfect. ``p_d`` follows the paper (every counted
    element, the wall layer included); ``p_d_bulk`` also excludes the wall layer, so a perfect
    crystal gives p_d_bulk = 0 in any box, and p_d = 0 where the walls are commensurate
    (a zigzag lining on lattice sites).

P_d = n_defects / n_counted, counted = mobile and not surface, defect = counted and
coordination != 6 (the paper's "percentage of individual grain elements that do not have six
neighbors"). A vacancy in the bulk gives exactly 6 defects: its six rim elements lose one bond
each, and every diagonal of the hexagonal hole (>= sqrt(3) a) is cut, whichever way Delaunay
triangulates the (degenerate) hexagon.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from engine.surface import (  # the rules shared with the tilt detector
    BOND_FACTOR,
    MAX_HOLE_CELLS,
    DelaunayGraph,
    delaunay_neighbors,
    free_surface,
    near_planes,
    readonly_array,
)

if TYPE_CHECKING:
    from engine import Packing

AXIS_TOL_DEG = 5.0

# Units and long names of the scalar results, declared once next to the result (style §5.3).
STRUCTURE_ATTRS: dict[str, dict[str, str]] = {
    "p_d": {"units": "1", "long_name": "fraction of counted elements without six neighbours"},
    "p_d_bulk": {"units": "1", "long_name": "P_d excluding the wall layer"},
    "n_counted": {"units": "1", "long_name": "mobile elements not in the free surface"},
    "n_defects": {"units": "1", "long_name": "counted elements with coordination != 6"},
    "n_surface": {"units": "1", "long_name": "mobile elements in the free-surface layer"},
    "n_bulk": {"units": "1", "long_name": "counted elements outside the wall layer"},
    "n_bulk_defects": {"units": "1", "long_name": "bulk elements with coordination != 6"},
    "psi6_global": {"units": "1", "long_name": "|<psi6>| over counted elements"},
    "axis_order_s": {"units": "1", "long_name": "nematic order |<exp(2i phi)>| of grain axes"},
    "lattice_aligned_fraction": {
        "units": "1",
        "long_name": "fraction of grain axes within tolerance of a lattice direction",
    },
    "n_axes": {"units": "1", "long_name": "grains with at least two elements"},
}


def wall_layer(
    pos: ArrayLike, graph: DelaunayGraph, n_mobile: int, planes: ArrayLike | None = None
) -> NDArray[np.bool_]:
    """Mark mobile elements Delaunay-adjacent to a wall element or near a flat wall.

    Args:
        pos: (n_elem, 2) element centres [length].
        graph: the triangulation of ``pos``.
        n_mobile: number of mobile elements; they come first.
        planes: (n_plane, 3) flat walls, or None; "near" is within graph.cutoff / 2.

    Returns:
        (n_elem,) bool, False for wall elements.
    """
    pos = np.asarray(pos, dtype=np.float64)
    e = graph.edges
    mixed = (e[:, 0] < n_mobile) & (e[:, 1] >= n_mobile)  # edges are sorted, i < j
    layer = np.zeros(pos.shape[0], dtype=bool)
    layer[e[mixed, 0]] = True
    layer |= near_planes(pos, planes, graph.cutoff / 2.0)
    layer[n_mobile:] = False
    return layer


def p_d(coordination: ArrayLike, counted: ArrayLike) -> float:
    """Fraction of counted elements whose coordination is not six (paper Table I).

    Args:
        coordination: (n_elem,) int number of bonds.
        counted: (n_elem,) bool, elements to count (mobile, not surface).

    Returns:
        P_d in [0, 1]; nan if nothing is counted.
    """
    coord = np.asarray(coordination)
    mask = np.asarray(counted, dtype=bool)
    n = int(mask.sum())
    return float(np.count_nonzero(coord[mask] != 6) / n) if n else float("nan")


def psi6(
    pos: ArrayLike, graph: DelaunayGraph, counted: ArrayLike | None = None
) -> tuple[NDArray[np.complex128], float]:
    """Bond-orientational order psi6_i = (1/n_i) sum_j exp(6 i theta_ij) over bonds of i.

    Args:
        pos: (n_elem, 2) element centres [length].
        graph: the triangulation of ``pos``; bonds to wall elements count.
        counted: (n_elem,) bool, elements entering the global average; all if None.

    Returns:
        (n_elem,) complex per-element psi6 (0 for an element without bonds), and the global
        ``|<psi6>|`` over the counted elements (nan if none).
    """
    pos = np.asarray(pos, dtype=np.float64)
    n = pos.shape[0]
    row = np.repeat(np.arange(n), graph.coordination)
    d = pos[graph.nbr_idx] - pos[row]
    z = np.exp(6j * np.arctan2(d[:, 1], d[:, 0]))
    total = np.bincount(row, weights=z.real, minlength=n) + 1j * np.bincount(
        row, weights=z.imag, minlength=n
    )
    coord = graph.coordination
    per = np.where(coord > 0, total / np.maximum(coord, 1), 0.0).astype(np.complex128)
    mask = np.ones(n, dtype=bool) if counted is None else np.asarray(counted, dtype=bool)
    glob = float(np.abs(per[mask].mean())) if mask.any() else float("nan")
    return per, glob


class AxisOrder(NamedTuple):
    """Orientational order of grain axes (grains with n >= 2 elements).

    Attributes:
        s: nematic order ``|<exp(2 i phi)>|``, 1 if all axes are parallel, ~0 if random or spread
            equally over the three lattice directions [1].
        lattice_aligned_fraction: fraction of axes within the tolerance of 0, 60, 120 degrees
            (plus ``lattice_angle``) [1].
        n_axes: number of grains with an axis.
    """

    s: float
    lattice_aligned_fraction: float
    n_axes: int


def grain_axes(pos: ArrayLike, grain_start: ArrayLike) -> NDArray[np.float64]:
    """Axis angle phi in [0, pi) of every grain with n >= 2 elements [rad].

    The axis is the chord from the grain's first to its last element, computed from positions
    so it does not depend on the engine's body-frame convention (for a bent grain, the chord).

    Args:
        pos: (n_elem, 2) element centres [length].
        grain_start: (n_grain + 1,) CSR offsets of the grains' elements.

    Returns:
        (n_axes,) float64 angles [rad], in grain order.
    """
    pos = np.asarray(pos, dtype=np.float64)
    gs = np.asarray(grain_start, dtype=np.int64)
    multi = np.diff(gs) >= 2
    first, last = gs[:-1][multi], gs[1:][multi] - 1
    d = pos[last] - pos[first]
    return np.mod(np.arctan2(d[:, 1], d[:, 0]), np.pi)


def axis_order(
    pos: ArrayLike,
    grain_start: ArrayLike,
    tol_deg: float = AXIS_TOL_DEG,
    lattice_angle: float = 0.0,
) -> AxisOrder:
    """Nematic order and lattice alignment of grain axes (paper: dimers have positional order
    but no orientational order of their axes, i.e. aligned fraction ~1 with S ~0).

    Args:
        pos: (n_elem, 2) element centres [length].
        grain_start: (n_grain + 1,) CSR offsets of the grains' elements.
        tol_deg: an axis within this angle of a lattice direction is aligned [degree].
        lattice_angle: orientation of the lattice rows, 0 for rows parallel to the floor [rad].

    Returns:
        AxisOrder(s, lattice_aligned_fraction, n_axes); nan values when n_axes == 0.
    """
    phi = grain_axes(pos, grain_start)
    if phi.size == 0:
        return AxisOrder(float("nan"), float("nan"), 0)
    s = float(np.abs(np.exp(2j * phi).mean()))
    delta = np.mod(phi - lattice_angle, np.pi / 3.0)
    dist = np.minimum(delta, np.pi / 3.0 - delta)
    aligned = float(np.mean(dist <= np.deg2rad(tol_deg)))
    return AxisOrder(s, aligned, int(phi.size))


@dataclass(frozen=True, eq=False)
class StructureResult:
    """Structure of one packing (rules in the module docstring; SPEC §3, paper Table I).

    Scalars are dimensionless; arrays are per element, shape (n_elem,), read-only.

    Attributes:
        p_d: fraction of counted elements with coordination != 6 (paper definition).
        p_d_bulk: the same over counted elements outside the wall layer.
        n_counted: mobile elements not in the surface layer.
        n_defects: counted elements with coordination != 6.
        n_surface: mobile elements in the surface layer.
        n_bulk: counted elements outside the wall layer.
        n_bulk_defects: defects among them.
        psi6_global: ``|<psi6>|`` over the counted elements.
        axis_order_s: nematic order of grain axes (n >= 2), nan without such grains.
        lattice_aligned_fraction: axes within tolerance of a lattice direction, nan if none.
        n_axes: number of grains with an axis.
        n_mobile: number of mobile elements (they come first).
        psi6: (n_elem,) complex128 per-element psi6.
        coordination: (n_elem,) int64 number of bonds.
        surface: (n_elem,) bool free-surface layer (mobile only).
        wall_layer: (n_elem,) bool mobile elements next to a wall.
        counted: (n_elem,) bool mobile and not surface.
        defect: (n_elem,) bool counted and coordination != 6.
        bonds: (n_bond, 2) int64 bonded pairs i < j.
        cutoff: bond length cut [length].
    """

    p_d: float
    p_d_bulk: float
    n_counted: int
    n_defects: int
    n_surface: int
    n_bulk: int
    n_bulk_defects: int
    psi6_global: float
    axis_order_s: float
    lattice_aligned_fraction: float
    n_axes: int
    n_mobile: int
    psi6: NDArray[np.complex128]
    coordination: NDArray[np.int64]
    surface: NDArray[np.bool_]
    wall_layer: NDArray[np.bool_]
    counted: NDArray[np.bool_]
    defect: NDArray[np.bool_]
    bonds: NDArray[np.int64]
    cutoff: float

    def scalars(self) -> dict[str, float | int]:
        """The scalar results, keyed as in ``STRUCTURE_ATTRS`` (for archives and tables)."""
        return {k: getattr(self, k) for k in STRUCTURE_ATTRS}


def analyze_packing(packing: Packing, **options: Any) -> StructureResult:
    """``analyze_structure`` of a packing's state, at the element radius it was made with
    (``Packing.radius``); ``options`` as there (bond_factor, max_hole_cells, ...)."""
    s = packing.state
    return analyze_structure(s.pos, s.grain_of, s.grain_start, packing.radius,
                             planes=s.planes, **options)


def analyze_structure(
    pos: ArrayLike,
    grain_of: ArrayLike,
    grain_start: ArrayLike,
    r_g: float,
    bond_factor: float = BOND_FACTOR,
    max_hole_cells: float = MAX_HOLE_CELLS,
    planes: ArrayLike | None = None,
    axis_tol_deg: float = AXIS_TOL_DEG,
    lattice_angle: float = 0.0,
) -> StructureResult:
    """Delaunay structure analysis of a packing: P_d, psi6, grain-axis order.

    Takes the arrays of ``engine.State`` (``state.pos, state.grain_of, state.grain_start``,
    ``planes=state.planes``).

    Args:
        pos: (n_elem, 2) element centres, mobile first, then walls [length].
        grain_of: (n_elem,) grain index, -1 for wall elements.
        grain_start: (n_grain + 1,) CSR offsets; n_mobile = grain_start[-1].
        r_g: element radius [length].
        bond_factor: bond rule factor (edge <= bond_factor * 2 r_g).
        max_hole_cells: enclosed voids above this many crystal cells are free surface.
        planes: (n_plane, 3) flat walls (n_x, n_y, c), or None.
        axis_tol_deg: lattice alignment tolerance of grain axes [degree].
        lattice_angle: lattice row orientation [rad].

    Returns:
        StructureResult.
    """
    pos = np.ascontiguousarray(pos, dtype=np.float64)
    grain_of = np.asarray(grain_of, dtype=np.int64)
    grain_start = np.asarray(grain_start, dtype=np.int64)
    n_elem = pos.shape[0]
    n_mobile = int(grain_start[-1])
    if grain_of.shape != (n_elem,):
        raise ValueError(f"analyze_structure: grain_of shape {grain_of.shape}, want ({n_elem},)")
    if not (np.all(grain_of[:n_mobile] >= 0) and np.all(grain_of[n_mobile:] == -1)):
        raise ValueError(
            f"analyze_structure: grain_of must be >= 0 on the first n_mobile = {n_mobile} "
            "elements (grain_start[-1]) and -1 on the wall elements after them"
        )
    graph = delaunay_neighbors(pos, r_g=r_g, bond_factor=bond_factor)
    surface = free_surface(pos, graph, n_mobile, r_g, max_hole_cells, planes)
    layer = wall_layer(pos, graph, n_mobile, planes)
    mobile = np.arange(n_elem) < n_mobile
    counted = mobile & ~surface
    coord = graph.coordination
    defect = counted & (coord != 6)
    bulk = counted & ~layer
    per, glob = psi6(pos, graph, counted)
    axes = axis_order(pos, grain_start, axis_tol_deg, lattice_angle)
    return StructureResult(
        p_d=p_d(coord, counted),
        p_d_bulk=p_d(coord, bulk),
        n_counted=int(counted.sum()),
        n_defects=int(defect.sum()),
        n_surface=int(surface.sum()),
        n_bulk=int(bulk.sum()),
        n_bulk_defects=int((defect & bulk).sum()),
        psi6_global=glob,
        axis_order_s=axes.s,
        lattice_aligned_fraction=axes.lattice_aligned_fraction,
        n_axes=axes.n_axes,
        n_mobile=n_mobile,
        psi6=readonly_array(per),
        coordination=readonly_array(coord.copy()),
        surface=readonly_array(surface),
        wall_layer=readonly_array(layer),
        counted=readonly_array(counted),
        defect=readonly_array(defect),
        bonds=readonly_array(graph.bonds),
        cutoff=graph.cutoff,
    )
