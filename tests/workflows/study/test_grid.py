"""Grid expansion: lists, ranges, zips and seeds against hand-counted cases."""

from __future__ import annotations

import math

import pytest
from study_helpers import BASE

from workflows.study.errors import StudyErrors
from workflows.study.loader import loads_study


def study(grid: str, extra: str = ""):
    return loads_study(BASE + extra + "\n[grid]\n" + grid)


def values(s, dim):
    return [c.point[dim] for c in s.cases]


def test_no_grid_is_one_case():
    s = study("")
    assert s.n_cases == 1
    assert s.grid.dims == ()
    assert s.cases[0].index == ()


def test_explicit_lists_product_in_file_order_last_fastest():
    s = study("aspect = [1, 2, 3]\ngamma = [1.0, 2.4]")
    assert s.n_cases == 6
    assert s.grid.dims == ("aspect", "gamma")
    assert [(c.point["aspect"], c.point["gamma"]) for c in s.cases] == [
        (1, 1.0), (1, 2.4), (2, 1.0), (2, 2.4), (3, 1.0), (3, 2.4)]
    assert [c.index for c in s.cases][:3] == [(0, 0), (0, 1), (1, 0)]
    assert s.cases[2].params["scene.aspect"] == 2 and s.cases[2].params["model.gamma"] == 1.0


def test_linear_range_by_num_includes_both_ends():
    s = study("k_g = {start = 10, stop = 40, num = 4}")
    assert values(s, "k_g") == [10.0, 20.0, 30.0, 40.0]
    assert all(isinstance(v, float) for v in values(s, "k_g"))


def test_linear_range_by_step_is_rounded_and_inclusive():
    s = study("gamma_s = {start = 0.1, stop = 0.7, step = 0.2}")
    # 0.1 + 3 * 0.2 = 0.7000000000000001 in binary; the case runs with the rounded 0.7
    assert values(s, "gamma_s") == [0.1, 0.3, 0.5, 0.7]


def test_log_range():
    s = study('dt = {start = 1e-3, stop = 1e-2, num = 3, scale = "log"}')
    got = values(s, "dt")
    assert len(got) == 3
    assert got[0] == 1e-3 and got[2] == 1e-2
    assert math.isclose(got[1], math.sqrt(1e-5), rel_tol=1e-11)


def test_integer_range_for_an_integer_key():
    s = study("aspect = {start = 1, stop = 3, step = 1}")
    assert values(s, "aspect") == [1, 2, 3]
    assert all(type(v) is int for v in values(s, "aspect"))


def test_seeds_forms():
    assert values(study("seed = 4"), "seed") == [0, 1, 2, 3]
    assert values(study("seed = [7, 3]"), "seed") == [7, 3]
    assert values(study("seed = {start = 100, num = 3}"), "seed") == [100, 101, 102]


def test_zip_group_is_one_dimension():
    s = study("aspect = [1, 2]\n[grid.zip.size]\nradius = [0.4, 0.2]\nwidth = [20.0, 10.0]\n"
              "height = [36.0, 18.0]\n", extra="")
    assert s.grid.dims == ("aspect", "size")
    assert s.n_cases == 4
    pts = [(c.point["aspect"], c.point["size"], c.point["radius"], c.point["width"],
            c.point["height"]) for c in s.cases]
    assert pts == [(1, 0, 0.4, 20.0, 36.0), (1, 1, 0.2, 10.0, 18.0),
                   (2, 0, 0.4, 20.0, 36.0), (2, 1, 0.2, 10.0, 18.0)]
    assert s.cases[1].params["model.radius"] == 0.2
    assert s.cases[1].params["scene.width"] == 10.0


def test_inline_zip_is_one_line():
    # SPEC §1: the paper's literal scene (10 x 18, r_g = 0.2) next to ours, in one line
    s = loads_study(BASE.replace("width = 10.0\nheight = 6.0\n", "") + "\n[grid]\n"
                    "zip.size = {radius = [0.4, 0.2], width = [20.0, 10.0], "
                    "height = [36.0, 18.0]}\n")
    assert s.grid.dims == ("size",)
    assert [(c.params["model.radius"], c.params["scene.width"]) for c in s.cases] == [
        (0.4, 20.0), (0.2, 10.0)]


def test_table1_style_zip_of_shape_and_preparation():
    s = study('seed = 2\n[grid.zip.grain]\naspect = [1, 2, 3]\n'
              'preparation = ["lattice", "lattice", "drop"]\n')
    assert s.grid.dims == ("seed", "grain") and s.n_cases == 6
    assert [c.point["preparation"] for c in s.cases[:3]] == ["lattice", "lattice", "drop"]


