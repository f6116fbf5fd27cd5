"""The cost estimate calibrated from stored records: the arithmetic, on synthetic records."""

from __future__ import annotations

import pytest
from study_helpers import TINY

from workflows.execution.records import Record
from workflows.study.estimate import (
    Calibration,
    Part,
    Rate,
    Sample,
    calibrate,
    efficiency,
    estimate,
    fit,
    prep_key,
    protocol_key,
    sample,
)
from workflows.study.loader import load_study


@pytest.fixture(scope="module")
def tiny():
    return load_study(str(TINY), [])


def test_fit_takes_ratios_of_sums_per_kind():
    parts = [Part("tilt aqs", 1000.0, 10.0, 2.0), Part("tilt aqs", 3000.0, 50.0, 4.0),
             Part("lattice", 100.0, 1.0, 0.5),
             Part("lattice", 100.0, 0.0, 0.0)]  # did nothing: no information, left out
    rates = fit(parts)
    aqs = rates["tilt aqs"]
    assert aqs.n == 2
    assert aqs.fill == pytest.approx(60.0 / 4000.0)  # Σ steps / Σ bound
    assert aqs.seconds_per_step == pytest.approx(6.0 / 60.0)  # Σ seconds / Σ steps
    assert aqs.expected(2000.0) == pytest.approx(2000.0 * 60 / 4000 * 6 / 60)  # = 3 s
    assert rates["lattice"].n == 1 and rates["lattice"].fill == pytest.approx(0.01)


def test_calibrate_counts_a_shared_packing_once():
    prep = Part("lattice", 100.0, 10.0, 1.0)
    samples = [Sample("stage-a", prep, Part("tilt aqs", 50.0, 5.0, 1.0)),
               Sample("stage-a", prep, Part("tilt aqs", 50.0, 15.0, 3.0)),
               Sample("stage-b", Part("lattice", 100.0, 30.0, 2.0),
                      Part("tilt aqs", 50.0, 10.0, 2.0)), None]
    cal = calibrate(samples)
    assert cal.n_records == 3
    assert cal.prep["lattice"].n == 2  # two stages, not three cases
    assert cal.prep["lattice"].steps == pytest.approx(40.0)
    assert cal.protocol["tilt aqs"].n == 3
    # speed over every part: (40 + 30) element-steps in (3 + 6) s
    assert cal.speed() == pytest.approx(70.0 / 9.0)
    assert Calibration().speed() is None


def _timed(worker, stage, prep_s, start, end):
    return Sample(stage, Part("lattice", 1.0, 1.0, prep_s), Part("tilt aqs", 1.0, 1.0, 1.0),
                  worker, start, end)


def test_efficiency_is_busy_time_over_the_workers_available_time():
    samples = [
        _timed("h:1", "s1", 1.0, 0.0, 2.0),  # worker 1's first case: its packing came before
        _timed("h:1", "s2", 1.5, 4.0, 5.0),
        _timed("h:1", "s2", 1.5, 5.5, 6.0),  # shares s2's packing: counted once
        _timed("h:2", "s3", 1.0, 1.0, 3.0),  # worker 2's first case
        _timed("h:2", "s4", 0.5, 3.5, 4.0),
        _timed("", "s5", 1.0, 0.0, 1.0),  # no worker known: left out
    ]
    available = (6.0 - 0.0) + (4.0 - 1.0)
    busy = (2.0 + 1.0 + 0.5 + 2.0 + 0.5) + (1.5 + 0.5)  # cases, then packings s2 and s4
    assert efficiency(samples) == pytest.approx(busy / available)
    assert efficiency([_timed("h:1", "s1", 1.0, float("nan"), 1.0)]) is None
    # never above 1 (a packing made on a third worker that ran no case of its own)
    assert efficiency([_timed("h:1", "a", 0.0, 0.0, 1.0), _timed("h:1", "b", 5.0, 1.0, 2.0)]
                      ) == pytest.approx(1.0)


def _record(case, **values):
    base = {"prep_element_steps": 2e5, "prep_wall_time": 0.1, "element_steps": 4e6,
            "run_time": 0.5}
    return Record(case.case_id, "case", "ok", values={**base, **values},
                  stage_id=case.stage_id, params=dict(case.params))


