"""Structure analysis (workflows.structure): P_d, surface rule, psi6, grain-axis order.

Expected values are derived from lattice geometry (a = 2 r_g = 0.8, bond cut 1.5 a):
- a perfect crystal has every bond at a and every non-neighbour at >= sqrt(3) a, so each
  element with a full star has exactly 6 bonds;
- a vacancy removes one bond from each of its 6 lattice neighbours, and any Delaunay edge
  across the hole joins two non-neighbouring sites (>= sqrt(3) a = 1.39 > 1.2): cut. So exactly
  6 defects, whichever diagonals Delaunay picks for the degenerate (cocircular) hexagon;
- more generally a set of interior vacancies makes defects of exactly the occupied sites next
  to a vacancy (the property test).
"""

from __future__ import annotations

import subprocess
import sys
import textwrap

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from structure_scenes import (
    R_G,
    A,
    H,
    column_box,
    dimer_tiling,
    jitter,
    random_pile,
    remove_elements,
    zigzag_crystal,
)

from workflows.analysis.structure import (
    STRUCTURE_ATTRS,
    StructureResult,
    analyze_structure,
    axis_order,
    delaunay_neighbors,
    grain_axes,
    p_d,
    psi6,
)


def analyze(scene, **kw) -> StructureResult:
    return analyze_structure(
        scene.pos, scene.grain_of, scene.grain_start, R_G, planes=scene.planes, **kw
    )


def centre_element(scene) -> int:
    mob = scene.pos[: scene.n_mobile]
    return int(np.argmin(np.linalg.norm(mob - mob.mean(axis=0), axis=1)))


def lattice_neighbours(scene, i: int) -> np.ndarray:
    """Mobile elements at one lattice spacing from element i (geometry, not Delaunay)."""
    d = np.linalg.norm(scene.pos[: scene.n_mobile] - scene.pos[i], axis=1)
    return np.nonzero(np.abs(d - A) < 1e-6)[0]


# --- perfect crystal -----------------------------------------------------------------------


@pytest.mark.parametrize("wall_rows_above", [4, 0])
def test_perfect_crystal_has_no_defects_and_full_order(wall_rows_above):
    scene = zigzag_crystal(wall_rows_above=wall_rows_above)
    r = analyze(scene)
    assert r.p_d == 0.0
    assert r.n_defects == 0
    assert r.p_d_bulk == 0.0
    assert np.all(r.coordination[r.counted] == 6)
    assert r.psi6_global > 0.99
    assert r.psi6_global == pytest.approx(1.0, abs=1e-12)
    assert r.n_counted == scene.n_mobile - scene.top_row.sum()


@pytest.mark.parametrize("wall_rows_above", [4, 0])
def test_surface_rule_excludes_exactly_the_top_row(wall_rows_above):
    # 4: walls rise above the pile (the open top is reached through long hull edges);
    # 0: the top row is flush with the wall tops (it is on the convex hull).
    scene = zigzag_crystal(wall_rows_above=wall_rows_above)
    r = analyze(scene)
    assert r.n_surface == scene.top_row.sum()
    np.testing.assert_array_equal(r.surface[: scene.n_mobile], scene.top_row)
    assert not r.surface[scene.n_mobile :].any()


def test_top_row_alone_is_surface_for_several_sizes():
    for m, rows in [(5, 3), (8, 14), (20, 6)]:
        scene = zigzag_crystal(m=m, rows=rows)
        r = analyze(scene)
        assert r.p_d == 0.0, (m, rows)
        np.testing.assert_array_equal(r.surface[: scene.n_mobile], scene.top_row)


# --- vacancies ---------------------------------------------------------------------------


