"""Delaunay bonds and the free surface of a packing (SPEC §3 "Analyses").

Plain arrays in (element centres, mobile elements first, then immobile wall elements), frozen
results out; numpy and scipy only. The tilt protocol's surface detector (engine.tilting) and the
structure analysis of the workflows (P_d, psi6: workflows/analysis/structure.py) share these
rules, so "surface" means one thing everywhere. Lengths in [length]; r_g is always given (the
packing's ``Packing.radius``, no default here), lattice spacing a = 2 r_g.

Triangulation.
    ``scipy.spatial.Delaunay`` of ALL element centres, wall elements included, so that an
    element resting against the floor or a side wall sees its wall neighbours and the edge of
    the pile is not counted as a defect.

Bond rule.
    A Delaunay edge (i, j) is a bond iff |r_ij| <= bond_factor * 2 r_g, bond_factor = 1.5
    (cut 1.2 for r_g = 0.4). Why 1.5: touching disks sit at 2 r_g (less under load, 1% jitter
    moves it by about 1%); the next distances of a triangular crystal are sqrt(3) a = 1.73 a
    (across a vacancy or the short diagonal of a hexagonal hole) and 2 a, so every edge that
    spans a missing element is cut, while a square cell's diagonal (sqrt(2) a = 1.41 a) is kept.
    The cut removes the long, thin triangles Delaunay builds across the open top and the voids.
    The coordination of an element is its number of bonds (to mobile and wall elements alike).

Surface rule (free-surface layer, excluded from P_d).
    A triangle is *open* if at least one of its edges is not a bond. Open triangles that share
    a non-bond edge are joined into voids (connected components). A void is *exterior* if
    (a) one of its triangles has a non-bond edge on the convex hull (the outside reaches it
    through a gap wider than a bond: the open top) whose midpoint is not within 2 bond_factor
    r_g of a flat wall (``planes``: a flat wall closes the gaps along it), or (b) its area exceeds
    ``max_hole_cells`` (default 10) crystal cells of area (sqrt(3)/2) a^2 (the space under a
    closed lid). Smaller voids not touching the hull are interior holes (vacancies, cavities):
    their rim elements stay counted, as defects. A mobile element is *surface* if it is a
    vertex of an exterior triangle, or a vertex of the convex hull (a pile whose top row is
    flush with the wall tops), except that a hull vertex within bond_factor * r_g of a flat
    wall (``planes``, e.g. a smooth floor) is wall layer, not surface.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import Delaunay

from .errors import ParameterError

BOND_FACTOR = 1.5
MAX_HOLE_CELLS = 10.0


def readonly_array(a: NDArray[Any]) -> NDArray[Any]:
    """The array, contiguous and write-protected (results are frozen)."""
    a = np.ascontiguousarray(a)
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class DelaunayGraph:
    """Delaunay triangulation of element centres with the bond rule applied.

    Attributes:
        simplices: (n_tri, 3) int64 element indices of each triangle.
        neighbors: (n_tri, 3) int64 triangle opposite each vertex, -1 on the convex hull.
        tri_long: (n_tri, 3) bool, edge opposite each vertex is not a bond.
        edges: (n_edge, 2) int64 unique Delaunay edges, i < j.
        length: (n_edge,) float64 edge lengths [length].
        is_bond: (n_edge,) bool, length <= cutoff.
        nbr_start: (n_elem + 1,) int64 CSR offsets of the bond list.
        nbr_idx: (2 n_bond,) int64 bonded neighbours, sorted within each row.
        cutoff: bond length cut bond_factor * 2 r_g [length].
    """

    simplices: NDArray[np.int64]
    neighbors: NDArray[np.int64]
    tri_long: NDArray[np.bool_]
    edges: NDArray[np.int64]
    length: NDArray[np.float64]
    is_bond: NDArray[np.bool_]
    nbr_start: NDArray[np.int64]
    nbr_idx: NDArray[np.int64]
    cutoff: float

    @property
    def coordination(self) -> NDArray[np.int64]:
        """(n_elem,) number of bonds of each element."""
        return np.diff(self.nbr_start)

    @property
    def bonds(self) -> NDArray[np.int64]:
        """(n_bond, 2) bonded pairs, i < j."""
        return self.edges[self.is_bond]


def delaunay_neighbors(
    pos: ArrayLike, r_g: float, bond_factor: float = BOND_FACTOR
) -> DelaunayGraph:
    """Triangulate all element centres and keep the edges that are bonds (module docstring).

    Args:
        pos: (n_elem, 2) element centres, wall elements included [length].
        r_g: element radius [length].
        bond_factor: an edge longer than bond_factor * 2 r_g is not a bond.

    Returns:
        The triangulation, its edges and the bond list in CSR form.
    """
    pos = np.ascontiguousarray(pos, dtype=np.float64)
    if pos.ndim != 2 or pos.shape[1] != 2 or pos.shape[0] < 3:
        raise ParameterError("delaunay_neighbors", "pos", pos.shape,
                             "an array of shape (n >= 3, 2)")
    for name, value in (("r_g", r_g), ("bond_factor", bond_factor)):
        if not value > 0:
            raise ParameterError("delaunay_neighbors", name, value, "> 0")
    n = pos.shape[0]
    cutoff = bond_factor * 2.0 * r_g
    tri = Delaunay(pos)
    simp = tri.simplices.astype(np.int64)
    # Edge opposite vertex k of each triangle: (k+1, k+2), the order scipy's neighbors use.
    a = simp[:, [1, 2, 0]]
    b = simp[:, [2, 0, 1]]
    tri_len = np.linalg.norm(pos[a] - pos[b], axis=2)
    tri_long = tri_len > cutoff
    pairs = np.stack([np.minimum(a, b).ravel(), np.maximum(a, b).ravel()], axis=1)
    # unique rows by one int64 key per pair (i n + j sorts as the rows do; np.unique with
    # axis=0 sorts a structured view, ~10x slower, and the collapse's flow snapshots call this
    # hundreds of times per case)
    key = np.unique(pairs[:, 0] * n + pairs[:, 1])
    edges = np.stack([key // n, key % n], axis=1)
    length = np.linalg.norm(pos[edges[:, 1]] - pos[edges[:, 0]], axis=1)
    is_bond = length <= cutoff
    bond = edges[is_bond]
    src = np.concatenate([bond[:, 0], bond[:, 1]])
    dst = np.concatenate([bond[:, 1], bond[:, 0]])
    order = np.lexsort((dst, src))
    nbr_start = np.zeros(n + 1, dtype=np.int64)
    np.cumsum(np.bincount(src, minlength=n), out=nbr_start[1:])
    return DelaunayGraph(
        simplices=readonly_array(simp),
        neighbors=readonly_array(tri.neighbors.astype(np.int64)),
        tri_long=readonly_array(tri_long),
        edges=readonly_array(edges),
        length=readonly_array(length),
        is_bond=readonly_array(is_bond),
        nbr_start=readonly_array(nbr_start),
        nbr_idx=readonly_array(dst[order]),
        cutoff=float(cutoff),
    )


def near_planes(pos: NDArray[np.float64], planes: ArrayLike | None, reach: float
                ) -> NDArray[np.bool_]:
    """(n_elem,) bool: centre within ``reach`` of a flat wall n.x >= c (rows n_x, n_y, c)."""
    if planes is None:
        return np.zeros(pos.shape[0], dtype=bool)
    pl = np.asarray(planes, dtype=np.float64).reshape(-1, 3)
    if pl.shape[0] == 0:
        return np.zeros(pos.shape[0], dtype=bool)
    dist = pos @ pl[:, :2].T - pl[:, 2]
    near: NDArray[np.bool_] = np.any(dist < reach, axis=1)
    return near


def free_surface(
    pos: ArrayLike,
    graph: DelaunayGraph,
    n_mobile: int,
    r_g: float,
    max_hole_cells: float = MAX_HOLE_CELLS,
    planes: ArrayLike | None = None,
) -> NDArray[np.bool_]:
    """Mark the mobile elements of the free-surface layer (surface rule, module docstring).

    Args:
        pos: (n_elem, 2) element centres [length].
        graph: the triangulation of ``pos`` from ``delaunay_neighbors``.
        n_mobile: number of mobile elements; they come first.
        r_g: element radius [length]; sets the crystal cell area (sqrt(3)/2)(2 r_g)^2.
        max_hole_cells: voids larger than this many cells are exterior even when enclosed.
        planes: (n_plane, 3) flat walls (n_x, n_y, c), n.x >= c inside, or None.

    Returns:
        (n_elem,) bool, True for surface elements (always False for wall elements).
    """
    pos = np.asarray(pos, dtype=np.float64)
    simp, nb, long_ = graph.simplices, graph.neighbors, graph.tri_long
    n_tri = simp.shape[0]
    # Join open triangles across their non-bond edges: a void is what a probe wider than a
    # bond can reach without squeezing between two bonded elements.
    t_idx = np.repeat(np.arange(n_tri), 3).reshape(n_tri, 3)
    link = long_ & (nb >= 0)
    adj = coo_matrix(
        (np.ones(int(link.sum())), (t_idx[link], nb[link])), shape=(n_tri, n_tri)
    ).tocsr()
    _, label = connected_components(adj, directed=False)
    open_tri = long_.any(axis=1)
    hull = nb < 0
    u = pos[simp[:, 1]] - pos[simp[:, 0]]
    v = pos[simp[:, 2]] - pos[simp[:, 0]]
    area = 0.5 * np.abs(u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0])
    void_area = np.bincount(label, weights=area * open_tri)
    # A gap in the hull along a flat wall (the corner pocket under a side-wall column on a
    # smooth floor) is closed by that wall: it does not let the outside in.
    th, kh = np.nonzero(hull & long_)
    mid = 0.5 * (pos[simp[th, (kh + 1) % 3]] + pos[simp[th, (kh + 2) % 3]])
    th = th[~near_planes(mid, planes, graph.cutoff)]
    reaches_out = np.bincount(label[th], minlength=label.max() + 1) > 0
    cell = 0.5 * np.sqrt(3.0) * (2.0 * r_g) ** 2
    exterior = (reaches_out | (void_area > max_hole_cells * cell))[label] & open_tri
    surface = np.zeros(pos.shape[0], dtype=bool)
    surface[simp[exterior].ravel()] = True
    # Hull vertices: the ends of each hull edge (edge opposite vertex k is (k+1, k+2)).
    th, kh = np.nonzero(hull)
    on_hull = np.zeros(pos.shape[0], dtype=bool)
    on_hull[simp[th, (kh + 1) % 3]] = True
    on_hull[simp[th, (kh + 2) % 3]] = True
    on_hull &= ~near_planes(pos, planes, graph.cutoff / 2.0)
    surface |= on_hull
    surface[n_mobile:] = False
    return surface
