"""A damaged case record is detected, left out of the archive and computed again; a full disk
(a real one: a small tmpfs) stops the run with one clear line and leaves the store intact."""

from __future__ import annotations

import errno
import io
import json
import os
import shutil
import subprocess
import uuid

import pytest
import xarray as xr
from fault_helpers import record_files
from study_helpers import TINY, repose_cli, timing_free

from workflows.execution import execute
from workflows.execution import store as store_mod
from workflows.execution.errors import WriteFailed
from workflows.execution.records import Record
from workflows.execution.store import CorruptRecord, Store
from workflows.study.loader import load_study

pytestmark = pytest.mark.faults


def test_a_record_is_checked_on_read(tmp_path):
    store = Store(tmp_path)
    rec = Record("abc", "case", "ok", values={"theta_s": 30.25, "n": 3})
    store.put(rec)
    path = store.path("abc")
    assert json.loads(path.read_bytes())["sha256"]  # the checksum is in the file
    assert store.get("abc").values == {"theta_s": 30.25, "n": 3}
    good = path.read_bytes()
    # a changed digit: still valid JSON, so only the checksum can tell
    path.write_bytes(good.replace(b"30.25", b"30.26"))
    with pytest.raises(CorruptRecord, match="checksum mismatch"):
        store.get("abc")
    path.write_bytes(good[: len(good) // 2])  # truncated
    with pytest.raises(CorruptRecord, match="not readable JSON"):
        store.get("abc")
    path.write_bytes(b"\xff\xfe" + good)  # not UTF-8
    with pytest.raises(CorruptRecord, match="not readable JSON"):
        store.get("abc")
    # a record of the store before checksums: read when it parses and names its case
    legacy = dict(rec.to_dict())
    path.write_text(json.dumps(legacy))
    assert store.get("abc").values == rec.values
    legacy["id"] = "other"
    path.write_text(json.dumps(legacy))
    with pytest.raises(CorruptRecord, match="not the record of case abc"):
        store.get("abc")
    assert store.records(["abc"]) == {}  # never handed to the archive


def test_damaged_records_are_recomputed_never_archived(tmp_path):
    study = load_study(TINY)  # 4 cases
    out = tmp_path / "a.nc"
    execute.run_study(study, out, workers=0, stream=None)
    first = timing_free(xr.open_dataset(out))
    store = tmp_path / "store"
    files = sorted(Store.at(store).record_files())
    truncated, changed = files[0], files[1]
    truncated.write_bytes(truncated.read_bytes()[:100])
    text = json.loads(changed.read_text())
    assert 0 <= text["values"]["p_d"] < 0.9
    text["values"]["p_d"] += 0.1  # a plausible value, well-formed JSON: a silent error
    changed.write_text(json.dumps(text))
    intact = {k: v for k, v in record_files(store).items()
              if k not in (truncated.name, changed.name)}

    log = io.StringIO()  # the archive of what the store holds: the damaged two are missing
    execute.run_study(study, tmp_path / "only.nc", workers=0, stream=log, archive_only=True)
    ds = xr.open_dataset(tmp_path / "only.nc")
    status = {str(i): str(s) for i, s in zip(ds.case_id.values.ravel(),
                                             ds.status.values.ravel(), strict=True)}
    assert status[truncated.stem] == status[changed.stem] == "missing"
    assert sum(s == "ok" for s in status.values()) == 2
    assert "damaged record (not readable JSON" in log.getvalue()
    assert "damaged record (checksum mismatch" in log.getvalue()

    log = io.StringIO()
    summary = execute.run_study(study, out, workers=0, stream=log)
    assert (summary.n_reused, summary.n_run, summary.n_ok) == (2, 2, 2)
    assert f"{changed}; computed again" in log.getvalue()
    assert all(record_files(store)[k] == v for k, v in intact.items())  # untouched
    aside = sorted(p.name.split(".")[0] for p in Store.at(store).corrupt_dir.glob("*.json"))
    assert aside == sorted([truncated.stem, changed.stem])  # kept for a look
    xr.testing.assert_identical(timing_free(xr.open_dataset(out)), first)


def test_a_failed_write_leaves_nothing_and_names_the_file(tmp_path, monkeypatch):
    """The lowest write call failing (as a full disk makes ``fsync`` or ``write`` fail)."""
    store = Store(tmp_path)
    store.put(Record("old", "case", "ok", values={"theta_s": 1.0}))

    def no_space(fd):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(store_mod.os, "fsync", no_space)
    with pytest.raises(WriteFailed) as e:
        store.put(Record("new", "case", "ok"))
    assert e.value.errno == errno.ENOSPC and e.value.filename == str(store.path("new"))
    assert e.value.describe() == f"cannot write {store.path('new')}: No space left on device"
    assert sorted(p.name for p in store.cases_dir.iterdir()) == ["old.json"]  # no temporary
    assert store.get("old").values == {"theta_s": 1.0}


@pytest.fixture
def small_disk(tmp_path):
    """A 4 MiB tmpfs (a real file system that fills up); skipped where mounting needs rights
    this process lacks."""
    mnt = tmp_path / "disk"
    mnt.mkdir()
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=4m", f"repose-{uuid.uuid4().hex[:6]}",
                        str(mnt)], capture_output=True, text=True)
    if r.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here ({r.stderr.strip()}); the write error is "
                    "tested injected in test_a_failed_write_leaves_nothing_and_names_the_file")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", "-l", str(mnt)], check=False)


@pytest.mark.parametrize("workers", ["0", "1"])
def test_a_full_disk_stops_the_run_in_one_line_and_the_store_stays_intact(small_disk,
                                                                          workers):
    out, store = small_disk / "tiny.nc", small_disk / "store"
    execute.run_study(load_study(TINY, ["grid.seed=[0]"]), out, workers=0, stream=None)
    before = record_files(store)
    archive_before = out.read_bytes()
    assert len(before) == 2
    filler = small_disk / "filler"
    with filler.open("wb") as f:  # fill the disk to the last block
        try:
            while True:
                f.write(b"\0" * 65536)
                f.flush()
        except OSError as e:
            assert e.errno == errno.ENOSPC
    assert shutil.disk_usage(small_disk).free < 65536

    r = repose_cli("run", str(TINY), "-o", str(out), "--set", "grid.seed=[0,1]",
                   "--workers", workers)
    assert r.returncode == 1, r.stderr
    assert "Traceback" not in r.stderr, r.stderr
    lines = [ln for ln in r.stderr.splitlines() if ln.startswith("repose run:")]
    assert len(lines) == 1, r.stderr
    line = lines[0]
    assert "No space left on device" in line and f"cannot write {store}" in line, line
    assert f"the store {store} is intact and keeps the 2 of 4 cases finished before" in line
    assert "no archive written" in line and "run the same command again to resume" in line
    # the store: the earlier records as they were, no half-written file anywhere
    assert record_files(store) == before
    assert not [p for p in store.rglob("*") if p.name.endswith(".tmp")]
    assert not [p for p in small_disk.glob(".*.tmp")]
    assert out.read_bytes() == archive_before  # the earlier archive is untouched

    filler.unlink()  # space again: the same study resumes
    again = execute.run_study(load_study(TINY, ["grid.seed=[0,1]"]), out, workers=0,
                              stream=None)
    assert (again.n_reused, again.n_run, again.n_ok) == (2, 2, 2)
    assert all(record_files(store)[k] == v for k, v in before.items())
