"""Every validation error path of a study file, with its message.

One format for all: ``file: key = value — allowed: …`` (style §5.3); ``repose validate``
prints every problem and exits non-zero.
"""

from __future__ import annotations

import pytest
from study_helpers import BASE, TILT_SETTINGS, TINY, repose_cli, write_study

from workflows.study.errors import StudyError, StudyErrors
from workflows.study.loader import load_study, loads_study


def problems(text: str, overrides: tuple[str, ...] = ()) -> list[str]:
    with pytest.raises(StudyErrors) as info:
        loads_study(text, file="s.toml", overrides=overrides)
    errs = info.value.errors
    assert errs and all(isinstance(e, StudyError) for e in errs)
    return [str(e) for e in errs]


def one(text: str, overrides: tuple[str, ...] = ()) -> str:
    got = problems(text, overrides)
    assert len(got) == 1, got
    return got[0]


def test_message_format_names_file_key_value_allowed():
    e = StudyError("a.toml", "model.k_g", -5.0, "(0, inf)")
    assert str(e) == "a.toml: model.k_g = -5.0 — allowed: (0, inf)"
    assert str(StudyError("a.toml", "scene.floor", "wet", 'one of "rough"')) == \
        'a.toml: scene.floor = "wet" — allowed: one of "rough"'


# ----------------------------------------------------------------- file and tables
def test_unreadable_file(tmp_path):
    with pytest.raises(StudyErrors) as info:
        load_study(tmp_path / "nope.toml")
    msg = str(info.value)
    assert msg.startswith(f"{tmp_path / 'nope.toml'}: (file) = (missing) — allowed: a readable")


def test_toml_syntax_error():
    assert one("[study\nname = 1").startswith("s.toml: (syntax) = (missing) — allowed: valid TOML")


def test_bad_set_override():
    assert "allowed: KEY=VALUE" in one(BASE, ("model.k_g",))


def test_unknown_table_with_suggestion():
    assert one(BASE + "[modle]\nk_g = 1.0\n") == (
        "s.toml: modle = {k_g = 1.0} — allowed: the tables [study], [scene], [model], "
        "[protocol], [outputs], [grid] (did you mean [model]?)")


def test_table_that_is_not_a_table():
    assert "s.toml: outputs = 3 — allowed: a table [outputs]" in problems("outputs = 3\n" + BASE)


def test_missing_or_unknown_protocol():
    assert one('[study]\nname = "x"\n') == (
        's.toml: study.protocol = (missing) — allowed: one of "tilt", "collapse", "prepare"')
    assert "study.protocol = \"pour\"" in one('[study]\nname = "x"\nprotocol = "pour"\n')


def test_missing_name_and_bad_name():
    assert one(BASE.replace('name = "t"', "")) == \
        "s.toml: study.name = (missing) — allowed: a string"
    assert one(BASE.replace('name = "t"', 'name = "a b/c"')) == (
        "s.toml: study.name = \"a b/c\" — allowed: letters, digits, '_', '-', '.' "
        "(it names files)")


# -------------------------------------------------------------------- keys and types
def test_unknown_key_lists_the_table_keys_with_a_suggestion():
    msg = one(BASE + "[model]\ngama = 2.0\n")
    assert msg.startswith("s.toml: model.gama = 2.0 — allowed: the [model] keys k_g, gamma,")
    assert msg.endswith("(did you mean 'gamma'?)")


def test_protocol_prepare_has_no_protocol_keys():
    text = BASE.replace('"tilt"', '"prepare"').replace(TILT_SETTINGS, "rate = 0.2")
    assert one(text) == \
        "s.toml: protocol.rate = 0.2 — allowed: no keys for protocol 'prepare'"


