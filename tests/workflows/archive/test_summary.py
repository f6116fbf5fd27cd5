"""repose info (what an archive holds) and repose ls (what a store holds)."""

from __future__ import annotations

import pytest
from study_helpers import TINY

from workflows.archive.dataset import open_archive
from workflows.archive.query import QueryError
from workflows.archive.summary import describe_archive, describe_store
from workflows.cli.main import main
from workflows.execution import execute
from workflows.execution.store import Store
from workflows.study.loader import load_study


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    root = tmp_path_factory.mktemp("summary")
    execute.run_study(load_study(TINY), root / "tiny.nc", workers=0, stream=None)
    return root


def test_info_lists_axes_cases_variables_and_provenance(run_dir, capsys):
    assert main(["info", str(run_dir / "tiny.nc")]) == 0
    out = capsys.readouterr().out
    assert "study 'tiny', protocol tilt" in out
    assert "  aspect (2): 1, 2\n" in out and "  seed (2): 0, 1\n" in out
    assert "cases: 4: 4 ok, 0 failed, 0 unstable, 0 missing" in out
    assert "  theta_s [degree]: maximum angle of stability (first avalanche)" in out
    assert "  code_version: repose " in out


def test_info_shows_why_a_case_failed(run_dir):
    ds = open_archive(run_dir / "tiny.nc")
    for v in ("status", "status_reason"):  # read back as fixed-width text: widen it
        ds[v] = ds[v].astype(object)
    ds["status"][1, 0] = "failed"
    ds["status_reason"][1, 0] = "EngineError: boom"
    ds["status"][0, 1] = "missing"
    out = describe_archive(ds, "x.nc")
    assert "cases: 4: 2 ok, 1 failed, 0 unstable, 1 missing" in out
    assert "  failed at aspect=2, seed=0: EngineError: boom" in out


def test_ls_counts_cases_per_study_and_packings(run_dir, tmp_path, capsys):
    assert main(["ls", str(run_dir / "store")]) == 0
    out = capsys.readouterr().out
    assert out.startswith(f"{run_dir / 'store'}: 4 cases (")
    rows = [ln.split() for ln in out.splitlines() if ln.strip().startswith("tiny")]
    assert len(rows) == 1 and rows[0][:6] == ["tiny", "tilt", "4", "4", "0", "0"]
    assert "packings: 4, 4 used by the cases above, 0 by none" in out
    with pytest.raises(QueryError, match="not a store"):
        describe_store(tmp_path)
    assert not Store.at(tmp_path).exists()  # looking did not create one
