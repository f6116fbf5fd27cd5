"""Figures: Θs phase diagram (seed mean with spread) and Θs against one axis, PNG and PDF."""

from __future__ import annotations

import matplotlib
import numpy as np
import pytest
import xarray as xr

from workflows.plots import figures as plots

matplotlib.use("Agg")


@pytest.fixture
def ds() -> xr.Dataset:
    k = np.array([10.0, 20.0, 40.0])
    prep = ["drop", "lattice"]
    y = np.zeros((3, 2, 4))
    y += np.array([20.0, 25.0, 30.0])[:, None, None] + np.array([0.0, 10.0])[None, :, None]
    y += np.array([-1.0, 1.0, -1.0, 1.0])  # std over the 4 seeds = 2/sqrt(3)
    y[2, 1, :] = np.nan  # every seed failed
    return xr.Dataset({"theta_s": (("k_g", "preparation", "seed"), y, {"units": "degree"})},
                      coords={"k_g": ("k_g", k, {"units": "1/time^2"}), "preparation": prep,
                              "seed": np.arange(4)})


def test_phase_diagram_shows_mean_and_spread(ds, tmp_path):
    ax = plots.phase_diagram(ds, "preparation", "k_g")
    img = ax.images[0].get_array()
    assert img.shape == (3, 2)
    np.testing.assert_allclose(img[:2].filled(np.nan), [[20.0, 30.0], [25.0, 35.0]])
    assert img.mask[2, 1]
    texts = [t.get_text() for t in ax.texts]
    assert f"20\n±{2 / np.sqrt(3):.2g}\nn=4" in texts
    assert "n=0" in texts  # the failed cell
    assert [t.get_text() for t in ax.get_xticklabels()] == ["drop", "lattice"]
    assert [t.get_text() for t in ax.get_yticklabels()] == ["10", "20", "40"]
    assert ax.get_ylabel() == "k_g [1/time^2]"
    for ext, magic in ((".png", b"\x89PNG"), (".pdf", b"%PDF")):
        out = plots.save(plots.phase_diagram(ds, "preparation", "k_g"), tmp_path / f"p{ext}")
        assert out.read_bytes()[:4] == magic


def test_against_axis_error_bars(ds, tmp_path):
    ax = plots.against_axis(ds, "k_g", hue="preparation")
    lines = [c.lines[0] for c in ax.containers]  # the data line of each errorbar
    np.testing.assert_allclose(lines[0].get_ydata(), [20.0, 25.0, 30.0])
    np.testing.assert_allclose(lines[0].get_xdata(), [10.0, 20.0, 40.0])
    assert np.isnan(lines[1].get_ydata()[2])
    assert ax.get_legend() is not None
    cat = plots.against_axis(ds.sel(k_g=10.0), "preparation")
    assert [t.get_text() for t in cat.get_xticklabels()] == ["drop", "lattice"]
    assert plots.save(cat, tmp_path / "l.pdf").read_bytes()[:4] == b"%PDF"


def test_reference_values_are_stars_at_their_x(ds):
    ax = plots.against_axis(ds, "k_g", hue="preparation", reference={10.0: 27.0, 40.0: 16.0,
                                                                     99.0: 1.0})
    stars = [ln for ln in ax.lines if ln.get_label() == "paper"]
    assert len(stars) == 1
    np.testing.assert_allclose(stars[0].get_xdata(), [10.0, 40.0])  # 99 is not on the axis
    np.testing.assert_allclose(stars[0].get_ydata(), [27.0, 16.0])
    assert "paper" in [t.get_text() for t in ax.get_legend().get_texts()]


def test_reference_values_of_the_hue_are_lines_across(ds):
    """Keyed by the hue (the paper's value per aspect, against a friction axis): one dashed
    line per hue level in its line's colour, across the drawn x range."""
    ax = plots.against_axis(ds, "k_g", hue="preparation", reference={"lattice": 40.0})
    refs = [ln for ln in ax.lines if ln.get_label() == "paper, preparation = lattice"]
    assert len(refs) == 1
    np.testing.assert_allclose(refs[0].get_xdata(), [10.0, 40.0])
    np.testing.assert_allclose(refs[0].get_ydata(), [40.0, 40.0])
    data = [c.lines[0] for c in ax.containers][1]  # lattice's errorbar line
    assert refs[0].get_color() == data.get_color()
    assert not [ln for ln in ax.lines if ln.get_label() == "paper"]


def test_plot_errors(ds, tmp_path):
    with pytest.raises(plots.PlotError, match="axes preparation are neither drawn nor averaged"):
        plots.against_axis(ds, "k_g")
    with pytest.raises(plots.PlotError, match="axis 'aspect' is not a dimension"):
        plots.phase_diagram(ds, "aspect", "k_g")
    with pytest.raises(plots.PlotError, match="variable 'p_d' is not in the archive"):
        plots.phase_diagram(ds, "preparation", "k_g", var="p_d")
    with pytest.raises(plots.PlotError, match=r"allowed extensions: \.png, \.pdf"):
        plots.save(plots.phase_diagram(ds, "preparation", "k_g"), tmp_path / "x.svg")


def test_functions_draw_into_a_given_axes(ds):
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(1, 2)
    assert plots.phase_diagram(ds, "preparation", "k_g", ax=a) is a
    assert plots.against_axis(ds.sel(preparation="drop"), "k_g", ax=b) is b
    plt.close(fig)