def test_hand_counted_mixed_grid():
    # 3 aspects x 2 preparations x 2 zipped (k_g, gamma) pairs x 3 log dts x 5 seeds = 180
    s = study('aspect = [1, 2, 3]\npreparation = ["drop", "lattice"]\n'
              'dt = {start = 2e-3, stop = 8e-3, num = 3, scale = "log"}\nseed = 5\n'
              "[grid.zip.stiff]\nk_g = [20.0, 40.0]\ngamma = [2.4, 3.4]\n")
    assert s.grid.shape == (3, 2, 3, 5, 2)
    assert s.n_cases == 180
    assert len({c.case_id for c in s.cases}) == 180
    # preparation-only parameters: a lattice relaxes at the model's dt, so each lattice case is
    # its own stage (3 x 3 x 5 x 2 = 90); a drop integrates with its own scheme, so the 3 dts
    # share its packing (3 x 5 x 2 = 30 stages)
    assert len(s.stage_ids) == 90 + 30


def test_dotted_and_nested_keys_are_the_same_axis():
    a = study('"model.k_g" = [10.0, 20.0]')
    b = study("model.k_g = [10.0, 20.0]")
    c = study("k_g = [10, 20]")
    ids = [[x.case_id for x in s.cases] for s in (a, b, c)]
    assert ids[0] == ids[1] == ids[2]
    assert a.grid.dims == b.grid.dims == c.grid.dims == ("k_g",)


def test_protocol_and_detector_axes():
    s = study("rate = [0.1, 0.2]\ndisplacement = [0.2, 0.3, 0.5]")
    assert s.grid.dims == ("rate", "displacement")
    assert s.n_cases == 6
    assert s.cases[5].params["protocol.detector.displacement"] == 0.5
    # cases that differ only in the protocol share their preparation
    assert len(s.stage_ids) == 1


def test_seed_axis_shares_nothing_but_protocol_axis_shares_stages():
    s = study("seed = 3\nrate = [0.1, 0.2]")
    assert s.n_cases == 6 and len(s.stage_ids) == 3


def test_short_name_prefers_the_shallowest_key():
    s = study("check_every = [2.0, 5.0]")
    assert s.grid.axes[0].paths == ("scene.check_every",)
    d = study('"protocol.detector.check_every" = [2.0, 5.0]')
    assert d.grid.dims == ("protocol.detector.check_every",)


def test_set_overrides_a_grid_axis_and_a_value():
    s = loads_study(BASE + "\n[grid]\nseed = 2\n", overrides=["grid.seed=[0,1,2]",
                                                              "scene.preparation=drop"])
    assert values(s, "seed") == [0, 1, 2]
    assert s.base["scene.preparation"] == "drop"
    z = loads_study(BASE, overrides=["grid.zip.size.radius=[0.4,0.2]",
                                     "grid.zip.size.width=[20.0,10.0]"])
    assert z.grid.dims == ("size",) and z.n_cases == 2


@pytest.mark.parametrize("grid", ["aspect = [1, 2]\nseed = 3", "seed = {start = 5, num = 2}"])
def test_grid_size_is_product_of_axis_lengths(grid):
    s = study(grid)
    assert s.n_cases == math.prod(a.size for a in s.grid.axes)


def test_range_values_reach_the_identity_rounded():
    a = study("gamma_s = {start = 0.1, stop = 0.7, step = 0.2}")
    b = study("gamma_s = [0.1, 0.3, 0.5, 0.7]")
    assert [c.case_id for c in a.cases] == [c.case_id for c in b.cases]


def test_duplicate_range_values_are_refused():
    with pytest.raises(StudyErrors, match="distinct"):
        study("gamma = {start = 1, stop = 1, num = 3}")


def test_spec_settings_typed_by_protocol():
    """``CaseSpec.settings_as`` gives the settings as the class the protocol check found and
    refuses another protocol's class (a programming error, not a user's)."""
    from study_helpers import DATA

    import engine
    from workflows.study.loader import load_study

    spec = load_study(str(DATA / "tiny.toml")).cases[0].spec
    assert isinstance(spec.settings_as(engine.TiltSettings), engine.TiltSettings)
    with pytest.raises(TypeError, match="'tilt' case has TiltSettings, not CollapseSettings"):
        spec.settings_as(engine.CollapseSettings)