@pytest.mark.parametrize("seed", range(8))
def test_bulk_vacancy_gives_exactly_six_defects(seed):
    base = zigzag_crystal(m=12, rows=10)
    v = centre_element(base)
    rim_pos = base.pos[lattice_neighbours(base, v)]
    scene = remove_elements(base, [v])
    # A tiny perturbation (1e-6 a) breaks the hexagon's cocircular degeneracy differently for
    # each seed, so scipy picks different diagonals; the count must not care.
    if seed:
        scene = jitter(scene, 1e-6 * A, seed)
    r = analyze(scene)
    defects = np.nonzero(r.defect)[0]
    assert r.n_defects == 6
    np.testing.assert_allclose(
        np.sort(scene.pos[defects], axis=0), np.sort(rim_pos, axis=0), atol=1e-5
    )
    assert np.all(r.coordination[defects] == 5)
    # the hole is an interior void, not free surface
    assert r.n_surface == base.top_row.sum()
    assert r.p_d == pytest.approx(6 / r.n_counted)


@pytest.mark.parametrize("seed", range(1, 7))
def test_raw_delaunay_around_a_vacancy_conserves_bond_ends_but_not_defects(seed):
    # Without the cut, the 3 diagonals of the hexagon give back 6 bond-ends to the 6 rim
    # elements that lost one each: the rim's coordination sums to 36 for every triangulation,
    # while the defect count (3, 4 or 6) depends on the triangulation. Why the cut exists.
    base = zigzag_crystal(m=12, rows=10)
    v = centre_element(base)
    scene = jitter(remove_elements(base, [v]), 1e-6 * A, seed)
    rim = [
        int(np.argmin(np.linalg.norm(scene.pos - p, axis=1)))
        for p in base.pos[lattice_neighbours(base, v)]
    ]
    raw = delaunay_neighbors(scene.pos, R_G, bond_factor=1e9).coordination[rim]
    assert raw.sum() == 36
    assert np.count_nonzero(raw != 6) in (3, 4, 6)
    cut = delaunay_neighbors(scene.pos, R_G).coordination[rim]
    np.testing.assert_array_equal(cut, 5)


