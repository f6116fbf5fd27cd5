"""Olson et al., dropped piles: trimers do not order (P_d ~ 30 %), and dropped monomers stand
above dropped trimers in Θs (the paper's 27° against 16°).

Reduced size: 400 elements in the paper's 20-wide box (20 × 30), 8 seeds per shape, against
Table I's 705 elements in 20 × 36 with 20 seeds (results/table1.nc). The width is kept because
it decides the claim: in the quick scene's 12 × 20 box (240 elements) dropped trimers read
*above* dropped monomers (4 seeds: 34.3 against 27.7°), a trimer being a fifth of the width
there. At 400 elements in 20 × 30, 20 seeds gave monomers 22.5 ± 5.8°, trimers 13.3 ± 9.1°
(one-sided Mann–Whitney p = 2.5e-4), as Table I at 705 (21.0 ± 6.9 against 12.7 ± 7.3°,
p = 6e-4); P_d bulk 0.14 ± 0.04 and 0.44 ± 0.04 (Table I: 0.136 ± 0.027, 0.424 ± 0.025).
"""

from __future__ import annotations

import math
import statistics

import pytest
from piles import Pile, pile

pytestmark = pytest.mark.slow

SEEDS = range(8)
# Table I, dropped (results/table1.nc, 20 seeds): Θs mean, std [degree]
TABLE1 = {1: (20.99, 6.94), 3: (12.68, 7.29)}


@pytest.fixture(scope="module")
def dropped() -> dict[int, list[Pile]]:
    """Monomers and trimers dropped in a stream (the default drop), 400 elements, 20 × 30."""
    return {n: [pile(n, "drop", 400, 20.0, 30.0, seed) for seed in SEEDS] for n in (1, 3)}


def test_dropped_trimers_do_not_order(dropped):
    """The paper: dropped trimers are disordered (P_d 30 %), monomers and dimers order. Ours:
    P_d bulk over 20 seeds at 705 elements, monomers 0.085-0.190, trimers 0.356-0.452 — every
    trimer pile above every monomer pile by 0.17, and the trimers' mean 0.424 ± 0.025 above the
    paper's 30 % by five standard deviations. The same holds pile by pile here."""
    mono = [p.p_d_bulk for p in dropped[1]]
    tri = [p.p_d_bulk for p in dropped[3]]
    assert min(tri) > max(mono), (tri, mono)
    assert statistics.mean(tri) >= 0.30, tri


def test_dropped_monomers_stand_above_dropped_trimers(dropped):
    """Mean Θs of dropped monomers above that of dropped trimers. The tolerance is the seeds'
    scatter: with Table I's figures the difference of means over 8 seeds each is 8.3° with a
    standard error of sqrt((6.9² + 7.3²) / 8) = 3.6° (at 400 elements, 9.2° and 3.8°), so a
    fair draw of 8 seeds has it positive with probability ≈ 0.99 (every one of 4000 random
    8-seed subsets of the committed 20 did). Each shape's mean also lies within three standard
    errors of its Table I mean (the reduced scene stands for the paper's)."""
    mono = [p.theta_s for p in dropped[1]]
    tri = [p.theta_s for p in dropped[3]]
    assert all(math.isfinite(t) for t in mono + tri), (mono, tri)
    assert statistics.mean(mono) > statistics.mean(tri), (mono, tri)
    for n, values in ((1, mono), (3, tri)):
        mean, std = TABLE1[n]
        assert abs(statistics.mean(values) - mean) <= 3 * std / math.sqrt(len(values)), values
