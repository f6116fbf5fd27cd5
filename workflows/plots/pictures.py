"""Packing pictures in the manner of the paper's Fig. 2: positions and Delaunay triangulation.

Contract: plain arrays (``engine.State``'s pos, grain_of, grain_start) and a
``structure.StructureResult`` in, matplotlib Axes out. Each drawing function takes ``ax=None``
and returns the axes it drew on (freud style). matplotlib is imported inside the functions, so
importing ``workflows`` stays light; a new figure is a bare ``matplotlib.figure.Figure`` (no
pyplot, no screen; ``fig.savefig`` renders with Agg).

Every drawing is a few collections, each labelled (``get_label()``) so that callers and tests
can find them: "elements" and "walls" (circles of radius r_g), "grain bonds" (one segment per
pair of consecutive elements of a grain), "bonds", "defects", "surface", "wall sites".
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, cast

import numpy as np
from numpy.typing import ArrayLike

from ..analysis.structure import StructureResult

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

WALL_COLOR = "0.65"
# Coordination colours of defect sites: the usual disclination convention (5 blue, 7 red);
# anything else (4, 8, ...) grey, the paper's colour for dislocation sites.
DEFECT_COLORS = {5: "tab:blue", 7: "tab:red"}
OTHER_DEFECT_COLOR = "0.45"


def _new_axes() -> Axes:
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6.0, 6.0), layout="constrained")
    return fig.add_subplot()


def _finish(ax: Axes, pos: np.ndarray, n_mobile: int, pad: float) -> None:
    """Equal aspect; x over every element, y cut a few radii above the highest grain (the
    walls of a box are usually much taller than the pile)."""
    lo, hi = pos.min(axis=0) - pad, pos.max(axis=0) + pad
    if n_mobile > 0:
        hi[1] = min(hi[1], pos[:n_mobile, 1].max() + 4.0 * pad)
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal")
    # the model's length unit (SPEC §1), as the archive's units_model says it
    ax.set_xlabel("x [length]")
    ax.set_ylabel("y [length]")


def _site_legend(ax: Axes, coordination: np.ndarray, n_surface: int, walls: bool) -> None:
    """Legend of the site markers: one entry per defect coordination drawn (5, 7, other),
    the surface elements and the wall sites."""
    from matplotlib.lines import Line2D

    def dot(color: Any, label: str, **kw: Any) -> Line2D:
        return Line2D([], [], linestyle="none", marker="o", markersize=5,
                      markerfacecolor=color, markeredgecolor=kw.get("edge", color), label=label)

    present = {int(c) for c in coordination}
    handles = [dot(DEFECT_COLORS[c], f"defect: {c} neighbours") for c in sorted(DEFECT_COLORS)
               if c in present]
    if present - set(DEFECT_COLORS):
        others = ", ".join(str(c) for c in sorted(present - set(DEFECT_COLORS)))
        handles.append(dot(OTHER_DEFECT_COLOR, f"defect: {others} neighbours"))
    if n_surface:
        handles.append(dot("none", "surface (not counted)", edge="k"))
    if walls:
        handles.append(dot(WALL_COLOR, "wall sites"))
    if handles:
        ax.legend(handles=handles, loc="upper right", fontsize=7, framealpha=0.9)


def grain_bond_segments(pos: ArrayLike, grain_start: ArrayLike) -> np.ndarray:
    """Segments between consecutive elements of each grain.

    Args:
        pos: (n_elem, 2) element centres [length].
        grain_start: (n_grain + 1,) CSR offsets of the grains' elements.

    Returns:
        (n_mobile - n_grain, 2, 2) float64 segment end points [length].
    """
    pos = np.asarray(pos, dtype=np.float64)
    gs = np.asarray(grain_start, dtype=np.int64)
    n_mobile = int(gs[-1])
    # element k and k+1 are bonded unless k+1 starts a new grain
    first = np.zeros(n_mobile, dtype=bool)
    first[gs[:-1][gs[:-1] < n_mobile]] = True
    k = np.nonzero(~first[1:])[0]
    return np.stack([pos[k], pos[k + 1]], axis=1)


def draw_packing(
    pos: ArrayLike,
    grain_of: ArrayLike,
    grain_start: ArrayLike,
    radius: float,
    n_mobile: int | None = None,
    *,
    ax: Axes | None = None,
    face_color: Any = "white",
    edge_color: Any = "black",
    bond_color: Any = "black",
    show_walls: bool = True,
) -> Axes:
    """Draw elements as circles (walls grey) and lines joining the elements of each grain.

    Args:
        pos: (n_elem, 2) element centres, mobile first [length].
        grain_of: (n_elem,) grain index, -1 for wall elements.
        grain_start: (n_grain + 1,) CSR offsets of the grains' elements.
        radius: element radius r_g [length].
        n_mobile: number of mobile elements; grain_start[-1] if None (must agree).
        ax: axes to draw on; a new figure if None.
        face_color, edge_color: fill and outline of mobile elements (one colour or one per
            mobile element).
        bond_color: colour of the grain bonds.
        show_walls: draw the wall elements.

    Returns:
        The axes.
    """
    from matplotlib.collections import LineCollection, PatchCollection
    from matplotlib.patches import Circle

    pos = np.asarray(pos, dtype=np.float64)
    grain_of = np.asarray(grain_of)
    gs = np.asarray(grain_start, dtype=np.int64)
    nm = int(gs[-1])
    if n_mobile is not None and int(n_mobile) != nm:
        raise ValueError(f"draw_packing: n_mobile = {n_mobile} but grain_start[-1] = {nm}")
    if grain_of.shape[0] != pos.shape[0]:
        raise ValueError(f"draw_packing: grain_of has {grain_of.shape[0]} rows, pos {len(pos)}")
    ax = _new_axes() if ax is None else ax
    mobile = PatchCollection(
        [Circle(p, radius) for p in pos[:nm]],
        facecolors=face_color,
        edgecolors=edge_color,
        linewidths=0.6,
        label="elements",
        zorder=1,
    )
    ax.add_collection(mobile)
    if show_walls and pos.shape[0] > nm:
        walls = PatchCollection(
            [Circle(p, radius) for p in pos[nm:]],
            facecolors=WALL_COLOR,
            edgecolors="0.4",
            linewidths=0.4,
            label="walls",
            zorder=1,
        )
        ax.add_collection(walls)
    seg = grain_bond_segments(pos, gs)
    ax.add_collection(  # matplotlib types segments as a sequence; an (n, 2, 2) array is one
        LineCollection(cast(Any, seg), colors=bond_color, linewidths=1.6, label="grain bonds",
                       zorder=2)
    )
    _finish(ax, pos, nm, radius)
    return ax


def draw_delaunay(
    pos: ArrayLike,
    result: StructureResult,
    *,
    ax: Axes | None = None,
    show_walls: bool = True,
    marker_size: float = 18.0,
) -> Axes:
    """Draw the Delaunay bonds, defect sites coloured by coordination, surface elements marked.

    Defects (counted, coordination != 6) are filled dots: 5 blue, 7 red, others grey. Surface
    elements (excluded from P_d) are open black circles; wall elements small grey dots.

    Args:
        pos: (n_elem, 2) element centres, the ones ``result`` was computed from [length].
        result: the structure analysis of ``pos``.
        ax: axes to draw on; a new figure if None.
        show_walls: draw bonds to wall elements and the wall sites.
        marker_size: marker area of the site dots [points^2].

    Returns:
        The axes.
    """
    from matplotlib.collections import LineCollection

    pos = np.asarray(pos, dtype=np.float64)
    if pos.shape[0] != result.coordination.shape[0]:
        raise ValueError(
            f"draw_delaunay: pos has {pos.shape[0]} elements, result {result.coordination.size}"
        )
    ax = _new_axes() if ax is None else ax
    bonds = result.bonds
    n_mobile = result.n_mobile
    if not show_walls:
        bonds = bonds[(bonds < n_mobile).all(axis=1)]
    ax.add_collection(
        LineCollection(cast(Any, pos[bonds]), colors="0.2", linewidths=0.5, label="bonds", zorder=1)
    )
    if show_walls:
        w = pos[n_mobile:]
        ax.scatter(
            w[:, 0],
            w[:, 1],
            s=0.4 * marker_size,
            c=WALL_COLOR,
            label="wall sites",
            zorder=2,
            linewidths=0,
        )
    d = np.nonzero(result.defect)[0]
    colors = [DEFECT_COLORS.get(int(c), OTHER_DEFECT_COLOR) for c in result.coordination[d]]
    ax.scatter(
        pos[d, 0],
        pos[d, 1],
        s=marker_size,
        c=colors if len(d) else "k",
        label="defects",
        zorder=3,
        linewidths=0,
    )
    s = np.nonzero(result.surface)[0]
    ax.scatter(
        pos[s, 0],
        pos[s, 1],
        s=marker_size,
        facecolors="none",
        edgecolors="k",
        label="surface",
        zorder=3,
        linewidths=0.8,
    )
    _finish(ax, pos if show_walls else pos[:n_mobile], n_mobile, 0.5 * result.cutoff)
    _site_legend(ax, result.coordination[d], len(s), show_walls and pos.shape[0] > n_mobile)
    return ax


def packing_figure(
    pos: ArrayLike,
    grain_of: ArrayLike,
    grain_start: ArrayLike,
    result: StructureResult,
    radius: float,
    title: str | None = None,
) -> Figure:
    """One row of the paper's Fig. 2: (left) positions with grain bonds, (right) Delaunay.

    Args:
        pos: (n_elem, 2) element centres [length].
        grain_of: (n_elem,) grain index, -1 for walls.
        grain_start: (n_grain + 1,) CSR offsets.
        result: the structure analysis of ``pos``.
        radius: element radius r_g [length].
        title: figure title; a P_d / psi6 summary if None.

    Returns:
        The figure (save it with ``fig.savefig(path)``).
    """
    from matplotlib.figure import Figure

    fig = Figure(figsize=(11.0, 5.5), layout="constrained")
    left, right = fig.subplots(1, 2)
    draw_packing(pos, grain_of, grain_start, radius, ax=left)
    draw_delaunay(pos, result, ax=right)
    left.set_title("positions")
    right.set_title(
        f"Delaunay: P_d = {100 * result.p_d:.1f} % (bulk {100 * result.p_d_bulk:.1f} %), "
        f"|ψ6| = {result.psi6_global:.2f}"
    )
    if title is not None:
        fig.suptitle(title)
    # height from the pile's extent (equal aspect), so a wide low pile leaves no empty bands
    (x0, x1), (y0, y1) = left.get_xlim(), left.get_ylim()
    height = 5.0 * (y1 - y0) / max(x1 - x0, 1e-12) + 1.3
    fig.set_size_inches(11.0, float(np.clip(height, 3.0, 8.0)))
    return fig
