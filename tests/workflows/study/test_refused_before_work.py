"""Values that pass every range and then fail every case (or no case), refused by key before any
work (issue 24, items 3 and 4): physics that cannot work, lengths out of magnitude, integers the
archive cannot hold, names netCDF or the file system refuse.

Each expected message is the one ``repose validate`` prints; the values in them are computed for
the test scene (BASE: a 10 x 6 box, r_g = 0.4, 40 elements, default gravity 0.0025, eta 0.3).
"""

from __future__ import annotations

import pytest
from study_helpers import BASE

from workflows.study.errors import StudyErrors
from workflows.study.loader import loads_study

DROP = BASE.replace('"lattice"', '"drop"')


def problems(text: str, overrides: tuple[str, ...] = ()) -> list[str]:
    with pytest.raises(StudyErrors) as info:
        loads_study(text, file="s.toml", overrides=overrides)
    return [str(e) for e in info.value.errors]


def one(text: str, overrides: tuple[str, ...] = ()) -> str:
    got = problems(text, overrides)
    assert len(got) == 1, got
    return got[0]


# ------------------------------------------------------------ physics that cannot work
def test_a_drop_without_gravity_names_gravity_not_the_box():
    # was accepted; its cases failed "no room to release grain 18 of 40 below the box top"
    assert one(DROP, ("model.gravity=0",)) == (
        "s.toml: model.gravity = 0.0 — allowed: > 0 for a drop (the grains fall under gravity)")


def test_a_tilt_without_gravity_is_refused():
    # a lattice relaxed by the dynamics needs no gravity, but the tilt turns gravity: no pile
    # ever fails, every case ran to max_angle
    assert one(BASE, ("model.gravity=0", "scene.lattice_relax=dynamics")) == (
        "s.toml: model.gravity = 0.0 — allowed: > 0 for a tilt (the tilt turns gravity; "
        "without it no pile fails)")


def test_a_drop_whose_grains_fall_further_than_r_g_per_step_is_refused():
    # gravity 100 (allowed by the range) was archived as ok with every grain below the floor;
    # released at the free-fall speed g/eta, a grain moves more than r_g in one step of the
    # drop: the run would stop as unstable (too_fast) at once
    msg = one(DROP, ("model.gravity=100",))
    assert msg.startswith("s.toml: model.gravity = 100.0 — allowed: <= 2.99 here: a grain "
                          "released at the free-fall speed g/eta moves at most r_g per step "
                          "of the drop (dt = 0.0401, r_g = 0.4, eta = 0.3)"), msg


def test_a_detector_wall_margin_that_watches_no_grain_is_refused():
    # every surface grain lies within 6 grain lengths of a wall of a 10 wide box: theta_surface
    # was nan (no_surface_grains) in every case
    assert one(BASE, ("protocol.detector.wall_margin=6.0",)) == (
        "s.toml: protocol.detector.wall_margin = 6.0 — allowed: <= 5.75 here: the surface "
        "detector watches grains farther than wall_margin grain lengths (0.8) from both side "
        "walls of a box 10 wide (r_g = 0.4)")
    loads_study(BASE, file="s.toml", overrides=("protocol.detector.wall_margin=5.7",))
    # the fraction detector alone does not watch the surface
    loads_study(BASE, file="s.toml", overrides=(
        "protocol.detector.wall_margin=6.0", "protocol.detector.kind=fraction",
        "protocol.detector.record_all=false"))


@pytest.mark.parametrize(("value", "expected"), [
    # was accepted: a lining of 4e10 elements (a 47.7 GiB allocation in every case)
    ("1e-9", "s.toml: scene.wall_spacing = 1e-09 — allowed: [0.04, 1.6) here: from r_g / 10 "
             "(a denser lining is a smooth wall: floor = \"smooth\") to below 4 r_g (from 4 r_g "
             "an element passes between two lining elements); r_g = 0.4"),
    ("2.0", "s.toml: scene.wall_spacing = 2.0 — allowed: [0.04, 1.6) here: from r_g / 10 "
            "(a denser lining is a smooth wall: floor = \"smooth\") to below 4 r_g (from 4 r_g "
            "an element passes between two lining elements); r_g = 0.4"),
    # were a hashing message without a key, and an accepted 1e300
    ("inf", "s.toml: scene.wall_spacing = inf — allowed: [1e-12, 1e+12]"),
    ("1e300", "s.toml: scene.wall_spacing = 1e+300 — allowed: [1e-12, 1e+12]"),
])
def test_wall_spacing_out_of_range(value, expected):
    assert one(BASE, (f"scene.wall_spacing={value}",)) == expected


def test_a_lining_of_too_many_elements_is_refused():
    # a 10^7-high box: 2.5e7 lining elements per case
    msg = one(BASE.replace("height = 6.0", "height = 1e7"))
    assert msg.startswith("s.toml: scene.height = 10000000.0 — allowed: a box whose lining has "
                          "at most 1e+06 elements (this one: 2.5e+07"), msg


def test_a_fill_height_below_the_first_row_names_the_fill_height():
    # was accepted; every case failed blaming n_elements ("n_elements = 0 is fewer than one")
    assert one(BASE, ("scene.fill_height=1e-9",)) == (
        "s.toml: scene.fill_height = 1e-09 — allowed: >= 0.693 here, the height of the first "
        "row of element centres (in the floor pockets)")


