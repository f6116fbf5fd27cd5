"""Packing pictures (workflows.pictures): artists drawn, axes returned, PNG written."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest
from structure_scenes import R_G, dimer_tiling, remove_elements, zigzag_crystal

from workflows.analysis.structure import analyze_structure
from workflows.plots.pictures import (
    draw_delaunay,
    draw_packing,
    grain_bond_segments,
    packing_figure,
)


@pytest.fixture(scope="module")
def dimer_scene():
    # a dimer packing with one vacancy, as in the paper's Fig. 2(c, d)
    base = zigzag_crystal(m=14, rows=12)
    holed = remove_elements(
        base,
        [
            int(
                np.argmin(
                    np.abs(base.pos[: base.n_mobile, 0] - 5.6)
                    + np.abs(base.pos[: base.n_mobile, 1] - 5.5)
                )
            )
        ],
    )
    return dimer_tiling(holed, seed=4)


@pytest.fixture(scope="module")
def result(dimer_scene):
    s = dimer_scene
    return analyze_structure(s.pos, s.grain_of, s.grain_start, R_G)


def collection(ax, label: str):
    found = [c for c in ax.collections if c.get_label() == label]
    assert len(found) == 1, [c.get_label() for c in ax.collections]
    return found[0]


def test_grain_bond_segments_join_consecutive_elements_of_each_grain(dimer_scene):
    s = dimer_scene
    seg = grain_bond_segments(s.pos, s.grain_start)
    n_grain = s.grain_start.size - 1
    assert seg.shape == (s.n_mobile - n_grain, 2, 2)
    np.testing.assert_allclose(np.linalg.norm(seg[:, 1] - seg[:, 0], axis=1), 2 * R_G)


def test_draw_packing_artists(dimer_scene):
    s = dimer_scene
    ax = draw_packing(s.pos, s.grain_of, s.grain_start, R_G, s.n_mobile)
    n_wall = s.pos.shape[0] - s.n_mobile
    n_grain = s.grain_start.size - 1
    assert len(collection(ax, "elements").get_paths()) == s.n_mobile
    assert len(collection(ax, "walls").get_paths()) == n_wall
    assert len(collection(ax, "grain bonds").get_segments()) == s.n_mobile - n_grain
    assert ax.get_aspect() == 1.0


def test_draw_packing_uses_the_given_axes_and_checks_n_mobile(dimer_scene):
    from matplotlib.figure import Figure

    s = dimer_scene
    ax = Figure().add_subplot()
    assert draw_packing(s.pos, s.grain_of, s.grain_start, R_G, ax=ax, show_walls=False) is ax
    assert [c.get_label() for c in ax.collections] == ["elements", "grain bonds"]
    with pytest.raises(ValueError, match="n_mobile"):
        draw_packing(s.pos, s.grain_of, s.grain_start, R_G, s.n_mobile + 1)


def test_draw_delaunay_artists(dimer_scene, result):
    s = dimer_scene
    ax = draw_delaunay(s.pos, result)
    assert len(collection(ax, "bonds").get_segments()) == result.bonds.shape[0]
    assert len(collection(ax, "defects").get_offsets()) == result.n_defects == 6
    assert len(collection(ax, "surface").get_offsets()) == result.n_surface > 0
    assert len(collection(ax, "wall sites").get_offsets()) == s.pos.shape[0] - s.n_mobile
    ax = draw_delaunay(s.pos, result, show_walls=False)
    mobile_bonds = np.count_nonzero((result.bonds < s.n_mobile).all(axis=1))
    assert len(collection(ax, "bonds").get_segments()) == mobile_bonds


def test_draw_delaunay_refuses_a_mismatched_result(dimer_scene, result):
    with pytest.raises(ValueError, match="elements"):
        draw_delaunay(dimer_scene.pos[:-1], result)


def test_packing_figure_writes_a_png(dimer_scene, result, tmp_path):
    s = dimer_scene
    fig = packing_figure(s.pos, s.grain_of, s.grain_start, result, R_G, title="dimers")
    assert len(fig.axes) == 2
    path = tmp_path / "packing.png"
    fig.savefig(path, dpi=80)
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    assert len(data) > 10_000


def test_drawing_needs_no_pyplot_and_no_screen(tmp_path):
    code = textwrap.dedent(
        f"""
        import sys
        import numpy as np
        from workflows.plots.pictures import draw_packing
        pos = np.array([[0.0, 0.0], [0.8, 0.0], [0.4, 0.7]])
        ax = draw_packing(pos, np.array([0, 0, -1]), np.array([0, 2]), {R_G})
        ax.figure.savefig({str(tmp_path / "t.png")!r})
        assert "matplotlib.pyplot" not in sys.modules
        """
    )
    # no display and no backend preference: a bare Figure renders with Agg regardless
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "MPLBACKEND")}
    subprocess.run([sys.executable, "-c", code], check=True, env=env)


def test_packing_figure_has_axes_units_and_a_legend_of_its_markers(dimer_scene, result):
    s = dimer_scene
    fig = packing_figure(s.pos, s.grain_of, s.grain_start, result, R_G, title="aspect = 2")
    left, right = fig.axes
    for ax in (left, right):
        assert (ax.get_xlabel(), ax.get_ylabel()) == ("x [length]", "y [length]")
    legend = right.get_legend()
    assert legend is not None
    labels = [t.get_text() for t in legend.get_texts()]
    # the vacancy's six neighbours are 5-fold; surface and walls are drawn too
    assert labels == ["defect: 5 neighbours", "surface (not counted)", "wall sites"]
    assert "P_d = " in right.get_title() and " %" in right.get_title()
    assert fig.get_suptitle() == "aspect = 2"


def test_case_text_names_the_selected_axes():
    import xarray as xr

    from workflows.plots.figures import case_text

    ds = xr.Dataset({"theta_s": (("aspect", "preparation", "seed"), np.zeros((1, 1, 2)))},
                    coords={"aspect": [2], "preparation": ["lattice"], "seed": [0, 1]})
    assert case_text(ds) == "aspect ratio = 2, preparation = lattice"
    # a selection by value leaves scalar coordinates (archive.query.select)
    assert case_text(ds.isel(seed=1).squeeze("aspect")) == (
        "aspect ratio = 2, preparation = lattice, seed = 1")
