"""Grain shapes: rigid clumps of equal disks, described by body-frame element offsets.

A shape is data, not code: the force kernel only sees element positions and the grain each
element belongs to, so a new clump (a bent trimer, a spacing below 2 r_g) is a new ``Shape``
and nothing else (SPEC §1).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from .errors import ParameterError


@dataclass(frozen=True, eq=False)
class Shape:
    """A rigid clump of equal disks.

    Attributes:
        name: a label, e.g. 'monomer', 'dimer', 'trimer', '4-mer'.
        offsets: (n, 2) float64 element centres in the body frame, centred on the centre of
            mass [length].
    """

    name: str
    offsets: NDArray[np.float64]

    def __post_init__(self) -> None:
        off = np.ascontiguousarray(self.offsets, dtype=np.float64)
        if off.ndim != 2 or off.shape[1] != 2 or off.shape[0] < 1:
            raise ParameterError("Shape", "offsets", off.shape,
                                 f"an array of shape (n >= 1, 2) (shape {self.name!r})")
        off = off - off.mean(axis=0)
        object.__setattr__(self, "offsets", off)

    @property
    def n_elements(self) -> int:
        return int(self.offsets.shape[0])

    @property
    def aspect(self) -> float:
        """Length over width for a linear clump of touching disks (n for an n-mer at 2 r_g)."""
        return float(self.n_elements)

    def mass(self, element_mass: float) -> float:
        """Total mass [mass]."""
        return self.n_elements * element_mass

    def inertia(self, element_mass: float, radius: float) -> float:
        """Moment of inertia about the centre of mass, solid disks: ``sum m(|d|^2 + r^2/2)``.

        A single element does not rotate (SPEC §1); its value is returned for completeness.
        """
        d2 = np.sum(self.offsets**2, axis=1)
        return float(np.sum(element_mass * (d2 + 0.5 * radius**2)))

    def bonds(self) -> list[tuple[int, int]]:
        """Pairs of touching elements (for pictures): consecutive elements of the clump."""
        return [(k, k + 1) for k in range(self.n_elements - 1)]


SHAPE_NAMES = {1: "monomer", 2: "dimer", 3: "trimer"}


def linear_nmer(n: int, spacing: float) -> Shape:
    """A straight chain of n elements at the given centre-to-centre spacing [length].

    The grain axis is the body-frame x axis.
    """
    if int(n) != n or n < 1:
        raise ParameterError("Shape", "n", n, "an integer >= 1")
    if not spacing > 0:
        raise ParameterError("Shape", "spacing", spacing, "> 0")
    x = (np.arange(n, dtype=np.float64) - 0.5 * (n - 1)) * spacing
    offsets = np.stack([x, np.zeros(n)], axis=1)
    return Shape(SHAPE_NAMES.get(int(n), f"{int(n)}-mer"), offsets)


def bent_trimer(spacing: float, angle_deg: float) -> Shape:
    """Three elements with the middle one at the vertex of the given bond angle [degree]."""
    a = np.deg2rad(angle_deg)
    pts = np.array([[-spacing, 0.0], [0.0, 0.0], [-spacing * np.cos(a), spacing * np.sin(a)]])
    return Shape(f"bent-trimer-{angle_deg:g}", pts)