@pytest.mark.parametrize(("key", "value"), [
    ("scene.spacing", "inf"), ("scene.spacing", "1e300"), ("scene.spacing", "1e-300"),
    ("scene.fill_height", "1e300"), ("scene.inner_width", "1e-300"),
    ("protocol.detector.wall_margin", "inf"),
])
def test_every_length_is_in_the_magnitude_range(key, value):
    msg = one(BASE, (f"{key}={value}",))
    assert msg.startswith(f"s.toml: {key} = ") and ("1e+12]" in msg or "[1e-12," in msg), msg


# ------------------------------------------------------------------- archive integers
@pytest.mark.parametrize(("override", "key"), [
    ("grid.seed=[18446744073709551616]", "grid.seed"),  # 2^64: every case ran, no archive
    ("scene.seed=9223372036854775808", "scene.seed"),
    ("grid.n_elements=[40, 9223372036854775808]", "grid.n_elements"),
])
def test_an_integer_beyond_int64_is_refused(override, key):
    msg = one(BASE, (override,))
    assert msg.startswith(f"s.toml: {key} = ") and "[-2^63, 2^63 - 1]" in msg, msg


def test_a_seed_range_beyond_int64_is_refused():
    assert one(BASE, ("grid.seed={start = 9223372036854775800, num = 10}",)) == (
        "s.toml: grid.seed = {start = 9223372036854775800, num = 10} — allowed: {start >= 0, "
        "num >= 1} integers, start + num - 1 <= 2^63 - 1 (the archive's int64)")


# ---------------------------------------------------------------------- archive names
ZIP = "\n[grid.zip.{}]\nk_g = [20.0, 30.0]\ngamma = [2.4, 3.0]\n"


@pytest.mark.parametrize("name", ['"a/b"', '"$x^$"', '"x "', '"a=b"', '"-x"'])
def test_a_zip_group_name_netcdf_or_the_query_options_refuse(name):
    msg = one(BASE + ZIP.format(name))
    shown = name.strip('"')
    assert msg == (f's.toml: grid.zip.{shown} = "{shown}" — allowed: a name of letters, '
                   "digits, '_' and '-', not starting with '-', at most 255 characters (it "
                   "names a netCDF dimension and a --where axis)"), msg


@pytest.mark.parametrize(("name", "why"), [
    ("status", "a variable of every archive"),
    ("history", "a dimension of the results"),
    ("theta_s", "a result variable"),
    ("seed", "the parameter scene.seed"),
    ("k_g", "the parameter model.k_g"),
])
def test_a_zip_group_name_the_archive_already_uses_is_refused(name, why):
    assert one(BASE + ZIP.format(name)) == (
        f's.toml: grid.zip.{name} = "{name}" — allowed: a name the archive does not use '
        f"already ('{name}' is {why})")


def test_seed_is_reserved_for_seeds():
    # [grid.zip.seed] of two box sizes was accepted, and query --mean-over seed reported the
    # two sizes as a seed scatter
    text = BASE + "\n[grid.zip.seed]\nwidth = [10.0, 12.0]\nheight = [6.0, 7.0]\n"
    assert one(text) == ('s.toml: grid.zip.seed = "seed" — allowed: a name the archive does '
                         "not use already ('seed' is the parameter scene.seed)")


def test_a_study_name_too_long_for_its_archive_file_is_refused():
    # a 300-character name: every case computed, then "File name too long" for runs/<name>.nc
    name = "a" * 240
    assert one(BASE.replace('name = "t"', f'name = "{name}"')) == (
        f's.toml: study.name = "{name}" — allowed: at most 239 characters (it names the '
        "archive runs/<name>.nc, whose temporary file .<name>.nc.<pid>.tmp must fit a file "
        "name of 255 bytes)")
    loads_study(BASE.replace('name = "t"', f'name = "{"a" * 239}"'), file="s.toml")


# ------------------------------------------------ the study's checks are the worker's checks
class _ChecksPassed(Exception):
    """Raised by the first piece of work ``engine.prepare`` does after its checks."""


@pytest.mark.parametrize("preparation", ["drop", "lattice"])
def test_a_scene_validate_accepts_passes_the_workers_checks(preparation, monkeypatch):
    """Every grain length, radius and pile size the study accepts also passes the checks
    ``engine.prepare`` makes on the worker: one scene check, one formula ((n − 1) s + 2 r_g for
    a linear n-mer, not 2 r_g n). Before, a drop of 12-mers at s = 0.4 (5.2 long, in the 9.2
    the 10-wide box leaves) passed ``validate`` and failed every case ('does not fit': 9.6)."""
    import engine.preparation
    from workflows.study.case import KeyRefused, build_spec

    def stop(*_args, **_kw):
        raise _ChecksPassed

    monkeypatch.setattr(engine.preparation, "wall_elements", stop)  # the work starts there
    base = loads_study(BASE.replace('"lattice"', f'"{preparation}"'), file="s.toml")
    values = dict(base.cases[0].params)
    accepted = 0
    for n in (1, 2, 3, 11, 12, 21, 22, 23, 45, 46):
        for spacing in (0.2, 0.4, 0.8):
            for n_elements in (n - 1, n, 40):
                case = {**values, "scene.aspect": n, "scene.spacing": spacing,
                        "scene.n_elements": max(n_elements, 1)}
                try:
                    spec = build_spec(case, base.schema, check=True)
                except KeyRefused:
                    continue
                accepted += 1
                with pytest.raises(_ChecksPassed):
                    engine.prepare(spec.box, spec.shape, spec.contact, spec.run, spec.prepare,
                                   spec.seed)
    assert accepted >= (5 if preparation == "lattice" else 20)
