"""Overrides never vanish (issue 24, item 5): a value the grid replaces, a ``--set`` of a key the
grid varies and a ``--set`` that would replace a whole table are refused with the way to say it.
"""

from __future__ import annotations

import pytest
from study_helpers import BASE

from workflows.study.errors import StudyErrors
from workflows.study.loader import loads_study

GRID = BASE + "[grid]\naspect = [1, 2]\nk_g = [20.0, 30.0]\n"


def problems(text: str, overrides: tuple[str, ...] = ()) -> list[str]:
    with pytest.raises(StudyErrors) as info:
        loads_study(text, file="s.toml", overrides=overrides)
    return [str(e) for e in info.value.errors]


def test_a_set_of_a_key_the_grid_varies_is_refused():
    # --set scene.aspect=3 was dropped without a word: the cases ran aspect 1 and 2
    assert problems(GRID, ("scene.aspect=3",)) == [
        "s.toml: scene.aspect = 3 — allowed: no value here: grid.aspect varies it (set the "
        "axis: --set grid.aspect=[…])"]


def test_a_file_value_under_a_grid_axis_is_reported():
    # [scene] width = 10 under a grid width axis was dropped without a word (a base value and
    # its axis are a common way to write a study: reported, not refused)
    s = loads_study(BASE + "[grid]\nwidth = [11.0, 12.0]\n", file="s.toml")
    assert s.notes == ("s.toml: scene.width = 10.0 — not used: grid.width varies it (every "
                       "case takes the axis' value)",)
    assert loads_study(BASE, file="s.toml").notes == ()


def test_a_value_under_a_zip_member_names_the_zip_group():
    text = BASE + "[model]\nk_g = 30.0\n[grid.zip.stiff]\nk_g = [20.0, 40.0]\ngamma = [2.4, 3.4]\n"
    assert loads_study(text, file="s.toml").notes == (
        "s.toml: model.k_g = 30.0 — not used: grid.zip.stiff.k_g varies it (every case takes "
        "the axis' value)",)
    assert problems(text, ("model.k_g=25",)) == [
        "s.toml: model.k_g = 25.0 — allowed: no value here: grid.zip.stiff.k_g varies it (set "
        "the axis: --set grid.zip.stiff.k_g=[…])"]


def test_every_set_the_grid_replaces_is_reported_at_once():
    got = problems(GRID, ("model.k_g=25", "scene.aspect=2"))
    assert [g.split(" — ")[0] for g in got] == ["s.toml: scene.aspect = 2",
                                                "s.toml: model.k_g = 25.0"]
    assert all("varies it" in g for g in got), got


@pytest.mark.parametrize(("override", "key", "shown"), [
    ("scene={width = 20}", "scene", "{width = 20}"),  # replaced [scene] by defaults: 20x cost
    ("protocol={rate = 0.1}", "protocol", "{rate = 0.1}"),
    ("grid.zip.size={radius = [0.4]}", "grid.zip.size", "{radius = [0.4]}"),
])
def test_a_set_that_would_replace_a_whole_table_is_refused(override, key, shown):
    text = BASE + "[grid.zip.size]\nradius = [0.4, 0.3]\nk_g = [20.0, 30.0]\n"
    assert problems(text, (override,)) == [
        f"s.toml: {key} = {shown} — allowed: one key at a time (--set {key}.KEY=VALUE): a "
        f"table value would replace the whole [{key}] table, its other keys falling back to "
        "their defaults"]


def test_a_range_table_still_replaces_an_axis_and_a_new_table_is_fine():
    s = loads_study(GRID, file="s.toml", overrides=(
        "grid.k_g={start = 10, stop = 11, num = 2}", "model={gamma = 3}"))
    assert s.grid.axis("k_g").members[0][1] == (10.0, 11.0)
    assert s.base["model.gamma"] == 3.0
