"""repose bench estimate on the quick workload: two real runs on one store; the second one's
estimate comes from the first one's records (what it says, not how fast anything was)."""

from __future__ import annotations

import math

import pytest

from bench import estimate as be
from bench import study as bs
from bench.common import jsonable

pytestmark = pytest.mark.cluster


def test_the_second_study_is_estimated_from_the_first_ones_records(tmp_path):
    res = be.pair(bs.QUICK_STUDY, bs.QUICK_OVERRIDES, ["grid.seed=[2,3]"], 1, tmp_path, None)
    first, second = res["first"], res["second"]
    assert first["estimate"]["calibrated"] == [] and first["estimate"]["records"] == 0
    assert second["estimate"]["calibrated"] == ["lattice", "tilt aqs"]
    assert second["estimate"]["records"] == 4  # the first run's cases, nothing reused
    assert second["estimate"]["cases"] == second["real"]["cases"] == 4
    assert second["estimate"]["uncalibrated"] == []
    # the bound is an upper bound of the calibrated estimate (fill <= 1)
    assert second["estimate"]["expected_s"] < second["estimate"]["bound_s"]
    for r in (first, second):
        assert all(math.isfinite(r[k]) and r[k] > 0 for k in ("ratio_wall", "ratio_tasks"))
    text = be.format_report(jsonable({"pairs": [res], "reps": 1, "within_2x": True,
                                      "medians": {f"{a}_{b}": 1.0 for a in ("first", "second")
                                                  for b in ("ratio_wall", "ratio_tasks",
                                                            "ratio_busy")}}))
    assert "calibrated, 4 rec." in text and "uncalibrated bound" in text