def test_sample_pairs_a_record_with_the_bounds_of_its_parameters(tiny):
    case = tiny.cases[0]
    rec = _record(case)
    rec.host, rec.pid = "h", 7
    rec.started, rec.finished = "2026-12-17T06:00:00.000+00:00", "2026-12-17T06:00:00.500+00:00"
    s = sample(rec)
    prep_bound, proto_bound = case.spec.element_steps()
    assert (s.stage_id, s.prep, s.protocol) == (
        case.stage_id, Part("lattice", prep_bound, 2e5, 0.1),
        Part("tilt ramp", proto_bound, 4e6, 0.5))
    assert s.worker == "h:7" and s.end - s.start == pytest.approx(0.5)
    assert sample(Record("x", "case", "failed", params=dict(case.params))) is None
    assert sample(_record(case, run_time=float("nan"))) is None
    unknown = _record(case)
    unknown.params = {**unknown.params, "study.protocol": "no such protocol"}
    assert sample(unknown) is None  # a record of another code version: not used


def test_estimate_predicts_bound_times_fill_times_seconds_per_step(tiny):
    specs = [(c.case_id, c.stage_id, c.spec) for c in tiny.cases]
    keys = {(prep_key(s), protocol_key(s)) for _, _, s in specs}
    assert keys == {("lattice", "tilt ramp")}
    prep = Rate("lattice", 4, bound=1e9, steps=1e7, seconds=2.0)  # fill 1%, 2e-7 s/step
    proto = Rate("tilt ramp", 4, bound=1e9, steps=1e8, seconds=5.0)  # fill 10%, 5e-8 s/step
    cal = Calibration({"lattice": prep}, {"tilt ramp": proto}, 4)
    want = [prep.expected(s.element_steps()[0]) + proto.expected(s.element_steps()[1])
            for _, _, s in specs]
    est = estimate(specs, cal, workers=2, default_rate=1e7)
    assert est.n_cases == 4 and est.n_stages == 4  # the tiny study: one packing per case
    assert est.cpu_seconds == pytest.approx(sum(want))
    assert est.seconds == pytest.approx(max(sum(want) / 2, max(want)))
    # workers busy 80% of the time between cases: the time on the workers grows by 1 / 0.8
    slow = estimate(specs, Calibration(cal.prep, cal.protocol, 4, efficiency=0.8), 1, 1e7)
    assert slow.seconds == pytest.approx(sum(want) / 0.8)
    assert est.calibrated == ("lattice", "tilt ramp") and est.uncalibrated == ()

    # done cases are not counted; a saved packing costs no preparation
    est = estimate(specs, cal, 1, 1e7, done=[specs[0][0]], stages_done=[specs[1][1]])
    assert est.n_cases == 3 and est.n_stages == 2
    assert est.cpu_seconds == pytest.approx(sum(want[1:]) - prep.expected(
        specs[1][2].element_steps()[0]))

    # a kind without records: its bound at the default rate (an upper bound), said so
    est = estimate(specs, Calibration({}, {"tilt ramp": proto}, 4), 1, 1e7)
    assert est.uncalibrated == ("lattice",)
    assert est.cpu_seconds == pytest.approx(sum(
        s.element_steps()[0] / 1e7 + proto.expected(s.element_steps()[1]) for _, _, s in specs))


def test_validate_says_whether_its_expected_time_is_calibrated(tmp_path, tiny):
    from study_helpers import repose_cli

    from workflows.execution.store import Store

    store = tmp_path / "store"
    r = repose_cli("validate", str(TINY), "--store", str(store))
    assert r.returncode == 0, r.stderr
    assert "expected time: uncalibrated (no finished case of this kind" in r.stdout
    st = Store(store)
    for c in tiny.cases:  # the tiny study "ran": 0.5 s per case, 0.1 s per packing
        st.put(_record(c))
    r = repose_cli("validate", str(TINY), "--store", str(store), "--set", "grid.seed=[2,3]",
                   "--workers", "1")
    assert r.returncode == 0, r.stderr
    line = next(x for x in r.stdout.splitlines() if x.startswith("expected time:"))
    # the same bounds, four new cases: 4 x (0.1 + 0.5) s on one worker
    assert line.startswith("expected time: 2.4 s on 1 workers for the 4 cases and 4 packings")
    assert "calibrated from 4 records of the store (lattice: 4 stages" in line
    r = repose_cli("validate", str(TINY), "--store", str(store))
    assert "expected time: nothing to run" in r.stdout