@pytest.mark.parametrize(("override", "expected"), [
    ('model.k_g="20"', 's.toml: model.k_g = "20" — allowed: a number'),
    ("model.k_g=true", "s.toml: model.k_g = true — allowed: a number"),
    ("scene.n_elements=40.0", "s.toml: scene.n_elements = 40.0 — allowed: an integer"),
    ("model.newton3=1", "s.toml: model.newton3 = 1 — allowed: true/false"),
    ("scene.floor=wet", 's.toml: scene.floor = "wet" — allowed: one of "rough", "smooth"'),
    ("model.integrator=rk4", 's.toml: model.integrator = "rk4" — allowed: one of "euler", '
                             '"verlet"'),
    ("outputs.variables=[1]", "s.toml: outputs.variables = [1] — allowed: a list of strings"),
])
def test_wrong_types(override, expected):
    assert one(BASE, (override,)) == expected


def test_list_of_numbers_type():
    text = BASE.replace('"tilt"', '"collapse"').replace(TILT_SETTINGS, 'windows = ["a"]')
    assert one(text) == 's.toml: protocol.windows = ["a"] — allowed: a list of numbers'


# ---------------------------------------------------------------------- value ranges
def test_negative_stiffness():
    assert one(BASE + "[model]\nk_g = -5\n") == "s.toml: model.k_g = -5.0 — allowed: [1e-12, 1e+12]"


def test_out_of_range_values_in_every_table_are_all_reported():
    text = BASE.replace(TILT_SETTINGS, "rate = -1.0\nmax_angle = 100.0") + (
        "[model]\ngamma = -1.0\ndt = 0.0\n[protocol.detector]\nmin_fraction = 2.0\n")
    text = text.replace("n_elements = 40", "n_elements = 0\nfeed_rate = 0.0")
    got = problems(text)
    assert got == [
        "s.toml: scene.n_elements = 0 — allowed: an integer >= 1",  # not also "<= 108":
        "s.toml: scene.feed_rate = 0.0 — allowed: [1e-12, 1e+12]",
        "s.toml: model.gamma = -1.0 — allowed: [0, 1e+12]",
        "s.toml: model.dt = 0.0 — allowed: [1e-12, 1e+12]",
        "s.toml: protocol.rate = -1.0 — allowed: [1e-12, 1e+12]",
        "s.toml: protocol.max_angle = 100.0 — allowed: (0, 90]",
        "s.toml: protocol.detector.min_fraction = 2.0 — allowed: (0, 1]",
    ]  # combinations are judged once each key is acceptable alone


def test_workflow_owned_keys():
    assert one(BASE.replace("n_elements = 40", "n_elements = 40\naspect = 0")) == \
        "s.toml: scene.aspect = 0 — allowed: an integer >= 1 (elements per grain)"
    assert one(BASE.replace("n_elements = 40", "n_elements = 40\nspacing = -0.8")) == \
        "s.toml: scene.spacing = -0.8 — allowed: [1e-12, 1e+12]"
    assert one(BASE.replace("n_elements = 40", "n_elements = 40\nseed = -1")) == \
        "s.toml: scene.seed = -1 — allowed: an integer >= 0"


def test_combination_refused_by_the_engine_names_the_key_it_blames():
    text = BASE.replace('"tilt"', '"collapse"').replace(
        TILT_SETTINGS, "duration = 40.0\nwindows = [10.0, 50.0]")
    assert one(text) == "s.toml: protocol.windows = [10.0, 50.0] — allowed: times in [0, " \
                        "duration)"
    box = BASE.replace("width = 10.0", "width = 10.0\ninner_width = 12.0")
    assert one(box) == ("s.toml: scene.inner_width = 12.0 — allowed: [1e-12, width = 10], "
                        "or None")


def test_step_beyond_the_stability_limit():
    msg = one(BASE + "[model]\ndt = 0.2\n")
    assert msg.startswith("s.toml: model.dt = 0.2 — allowed: dt < 0.089")
    assert "stability limit of integrator 'euler' for k_g = 20" in msg