def test_vacancy_under_the_top_row_is_not_surface():
    base = zigzag_crystal(m=12, rows=10)
    top = base.row.max()
    below = np.nonzero(base.row == top - 1)[0]
    v = int(below[len(below) // 2])
    rim = lattice_neighbours(base, v)
    scene = remove_elements(base, [v])
    r = analyze(scene)
    # surface unchanged (top row still bonded across the vacancy's top); the two rim elements
    # in the top row are surface, the other four are counted defects
    assert r.n_surface == base.top_row.sum()
    assert r.n_defects == np.count_nonzero(base.row[rim] != top) == 4


def test_surface_vacancy_exposes_the_element_below():
    base = zigzag_crystal(m=12, rows=10)
    top_idx = np.nonzero(base.top_row)[0]
    v = int(top_idx[len(top_idx) // 2])
    scene = remove_elements(base, [v])
    r = analyze(scene)
    # the gap in the top row (1.6 > 1.2) opens the pocket: the two row-below elements under it
    # become surface too; nothing else changes
    assert r.n_surface == base.top_row.sum() - 1 + 2
    assert r.n_defects == 0


_PROP_BASE = zigzag_crystal(m=10, rows=9)


@settings(max_examples=40, deadline=None)
@given(st.lists(st.integers(0, _PROP_BASE.n_mobile - 1), min_size=1, max_size=3, unique=True))
def test_defects_are_exactly_the_occupied_sites_next_to_vacancies(vac):
    # property: for vacancies below the top row, the defects are the mobile, non-surface
    # lattice neighbours of the vacancy set (every edge across a hole is >= sqrt(3) a: cut)
    base = _PROP_BASE
    vac = [v for v in vac if base.row[v] < base.row.max()]
    if not vac:
        return
    rim = set()
    for v in vac:
        rim.update(int(k) for k in lattice_neighbours(base, v))
    rim -= set(vac)
    rim_pos = base.pos[sorted(k for k in rim if not base.top_row[k])]
    r = analyze(remove_elements(base, vac))
    scene_pos = remove_elements(base, vac).pos
    assert r.n_surface == base.top_row.sum()
    np.testing.assert_allclose(
        np.sort(scene_pos[r.defect], axis=0), np.sort(rim_pos, axis=0), atol=1e-9
    )


# --- noise and disorder ------------------------------------------------------------------


@pytest.mark.parametrize("seed", range(5))
def test_jittered_crystal_still_has_no_defects(seed):
    base = zigzag_crystal(m=14, rows=12)
    scene = jitter(base, 0.01 * A, seed)
    r = analyze(scene)
    assert r.p_d == 0.0
    np.testing.assert_array_equal(r.surface[: scene.n_mobile], base.top_row)
    assert r.psi6_global > 0.99


@pytest.mark.parametrize("seed", range(3))
def test_random_pile_is_mostly_defective(seed):
    scene = random_pile(seed=seed)
    r = analyze(scene)
    assert r.p_d > 0.2
    assert r.psi6_global < 0.3
    # the surface rule takes a rough top layer, not a flood into the pile
    assert 0 < r.n_surface < 0.15 * scene.n_mobile


def test_rotation_and_translation_do_not_change_the_analysis():
    scene = jitter(zigzag_crystal(m=10, rows=8), 0.01 * A, 3)
    ref = analyze(scene)
    alpha = 0.37
    rot = np.array([[np.cos(alpha), -np.sin(alpha)], [np.sin(alpha), np.cos(alpha)]])
    moved = scene.pos @ rot.T + np.array([5.0, -2.0])
    r = analyze_structure(moved, scene.grain_of, scene.grain_start, R_G)
    np.testing.assert_array_equal(r.coordination, ref.coordination)
    np.testing.assert_array_equal(r.surface, ref.surface)
    assert r.p_d == ref.p_d
    # psi6 turns by 6 alpha; its modulus is unchanged
    np.testing.assert_allclose(r.psi6, ref.psi6 * np.exp(6j * alpha), atol=1e-12)


# --- real box linings --------------------------------------------------------------------


@pytest.mark.parametrize(
    "kw",
    [{}, {"lid": True}, {"smooth": True}, {"box_h": 20 * H + 0.3}],
    ids=["open", "lid", "smooth-floor", "walls-flush"],
)
def test_engine_lining_counts_only_the_wall_layer(kw):
    # Straight side columns at spacing a are incommensurate with horizontal rows: elements
    # next to them are defects for p_d (paper definition), never for p_d_bulk; and a closed
    # lid (area rule) or a smooth floor (planes) does not change the surface.
    scene = column_box(**kw)
    r = analyze(scene)
    assert r.p_d_bulk == 0.0
    assert r.n_bulk > 0.7 * r.n_counted
    assert r.p_d > 0.0
    assert np.all(r.wall_layer[r.defect])
    np.testing.assert_array_equal(r.surface[: scene.n_mobile], scene.top_row)


def test_lid_void_is_surface_only_by_the_area_rule():
    scene = column_box(lid=True)
    assert analyze(scene).n_surface == scene.top_row.sum()
    # with the area rule off, the void under the lid counts as an interior hole
    assert analyze(scene, max_hole_cells=np.inf).n_surface == 0


# --- psi6 and p_d as functions -----------------------------------------------------------


def test_psi6_per_element_of_perfect_crystal_is_one():
    scene = zigzag_crystal()
    graph = delaunay_neighbors(scene.pos, R_G)
    per, glob = psi6(scene.pos, graph)
    full = graph.coordination == 6
    np.testing.assert_allclose(per[full], 1.0, atol=1e-12)
    assert glob == pytest.approx(abs(per.mean()))


def test_p_d_function():
    coord = np.array([6, 6, 5, 7, 6, 4])
    counted = np.array([True, True, True, True, False, False])
    assert p_d(coord, counted) == 0.5
    assert np.isnan(p_d(coord, np.zeros(6, bool)))


# --- grain axes --------------------------------------------------------------------------


def dimers(angles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Dimers of spacing a with axis angles ``angles`` [rad], one per grain, far apart."""
    n = angles.size
    com = np.stack([np.arange(n) * 3.0, np.zeros(n)], axis=1)
    half = 0.5 * A * np.stack([np.cos(angles), np.sin(angles)], axis=1)
    pos = np.stack([com - half, com + half], axis=1).reshape(-1, 2)
    return pos, np.arange(0, 2 * n + 1, 2)


def test_axis_order_aligned_dimers():
    pos, gs = dimers(np.zeros(50))
    o = axis_order(pos, gs)
    assert o.s == pytest.approx(1.0, abs=1e-12)
    assert o.lattice_aligned_fraction == 1.0
    assert o.n_axes == 50
    # head and tail are the same axis: pi flips change nothing
    pos, gs = dimers(np.where(np.arange(50) % 2, np.pi, 0.0))
    assert axis_order(pos, gs).s == pytest.approx(1.0, abs=1e-12)


def test_axis_order_random_dimers():
    n = 4000
    angles = np.random.default_rng(1).uniform(0.0, 2 * np.pi, n)
    pos, gs = dimers(angles)
    o = axis_order(pos, gs, tol_deg=5.0)
    assert o.s < 5.0 / np.sqrt(n)  # |<exp(2i phi)>| ~ 1/sqrt(n) for random axes
    # 3 directions x 2 x 5 degrees over 180 degrees
    assert o.lattice_aligned_fraction == pytest.approx(30.0 / 180.0, abs=0.03)
    np.testing.assert_allclose(grain_axes(pos, gs), np.mod(angles, np.pi), atol=1e-12)


def test_dimers_on_the_lattice_have_positional_but_no_axis_order():
    # the paper's dimers: P_d = 0 and every axis on a lattice line, but the three lattice lines
    # equally used, so the nematic order is small
    scene = dimer_tiling(zigzag_crystal(m=20, rows=16), seed=2)
    r = analyze(scene)
    assert r.p_d == 0.0
    assert r.lattice_aligned_fraction == 1.0
    assert r.n_axes > 100
    assert r.axis_order_s < 0.2


def test_monomers_have_no_axes():
    r = analyze(zigzag_crystal())
    assert r.n_axes == 0
    assert np.isnan(r.axis_order_s)
    assert np.isnan(r.lattice_aligned_fraction)


# --- contract ----------------------------------------------------------------------------


def test_result_is_frozen_and_read_only():
    r = analyze(zigzag_crystal(m=6, rows=4))
    with pytest.raises(AttributeError):
        r.p_d = 1.0
    with pytest.raises(ValueError):
        r.coordination[0] = 3
    assert set(r.scalars()) == set(STRUCTURE_ATTRS)
    n = r.coordination.shape[0]
    assert r.psi6.shape == r.surface.shape == r.counted.shape == (n,)
    assert r.psi6.dtype == np.complex128
    assert r.bonds.shape[1] == 2


def test_inconsistent_grain_arrays_are_refused():
    scene = zigzag_crystal(m=6, rows=4)
    bad = scene.grain_of.copy()
    bad[0] = -1
    with pytest.raises(ValueError, match="grain_of"):
        analyze_structure(scene.pos, bad, scene.grain_start, R_G)


def test_import_is_light():
    """The analysis and the pictures load no plotting or cluster stack. They do load the engine
    (and so numba): the Delaunay and free-surface rules live in ``engine.surface`` since the
    tilt's surface detector uses them too (one definition of "surface"), and every command that
    analyses a packing has made or read it with the engine anyway."""
    code = textwrap.dedent(
        """
        import sys
        import workflows.analysis.structure, workflows.plots.pictures
        heavy = [m for m in ("matplotlib", "dask", "distributed", "xarray") if m in sys.modules]
        assert not heavy, heavy
        assert "engine.surface" in sys.modules  # the shared rule, not a copy
        """
    )
    subprocess.run([sys.executable, "-c", code], check=True)
