"""Scenes: a box whose floor and side walls are lined with immobile elements (SPEC §1, §2).

Coordinates: the floor lining's centres lie on y = 0, the left wall's on x = 0, the right
wall's on x = inner_width (the right wall may start inside the box and be moved out to
x = width by the collapse protocol). Lining elements have the grains' radius r_g and are spaced
``wall_spacing`` apart (2 r_g by default: touching, which makes 30° floor pockets; a wider
spacing makes deeper pockets). The side columns start one spacing above the floor and reach
the box height. A smooth floor is a flat wall at y = 0 (normal +y) instead of the lining.
A closed top adds a lined row at y = height.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from .errors import ParameterError
from .params import MAGNITUDE, check_choices, check_positive, check_range, param

FLOOR = 0
LEFT = 1
RIGHT = 2
TOP = 3

# the lining's element spacing, in r_g: below WALL_SPACING_MIN a lining is a smooth wall drawn
# with ever more elements (1e-9 asked for 4e10 of them); from WALL_SPACING_MAX an element
# passes between two lining elements (their gap s - 2 r_g reaches a diameter)
WALL_SPACING_MIN = 0.1
WALL_SPACING_MAX = 4.0
# most lining elements of a box: 16 MB of centres; a box 10^6 r_g high is far beyond any pile
# this code can prepare
LINING_MAX = 1_000_000

Floor = Literal["rough", "smooth"]
Top = Literal["open", "closed"]


@dataclass(frozen=True)
class Box:
    """A rectangular container.

    Attributes:
        width: floor length, i.e. the x of the right wall at full width [length].
        height: height of the side walls [length].
        wall_spacing: centre spacing of the lining elements [length]; None means 2 r_g.
        floor: 'rough' (lined with immobile elements) or 'smooth' (a flat wall).
        top: 'open' or 'closed' (a lined row at y = height).
        inner_width: initial x of the right wall [length]; None means width. The collapse
            protocol prepares in a box of inner_width and moves the wall out to width.
    """

    width: float = param(20.0, "length", "box width")
    height: float = param(36.0, "length", "box height")
    wall_spacing: float | None = param(None, "length", "centre spacing of the lining elements")
    floor: Floor = param("rough", "1", "floor")
    top: Top = param("open", "1", "top")
    inner_width: float | None = param(None, "length", "initial x of the right wall")

    def __post_init__(self) -> None:
        check_positive(self, "width", "height")
        if self.wall_spacing is not None:
            check_range("Box", "wall_spacing", self.wall_spacing, 0.0, open_low=True)
        check_choices(self)
        if self.inner_width is not None and not (
                1.0 / MAGNITUDE <= self.inner_width <= self.width):
            raise ParameterError("Box", "inner_width", self.inner_width,
                                 f"[{1.0 / MAGNITUDE:g}, width = {self.width:g}], or None")

    @property
    def right_x(self) -> float:
        """Initial x of the right wall [length]."""
        return self.width if self.inner_width is None else self.inner_width

    def spacing(self, radius: float) -> float:
        return 2.0 * radius if self.wall_spacing is None else float(self.wall_spacing)

    def as_dict(self) -> dict[str, float | str | None]:
        return asdict(self)


def lining_count(box: Box, radius: float) -> float:
    """Number of lining elements ``wall_elements`` makes, from the lengths alone [1]."""
    s = box.spacing(radius)
    rows = (box.width if box.floor == "rough" else 0.0) + 2.0 * box.height + (
        box.width if box.top == "closed" else 0.0)
    return rows / s


def check_lining(box: Box, radius: float) -> None:
    """Refuse a lining that cannot hold an element or that is too large to allocate.

    Raises:
        ParameterError: Box.wall_spacing outside [WALL_SPACING_MIN, WALL_SPACING_MAX) r_g, or
            a lining of more than LINING_MAX elements (naming the spacing when it is below
            2 r_g, else the longer of height and width).
    """
    s = box.spacing(radius)
    lo, hi = WALL_SPACING_MIN * radius, WALL_SPACING_MAX * radius
    if not lo <= s < hi:
        raise ParameterError(
            "Box", "wall_spacing", box.wall_spacing,
            f"[{lo:g}, {hi:g}) here: from r_g / {1 / WALL_SPACING_MIN:g} (a denser lining is a "
            f'smooth wall: floor = "smooth") to below {WALL_SPACING_MAX:g} r_g (from '
            f"{WALL_SPACING_MAX:g} r_g an element passes between two lining elements); "
            f"r_g = {radius:g}")
    n = lining_count(box, radius)
    if n > LINING_MAX:
        name = ("wall_spacing" if s < 2.0 * radius else
                "height" if 2.0 * box.height >= box.width else "width")
        raise ParameterError(
            "Box", name, getattr(box, name),
            f"a box whose lining has at most {LINING_MAX:g} elements (this one: {n:.2g} at "
            f"spacing {s:g}; about (width + 2 height) / spacing)")


def _line(start: float, stop: float, step: float) -> NDArray[np.float64]:
    n = int(np.floor((stop - start) / step + 1e-9)) + 1
    return start + step * np.arange(max(n, 0), dtype=np.float64)


def wall_elements(box: Box, radius: float) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """Centres and wall labels of the immobile lining.

    Returns:
        pos: (n_wall, 2) float64 [length]; wall_id: (n_wall,) FLOOR, LEFT, RIGHT or TOP.

    Raises:
        ParameterError: a lining ``check_lining`` refuses.
    """
    check_lining(box, radius)
    s = box.spacing(radius)
    parts: list[NDArray[np.float64]] = []
    ids: list[NDArray[np.int64]] = []
    if box.floor == "rough":
        xs = _line(0.0, box.width, s)
        parts.append(np.stack([xs, np.zeros_like(xs)], axis=1))
        ids.append(np.full(xs.shape[0], FLOOR, dtype=np.int64))
    ys = _line(s, box.height, s)
    for x, wid in ((0.0, LEFT), (box.right_x, RIGHT)):
        parts.append(np.stack([np.full_like(ys, x), ys], axis=1))
        ids.append(np.full(ys.shape[0], wid, dtype=np.int64))
    if box.top == "closed":
        xs = _line(s, box.width - 0.5 * s, s)
        parts.append(np.stack([xs, np.full_like(xs, box.height)], axis=1))
        ids.append(np.full(xs.shape[0], TOP, dtype=np.int64))
    return np.concatenate(parts), np.concatenate(ids)


def wall_planes(box: Box) -> NDArray[np.float64]:
    """Flat walls as rows (n_x, n_y, c), meaning n.x >= c inside: a smooth floor at y = 0."""
    if box.floor == "smooth":
        return np.array([[0.0, 1.0, 0.0]])
    return np.zeros((0, 3))


def floor_level(box: Box, radius: float) -> float:
    """Height of the centres of the lowest resting elements [length] (rough: 30° pockets)."""
    if box.floor == "smooth":
        return radius
    s = box.spacing(radius)
    half = min(0.5 * s, 2.0 * radius)
    return float(np.sqrt((2.0 * radius) ** 2 - half**2))