def test_overdamped_dynamics_has_its_own_limit_and_refuses_coulomb_plates():
    msg = one(BASE + '[model]\ndynamics = "overdamped"\ndt = 0.2\n')
    assert msg.startswith("s.toml: model.dt = 0.2 — allowed: dt < 0.121")
    assert "stability limit of the overdamped dynamics for k_g = 20" in msg
    msg = one(BASE + '[model]\ndynamics = "overdamped"\nplate_friction = "coulomb"\n')
    assert msg.startswith('s.toml: model.dynamics = "overdamped" — allowed: \'inertial\' with '
                          "plate_friction = 'coulomb'")
    assert one(BASE + '[model]\ndynamics = "brownian"\n') == (
        's.toml: model.dynamics = "brownian" — allowed: one of "inertial", "overdamped"')


def test_static_friction_needs_the_euler_dynamics():
    msg = one(BASE + '[model]\nmu = 0.3\nintegrator = "verlet"\ndt = 0.005\n')
    assert msg.startswith('s.toml: model.integrator = "verlet" — allowed: \'euler\' with static '
                          "friction")
    msg = one(BASE + '[model]\nplate_friction = "stick"\nmu_p = 0.2\ndynamics = "overdamped"\n')
    assert msg.startswith('s.toml: model.dynamics = "overdamped" — allowed: \'inertial\' with '
                          "static friction")
    drop_verlet = ('scene.preparation="drop"', 'scene.prep_integrator="verlet"')
    msg = one(BASE + '[model]\nmu = 0.3\n', drop_verlet)
    assert msg.startswith('s.toml: scene.prep_integrator = "verlet" — allowed: \'euler\' or '
                          "'model' with static friction")
    # the frictionless model takes them all
    assert loads_study(BASE + '[model]\nmu = 0.0\n', file="s.toml", overrides=drop_verlet).cases


def test_step_beyond_the_limit_for_some_cases_of_the_grid():
    msg = one(BASE + "[model]\ndt = 0.05\n[grid]\nk_g = [20.0, 200.0]\nseed = 3\n")
    assert msg.startswith("s.toml: model.dt = 0.05 — allowed: dt < 0.045")
    assert "for k_g = 200" in msg
    assert msg.endswith("(in 3 of 6 cases, e.g. k_g = 200.0, seed = 0)")


def test_varied_step_is_reported_on_its_grid_key():
    msg = one(BASE + "[grid]\ndt = [0.01, 0.2]\n")
    assert msg.startswith("s.toml: grid.dt = 0.2 — allowed: dt < 0.089")
    assert msg.endswith("(in 1 of 2 cases, e.g. dt = 0.2)")


def test_aspect_ratio_that_does_not_fit_the_box():
    msg = one(BASE + "[grid]\naspect = [1, 12]\n")
    assert msg == (
        "s.toml: grid.aspect = 12 — allowed: a grain that fits between the walls: length "
        "(n-1) spacing + 2 r_g <= width - 2 r_g = 9.2, i.e. at most 11 elements here (box "
        "width 10, r_g = 0.4, spacing = 0.8) (in 1 of 2 cases, e.g. aspect = 12)")


def test_pile_that_does_not_fit_the_box():
    assert one(BASE.replace("n_elements = 40", "n_elements = 500")).startswith(
        "s.toml: scene.n_elements = 500 — allowed: <= 108, the close-packed capacity")
    assert one(BASE.replace("n_elements = 40", "n_elements = 2\naspect = 3")) == \
        "s.toml: scene.n_elements = 2 — allowed: >= 3, the elements of one trimer"
    assert one(BASE.replace("n_elements = 40", "fill_height = 7.0")) == \
        "s.toml: scene.fill_height = 7.0 — allowed: <= box height - r_g = 5.6"


def test_unknown_output_variable():
    msg = one(BASE + '[outputs]\nvariables = ["theta_s", "angle"]\n')
    assert msg.startswith('s.toml: outputs.variables = ["theta_s", "angle"] — allowed: result '
                          "variables of protocol 'tilt': theta_s, found,")
    assert "prep_n_grains" in msg and "p_d" in msg and "psi6" in msg and "run_time" in msg


