"""Olson et al., ordered piles: the monomer crystal fails near its floor-pocket angle, monomers
and dimers placed on the lattice stay ordered, trimers do not fit it (Table I's P_d column).

The isolated monomer's pocket angle itself, asin(s / 4 r_g) = 30° for floor elements s = 2 r_g
apart, is asserted by the fast suite (tests/engine/test_aqs.py, test_detection.py: the default
tilt reads it within the 0.1° bracket); here it is the bound the crystal must stay under.
"""

from __future__ import annotations

import math

import pytest
from piles import R_G, pile

pytestmark = pytest.mark.slow

POCKET = math.degrees(math.asin(2 * R_G / (4 * R_G)))  # touching floor elements: 30°


def test_monomer_crystal_with_a_free_step_fails_near_29_5_degrees():
    """The crystal's Θs is set by how its top row ends (README, Size). With a free step (240
    elements in 12 × 20: the top row holds 11 of 14 sites) the step's end grain leaves its pocket
    and the row follows, at 29.375° (results/size.txt: every one of 10 seeds, both detectors);
    at 2000 elements (34 × 61, a step too) 29.625° (surface) and 30.0° (fraction). So the
    band is 29.5 ± 0.25° (the two sizes) and the detectors agree within 0.375° (2000's gap);
    the pocket angle less the load's compression, below 30°. The perfect crystal's P_d is 0
    (SPEC §3; the paper's 0 %), and the jitter of the placement relaxes away: seeds agree."""
    piles = [pile(1, "lattice", 240, 12.0, 20.0, seed) for seed in (0, 1)]
    for p in piles:
        assert 29.25 <= p.theta_s <= 29.75, p
        assert p.theta_s < POCKET
        assert abs(p.theta_fraction - p.theta_s) <= 0.375, p
        assert p.p_d_bulk == 0.0
    assert piles[0].theta_s == piles[1].theta_s


def test_lattice_orders_monomers_and_dimers_but_not_trimers():
    """Table I's P_d (paper 0 / 3 / 30 %) from piles placed on the lattice at the paper's size
    (705 elements, 20 × 36; lattice preparation costs little, so no reduction). Committed,
    results/table1.nc over 20 seeds, P_d bulk: monomers 0 in every pile; dimers 0.009 ± 0.006,
    largest 0.023 (under the paper's 3 %); trimers 0.092 ± 0.021, smallest 0.051, above every
    dimer pile. Five seeds: each pile on its side of those bounds."""
    seeds = range(5)
    mono = [pile(1, "lattice", 705, 20.0, 36.0, s, tilted=False).p_d_bulk for s in seeds]
    di = [pile(2, "lattice", 705, 20.0, 36.0, s, tilted=False).p_d_bulk for s in seeds]
    tri = [pile(3, "lattice", 705, 20.0, 36.0, s, tilted=False).p_d_bulk for s in seeds]
    assert mono == [0.0] * len(mono)
    assert max(di) <= 0.03, di
    assert min(tri) > max(di), (tri, di)
