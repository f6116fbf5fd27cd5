"""repose bench study on the quick workload: real LocalClusters of 1 and 2 workers (through
``repose run`` in subprocesses), fresh stores, and a split that adds up."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
import xarray as xr

from bench import study as bs
from bench.common import jsonable
from workflows.cli import build_parser
from workflows.execution.store import Store

pytestmark = pytest.mark.cluster

TABLE1 = Path(bs.REPO) / "results" / "table1.nc"


def _adds_up(split: dict) -> None:
    total = sum(split[k] for k in split["parts"])
    assert total == pytest.approx(split["core_s"], rel=1e-9)  # the parts account for it all
    assert all(split[k] >= 0 for k in ("preparation", "protocol", "analysis"))


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    work = tmp_path_factory.mktemp("bench_study")
    return bs.bench_study(quick=True, workdir=work, table1_store=None), work


def test_quick_runs_compute_every_case_on_one_and_two_workers(quick):
    res, work = quick
    runs = {r["label"]: r for r in res["runs"]}
    assert set(runs) == {"w1_rep0", "w2_rep0"}  # quick: no cold run
    for r in runs.values():
        assert r["cases"] == r["ok"] == 4
        assert r["split"]["cases"] == r["split"]["stages"] == 4
        assert r["split"]["worker_pids"] == r["workers"]  # every worker ran tasks
        assert r["split"]["numba_warm_s"] >= 0
        assert len(r["load_before"]) == 3
        _adds_up(r["split"])
        assert r["wall_s"] >= r["run_study_s"] > 0
    # each run wrote its own fresh store
    assert len(Store.at(work / "w1_rep0" / "store").record_files()) == 4
    assert len(Store.at(work / "w2_rep0" / "store").record_files()) == 4
    assert res["compile_probe"]["load_s"] > 0
    assert isinstance(res["machine_idle"], bool)
    json.dumps(jsonable(res), allow_nan=False)


def test_timed_run_refuses_a_used_directory(tmp_path):
    (tmp_path / "used").mkdir()
    with pytest.raises(RuntimeError, match="fresh directory"):
        bs.timed_run(bs.QUICK_STUDY, bs.QUICK_OVERRIDES, 1, tmp_path / "used", None, "x")


@pytest.mark.skipif(not TABLE1.exists(), reason="no committed Table I archive")
def test_table1_split_from_the_archive_alone(quick):
    res, _work = quick
    t = res["table1"]
    s = t["split"]
    with xr.open_dataset(TABLE1) as ds:  # every case its own packing (3 shapes x 2 preps x seeds)
        n = int(ds["status"].size)
    assert s["cases"] == n and s["stages"] == n
    assert "overhead_unsplit" in s  # no store given: no per-task times
    _adds_up(s)
    assert s["wall_s"] > 0 and t["ideal_wall_s"] <= s["wall_s"]
    assert math.isnan(t["cold_estimate_s"])  # quick: no compile measured


def test_report_and_the_reproducing_command(quick):
    res, _work = quick
    text = bs.format_report(jsonable(res) | {"table1": None})
    assert "speed-up" in text and "efficiency" in text
    table1_only = {k: v for k, v in jsonable(res).items() if k != "parallel"}
    assert "Table I" in bs.format_report(table1_only)
    args = build_parser().parse_args(["bench", "study", "--table1-only", "--no-cold"])
    assert args.table1_only and args.cold is False
    assert bs._command(args) == "repose bench study --no-cold --table1-only"