# ------------------------------------------------------------------------------ grid
@pytest.mark.parametrize(("grid", "expected"), [
    ("kg = [1.0]", "s.toml: grid.kg = [1.0] — allowed: a scene, model or protocol parameter "
                   "(did you mean 'k_g'?)"),
    ("name = [1]", "s.toml: grid.name = [1] — allowed: a scene, model or protocol parameter"),
    ("seed = 0", "s.toml: grid.seed = 0 — allowed: a number of seeds >= 1"),
    ("seed = {start = -1, num = 2}", "s.toml: grid.seed = {start = -1, num = 2} — allowed: "
                                     "{start >= 0, num >= 1} integers"),
    ("k_g = []", "s.toml: grid.k_g = [] — allowed: a non-empty list"),
    ('k_g = [1.0, "a"]', 's.toml: grid.k_g = [1.0, "a"] — allowed: a list of a number'),
    ("k_g = [10.0, 10]", "s.toml: grid.k_g = [10.0, 10] — allowed: distinct values (a value "
                         "repeats)"),
    ("k_g = 20.0", "s.toml: grid.k_g = 20.0 — allowed: a list of values, a range table "
                   "{start, stop, num[, scale = \"log\"]} or {start, stop, step}"),
    ('floor = {start = 1, stop = 2, num = 2}', "s.toml: grid.floor = {start = 1, stop = 2, "
     "num = 2} — allowed: a list (a range needs a numeric key; scene.floor is str)"),
    ('k_g = {start = 1, stop = "b", num = 2}', 's.toml: grid.k_g.stop = "b" — allowed: a '
                                                'finite number'),
    ('k_g = {start = 1, stop = 2, num = 2, scale = "ln"}', 's.toml: grid.k_g.scale = "ln" — '
                                                           'allowed: "linear" or "log"'),
    ("k_g = {start = 1, stop = 2}", "s.toml: grid.k_g = {start = 1, stop = 2} — allowed: "
     "{start, stop, num[, scale]} or {start, stop, step}: start, stop and exactly one of num, "
     "step"),
    ("k_g = {start = 1, stop = 2, num = 0}", "s.toml: grid.k_g.num = 0 — allowed: an integer "
                                             ">= 1"),
    ('k_g = {start = 0, stop = 2, num = 3, scale = "log"}', 's.toml: grid.k_g = {start = 0, '
     'stop = 2, num = 3, scale = "log"} — allowed: start > 0 and stop > 0 for a logarithmic '
     'range'),
    ('k_g = {start = 1, stop = 2, step = 0.5, scale = "log"}', 's.toml: grid.k_g = {start = '
     '1, stop = 2, step = 0.5, scale = "log"} — allowed: num (not step) for a logarithmic '
     'range'),
    ("k_g = {start = 1, stop = 2, step = -1}", "s.toml: grid.k_g.step = -1 — allowed: a "
                                               "non-zero step going from start towards stop"),
    ("aspect = {start = 1, stop = 2, num = 3}", "s.toml: grid.aspect = {start = 1, stop = 2, "
     "num = 3} — allowed: a range of integers (scene.aspect is an integer key)"),
    ("k_g = [10.0]\n\"model.k_g\" = [20.0]", "s.toml: grid.model.k_g = [20.0] — allowed: each "
     "parameter on one axis only (model.k_g is already varied by grid.k_g)"),
    ("zip = 3", "s.toml: grid.zip = 3 — allowed: named tables [grid.zip.NAME] of equal-length "
                "axes"),
    ("[grid.zip.a]\nk_g = [1.0]", "s.toml: grid.zip.a = {k_g = [1.0]} — allowed: a table of "
                                  "two or more parameters to zip"),
    ("[grid.zip.a]\nk_g = [1.0, 2.0]\ngamma = [1.0]", "s.toml: grid.zip.a = {k_g = 2, gamma "
     "= 1} — allowed: zipped axes of equal length"),
    ("aspect = [1, 2]\n[grid.zip.aspect]\nk_g = [1.0, 2.0]\ngamma = [1.0, 2.0]",
     "s.toml: grid.zip.aspect = \"aspect\" — allowed: a name the archive does not use already "
     "('aspect' is the parameter scene.aspect)"),
])
def test_grid_errors(grid, expected):
    assert one(BASE + "[grid]\n" + grid + "\n") == expected