@pytest.fixture
def table1() -> xr.Dataset:
    """Θs and P_d (a fraction) against aspect 1, 2, 3 with two seeds, units as the archive's."""
    th = np.array([[26.0, 28.0], [39.0, 41.0], [15.0, 17.0]])
    pd = np.array([[0.0, 0.02], [0.03, 0.05], [0.30, 0.32]])
    return xr.Dataset(
        {"theta_s": (("aspect", "seed"), th, {"units": "degree",
                                               "long_name": "maximum angle of stability"}),
         "p_d": (("aspect", "seed"), pd, {"units": "1", "long_name": "fraction of defects"}),
         "where_x": (("aspect", "seed"), th, {"units": "1", "units_model": "length",
                                               "long_name": "mean x of the displaced elements"})},
        coords={"aspect": ("aspect", np.array([1, 2, 3]), {"units": "1"}),
                "seed": np.arange(2)})


def test_labels_have_symbols_and_units(table1, ds):
    ax = plots.against_axis(table1, "aspect", var="theta_s")
    assert ax.get_ylabel() == "Θs [°]"
    assert ax.get_xlabel() == "aspect ratio"
    assert ax.get_title().startswith("Θs")
    ax = plots.against_axis(table1, "aspect", var="where_x")  # no entry: long name [model unit]
    assert ax.get_ylabel() == "mean x of the displaced elements [length]"
    ax = plots.phase_diagram(ds, "preparation", "k_g")
    assert ax.figure.axes[-1].get_ylabel().startswith("Θs [°]")  # the colour bar


def test_fractions_are_drawn_in_percent(table1):
    ax = plots.against_axis(table1, "aspect", var="p_d", reference={1: 0.0, 2: 0.03, 3: 0.30})
    assert ax.get_ylabel() == "P_d [%]"
    np.testing.assert_allclose(ax.containers[0].lines[0].get_ydata(), [1.0, 4.0, 31.0])
    stars = next(ln for ln in ax.lines if ln.get_label() == "paper")
    np.testing.assert_allclose(stars.get_ydata(), [0.0, 3.0, 30.0])


@pytest.mark.parametrize("dtype", [np.int64, np.float64])
def test_integer_axis_has_integer_ticks(table1, dtype):
    t = table1.assign_coords(aspect=table1.aspect.astype(dtype))
    ax = plots.against_axis(t, "aspect")
    ax.figure.canvas.draw()
    ticks = ax.get_xticks()
    np.testing.assert_array_equal(ticks, [1.0, 2.0, 3.0])  # never 1.25
    assert [x.get_text() for x in ax.get_xticklabels()] == ["1", "2", "3"]


def test_a_member_of_a_zipped_axis_is_drawn_along_it_in_order():
    """--x n_elements on a zipped 'size' axis: the points in the axis's order, labelled with the
    member's values (not the zip index)."""
    y = np.array([[30.0, 31.0], [44.0, 45.0], [29.0, 29.5]])
    ds = xr.Dataset({"theta_s": (("size", "seed"), y, {"units": "degree"})},
                    coords={"size": [0, 1, 2], "n_elements": ("size", [705, 243, 2009]),
                            "seed": [0, 1]})
    ax = plots.against_axis(ds, "n_elements")
    line = ax.containers[0].lines[0]
    np.testing.assert_allclose(line.get_xdata(), [0, 1, 2])
    np.testing.assert_allclose(line.get_ydata(), [30.5, 44.5, 29.25])
    assert [t.get_text() for t in ax.get_xticklabels()] == ["705", "243", "2009"]


def test_series_are_offset_monomers_on_top_and_cut_at_tmax():
    # the paper's Fig. 4: monomers +2 offsets, dimers +1, trimers as they are
    t = np.arange(0.0, 100.0)
    v = np.stack([np.sin(t / 5.0) * (4 - a) for a in (1, 2, 3)])
    ds = xr.Dataset({"v_x": (("aspect", "time"), v)}, coords={"aspect": [1, 2, 3], "time": t})
    ax = plots.series(ds, offset=0.2, tmax=50.0)
    lines = ax.get_lines()
    assert [round(float(ln.get_ydata()[0]), 9) for ln in lines] == [0.4, 0.2, 0.0]
    assert ax.get_xlim() == (0.0, 50.0)
    with pytest.raises(plots.PlotError, match="--tmax"):
        plots.series(ds, tmax=-1.0)


def test_creep_figure_draws_every_case_against_its_own_log_time():
    from workflows.plots.creep import creep_figure

    t = 10.0 * 2.0 ** (np.arange(8) / 4)
    lt = np.broadcast_to(t, (2, 3, 2, 8)).copy()
    lt[1, :, :, -1] = np.nan  # a shorter run (NaN-padded in the archive)
    slope = 30.0 - np.log(lt)
    ds = xr.Dataset({"log_time": (("floor", "aspect", "seed", "log_sample"), lt),
                     "log_slope": (("floor", "aspect", "seed", "log_sample"), slope),
                     "log_height": (("floor", "aspect", "seed", "log_sample"), slope / 2),
                     "arrested": (("floor", "aspect", "seed"), np.ones((2, 3, 2)))},
                    coords={"floor": ["rough", "smooth"], "aspect": [1, 2, 3],
                            "seed": [0, 1]})
    fig = creep_figure(ds)
    ax = fig.axes[0]
    lines = [ln for ln in ax.get_lines() if ln.get_linestyle() == "-"]
    assert len(lines) == 4  # 2 floors x 2 seeds
    assert fig.axes[3].get_xscale() == "log"
    with pytest.raises(plots.PlotError, match="log_time"):
        creep_figure(ds.drop_vars("log_time"))