def test_zip_member_also_on_another_axis():
    msg = one(BASE + "[grid]\nk_g = [1.0, 2.0]\n[grid.zip.a]\nk_g = [1.0, 2.0]\n"
              "gamma = [1.0, 2.0]\n")
    assert msg == ("s.toml: grid.zip.a.k_g = [1.0, 2.0] — allowed: each parameter on one axis "
                   "only (model.k_g is already varied by grid.k_g)")


def test_every_problem_is_reported_at_once():
    text = BASE + "[model]\nk_g = -1.0\ngama = 1.0\n[grid]\nkg = [1.0]\nseed = 0\n"
    got = problems(text)
    assert [g.split(" = ")[0] for g in got] == [
        "s.toml: model.gama", "s.toml: model.k_g", "s.toml: grid.kg", "s.toml: grid.seed"]


# ------------------------------------------------------------------------------- CLI
def test_cli_validate_ok_prints_the_number_of_cases_and_cost(tiny_path):
    r = repose_cli("validate", str(tiny_path))
    assert r.returncode == 0, r.stderr
    assert "\n4 cases\n" in r.stdout
    assert "estimated cost: <=" in r.stdout and "element-steps" in r.stdout
    r = repose_cli("validate", str(tiny_path), "--set", "grid.seed=[0,1,2]")
    assert r.returncode == 0 and "\n6 cases\n" in r.stdout


def test_cli_validate_error_exits_non_zero_with_every_message(tmp_path):
    p = write_study(tmp_path, BASE + "[model]\nk_g = -1.0\n[grid]\nkg = [1.0]\n")
    r = repose_cli("validate", str(p), "--set", "model.dt=0.5")
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert lines[0] == f"{p}: model.k_g = -1.0 — allowed: [1e-12, 1e+12]"
    assert lines[1].startswith(f"{p}: model.dt = 0.5 — allowed: (0, inf)") is False
    assert any(line.startswith(f"{p}: grid.kg = [1.0] — allowed:") for line in lines)
    assert lines[-1].endswith("problem(s); nothing was run")
    assert r.stdout == ""


# ------------------------------------------------------------- hostile values (issue 14)
def test_huge_box_is_refused_by_key_not_by_an_overflow():
    # width = height = 1e308 overflowed the capacity check (OverflowError from math.floor)
    assert problems(BASE, ("scene.width=1e308", "scene.height=1e308")) == [
        "s.toml: scene.width = 1e+308 — allowed: [1e-12, 1e+12]",
        "s.toml: scene.height = 1e+308 — allowed: [1e-12, 1e+12]",
    ]


@pytest.mark.parametrize("key", ["model.radius=1e-300", "model.k_g=1e308", "model.dt=1e-320"])
def test_extreme_magnitudes_are_refused_by_key(key):
    assert one(BASE, (key,)).startswith(f"s.toml: {key.split('=')[0]} = ")


def test_a_radius_too_large_for_the_box_names_the_radius():
    msg = one(BASE, ("model.radius=100",))
    assert msg.startswith("s.toml: model.radius = 100.0 — allowed: r_g <= width / 4 = 2.5")


def test_a_study_file_that_is_not_utf8_is_named(tmp_path):
    f = tmp_path / "latin1.toml"
    f.write_bytes(BASE.replace('name = "t"', 'name = "t" # caf\xe9').encode("latin-1"))
    with pytest.raises(StudyErrors) as info:
        load_study(f)
    msg = str(info.value.errors[0])
    assert msg.startswith(f"{f}: (file)") and "UTF-8" in msg and "b'\\xe9'" in msg


def test_lattice_needs_the_lattice_spacing():
    text = BASE.replace("n_elements = 40", "n_elements = 40\naspect = 2\nspacing = 0.4")
    assert one(text) == (
        "s.toml: scene.spacing = 0.4 — allowed: 2 r_g = 0.8 with preparation = 'lattice' (the "
        "grains' elements sit on neighbouring lattice sites); other spacings: 'drop'")
    drop = loads_study(text.replace('"lattice"', '"drop"'), file="s.toml")
    assert drop.cases[0].spec.spacing == 0.4


def test_aqs_with_coulomb_plates_is_refused_before_any_work():
    text = BASE.replace('mode = "ramp"\nrate = 0.2', 'mode = "aqs"') + (
        '[model]\nplate_friction = "coulomb"\n')
    assert one(text).startswith(
        """s.toml: protocol.mode = "aqs" — allowed: 'steps' or 'ramp' with plate_friction""")
    steps = loads_study(text.replace('mode = "aqs"', 'mode = "steps"'), file="s.toml")
    assert steps.cases[0].spec.contact.plate_friction == "coulomb"


def test_lbfgs_with_static_friction_is_refused_naming_the_minimiser():
    text = BASE.replace('mode = "ramp"\nrate = 0.2', 'mode = "aqs"') + (
        '[protocol.minimize]\nmethod = "lbfgs"\n[model]\nmu = 0.3\n')
    assert one(text).startswith(
        """s.toml: protocol.minimize.method = "lbfgs" — allowed: 'fire' with static friction""")
    fire = loads_study(text.replace('"lbfgs"', '"fire"'), file="s.toml")
    assert fire.cases[0].spec.settings.minimize.method == "fire"


def test_sleeping_grains_in_a_dynamic_tilt_are_refused_naming_the_key():
    text = BASE + '[model]\nsleep = true\n'
    assert one(text).startswith("s.toml: model.sleep = true — allowed: false with the tilt's")


def test_unmapped_engine_refusal_gives_its_allowed_values(monkeypatch):
    import engine

    monkeypatch.setattr(engine, "check_preparation", lambda *a, **k: (_ for _ in ()).throw(
        engine.ParameterError("Foo", "bar", 1, "a bar of at most 0")))
    with pytest.raises(StudyErrors) as e:
        load_study(str(TINY))
    assert {x.allowed for x in e.value.errors} == {"a bar of at most 0 (Foo.bar)"}


def test_grid_engine_refusal_gives_its_allowed_values(monkeypatch):
    import engine
    from workflows.study import case

    build = case.build_spec

    def spec(values, schema, check=True):  # type: ignore[no-untyped-def]
        if check and values.get("scene.aspect") == 2:
            raise engine.ParameterError("Foo", "bar", 1, "a bar of at most 0")
        return build(values, schema, check)

    monkeypatch.setattr("workflows.study.grid.build_spec", spec)
    with pytest.raises(StudyErrors) as e:
        load_study(str(TINY))
    assert [x.allowed for x in e.value.errors if "Foo" in x.allowed] == [
        "a bar of at most 0 (Foo.bar) (in 2 of 4 cases, e.g. aspect = 2, seed = 0)"]


def test_type_refusal_names_the_schema_type():
    from workflows.study.schema import build_schema

    with pytest.raises(StudyErrors) as e:
        load_study(str(TINY), ["scene.feed=3", "grid.aspect=[1, 2.5]"])
    allowed = {x.key: x.allowed for x in e.value.errors}
    params = build_schema("tilt").params
    assert allowed["scene.feed"] == params["scene.feed"].describe_type()
    assert allowed["grid.aspect"] == "a list of " + params["scene.aspect"].describe_type()


def test_lattice_spacing_refused_by_the_engine_check_naming_the_key():
    """The study's lattice-spacing refusal is ``engine.check_scene``'s (the worker's check)."""
    with pytest.raises(StudyErrors) as e:
        load_study(str(TINY), ["scene.spacing=0.5"])
    (err,) = e.value.errors
    assert err.key == "scene.spacing" and err.value == 0.5
    assert err.allowed.startswith("2 r_g = 0.8 with preparation = 'lattice'")
