"""`repose report`: one self-contained page, seen in a real headless browser (Chromium).

The archive is the committed Table I (results/table1.nc) with one case made missing (a partial
archive) and hostile text in its attributes; the expected mean ± sd of every cell is computed
here from the netCDF file with netCDF4 and numpy (not through xarray or the report's code).
"""

from __future__ import annotations

import shutil
import subprocess
from html.parser import HTMLParser
from pathlib import Path

import netCDF4
import numpy as np
import pytest
import xarray as xr
from study_helpers import REPO, repose_cli

from workflows.outputs import OutputRefused
from workflows.report.page import MARKER, write_report

TABLE1 = REPO / "results" / "table1.nc"
HOSTILE = "<script>alert('x')</script> & <b>bold</b>"
BROWSER_FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
                 "--no-first-run", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync")


def chromium() -> str:
    """The Chromium binary, or skip (it comes from Debian's packages; .ci/run installs it)."""
    for name in ("chromium", "chromium-browser", "/usr/bin/chromium"):
        found = shutil.which(name)
        if found:
            return found
    pytest.skip("chromium not found (Debian package 'chromium'; .ci/run installs it with "
                "apt-get): the report is not checked in a browser")


def browser(tmp_path: Path, page: Path, *args: str) -> subprocess.CompletedProcess:
    profile = tmp_path / "chromium-profile"
    profile.mkdir(exist_ok=True)
    return subprocess.run([chromium(), *BROWSER_FLAGS, f"--user-data-dir={profile}", *args,
                           page.resolve().as_uri()], capture_output=True, text=True,
                          timeout=180, check=True)


def screenshot(tmp_path: Path, page: Path) -> np.ndarray:
    """The page rendered 1200 x 2000 by headless Chromium: RGB in [0, 1]."""
    import matplotlib.image

    shot = tmp_path / f"{page.stem}.png"
    browser(tmp_path, page, f"--screenshot={shot}", "--window-size=1200,2000")
    return np.asarray(matplotlib.image.imread(shot))[..., :3]


def ink(rgb: np.ndarray) -> tuple[float, float]:
    """(pixel variance, fraction of pixels not white) of a screenshot."""
    grey = rgb.mean(axis=-1)
    return float(grey.var()), float(np.mean(grey < 0.95))


class Cells(HTMLParser):
    """Text of every table cell (td, th) and the tags of a DOM dump."""

    def __init__(self) -> None:
        super().__init__()
        self.cells: list[str] = []
        self.tags: list[tuple[str, dict[str, str | None]]] = []
        self._text: list[str] | None = None

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        self.tags.append((tag, dict(attrs)))
        if tag in ("td", "th"):
            self._text = []

    def handle_data(self, data: str) -> None:
        if self._text is not None:
            self._text.append(data)

    def handle_endtag(self, tag: str) -> None:
        if tag in ("td", "th") and self._text is not None:
            self.cells.append("".join(self._text).strip())
            self._text = None


def expected_cells(path: Path, var: str, factor: float) -> list[str]:
    """'mean ± sd' over the seeds of every (aspect, preparation) cell, ddof = 1, with
    '(n=k)' where a cell has fewer seeds than the others (as the page shows it)."""
    with netCDF4.Dataset(path) as nc:
        v = nc[var]
        data = np.ma.filled(v[:].astype(float), np.nan) * factor
        seed_axis = v.dimensions.index("seed")
    data = np.moveaxis(data, seed_axis, -1).reshape(-1, data.shape[seed_axis])
    n = np.isfinite(data).sum(axis=1)
    out = []
    for row, k in zip(data, n, strict=True):
        text = f"{np.nanmean(row):.2f} ± {np.nanstd(row, ddof=1):.2f}"
        out.append(text if len(set(n)) == 1 else f"{text} (n={k})")
    return out


@pytest.fixture(scope="module")
def partial(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Table I with the case (aspect 1, lattice, seed 0) missing and hostile attributes."""
    out = tmp_path_factory.mktemp("report") / "partial.nc"
    with xr.open_dataset(TABLE1) as ds:
        ds = ds.load()
    at = {"aspect": 0, "preparation": 0, "seed": 0}
    for v in ("theta_s", "p_d"):
        ds[v][at] = np.nan
    for v in ("status", "status_reason"):  # read as fixed-width text ('ok'): widen first
        ds[v] = ds[v].astype(object)
    ds["status"][at] = "missing"
    ds["status_reason"][at] = "not run"
    ds.attrs["study_description"] = HOSTILE
    ds.attrs["command"] = HOSTILE
    ds.to_netcdf(out)
    return out


@pytest.fixture(scope="module")
def page(partial: Path) -> Path:
    out = partial.with_name("report.html")
    r = repose_cli("report", str(partial), "-o", str(out))
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == str(out)
    return out


def test_the_page_is_self_contained_and_escapes_the_archive_text(page):
    text = page.read_text(encoding="utf-8")
    assert MARKER in text
    assert "<script" not in text and "<link" not in text
    assert "&lt;script&gt;alert(&#x27;x&#x27;)&lt;/script&gt; &amp; &lt;b&gt;bold&lt;/b&gt;" in text
    parser = Cells()
    parser.feed(text)
    srcs = [a.get("src") or "" for tag, a in parser.tags if tag == "img"]
    assert len(srcs) == 4  # Θs and P_d: line plot and phase diagram each
    assert all(s.startswith("data:image/png;base64,") for s in srcs)
    assert not any(a.get("href") for _tag, a in parser.tags)  # no link to follow or load


def test_headless_chromium_renders_the_page_with_the_tables(tmp_path, page, partial):
    rgb = screenshot(tmp_path, page)
    assert rgb.shape[:2] == (2000, 1200)
    variance, fraction = ink(rgb)
    # the check is not vacuous: a blank page in the same browser has neither
    blank = tmp_path / "blank.html"
    blank.write_text("<!DOCTYPE html><html><body></body></html>", encoding="utf-8")
    blank_variance, blank_fraction = ink(screenshot(tmp_path, blank))
    assert blank_variance < 1e-6 and blank_fraction < 1e-3
    assert variance > 0.01 and fraction > 0.03, (variance, fraction)

    dom = browser(tmp_path, page, "--dump-dom").stdout
    parser = Cells()
    parser.feed(dom)
    for var, factor in (("theta_s", 1.0), ("p_d", 100.0)):
        want = expected_cells(partial, var, factor)
        assert len(want) == 6
        missing = [w for w in want if w not in parser.cells]
        assert not missing, (var, missing)
    with xr.open_dataset(TABLE1) as full:
        n_seeds, n_cases = full.sizes["seed"], int(full["status"].size)
    # the cell that lost its case says so
    assert any(f"(n={n_seeds - 1})" in c for c in parser.cells)
    assert f"partial archive: 1 of {n_cases} cases missing" in dom
    assert HOSTILE in "".join(parser.cells)  # shown as text, not run as markup
    assert not any(tag == "script" for tag, _a in parser.tags)


def test_a_file_that_is_not_an_archive_is_refused_in_one_line(tmp_path):
    notes = tmp_path / "notes.nc"
    notes.write_text("not netCDF\n", encoding="utf-8")
    r = repose_cli("report", str(notes), "-o", str(tmp_path / "r.html"))
    assert r.returncode == 2
    assert r.stderr.count("\n") == 1 and "not a repose archive" in r.stderr, r.stderr
    assert not (tmp_path / "r.html").exists()


def test_an_existing_file_that_is_not_a_report_is_kept_unless_forced(tmp_path):
    notes = tmp_path / "notes.html"
    notes.write_text("my notes\n", encoding="utf-8")
    with pytest.raises(OutputRefused, match=r"not a repose report.*--force"):
        write_report(TABLE1, notes)
    assert notes.read_text(encoding="utf-8") == "my notes\n"
    with pytest.raises(OutputRefused, match="is a directory"):
        write_report(TABLE1, tmp_path)
    r = repose_cli("report", str(TABLE1), "-o", str(notes))
    assert r.returncode == 1 and "not a repose report" in r.stderr
    assert notes.read_text(encoding="utf-8") == "my notes\n"


def test_force_replaces_any_file_and_a_report_replaces_a_report(tmp_path):
    small = tmp_path / "small.nc"
    with xr.open_dataset(TABLE1) as ds:  # 2 x 2 x 3 cases: a quick page
        ds.isel(aspect=[0, 1], seed=[0, 1, 2]).load().to_netcdf(small)
    notes = tmp_path / "notes.html"
    notes.write_text("my notes\n", encoding="utf-8")
    assert write_report(small, notes, force=True) == notes
    first = notes.read_text(encoding="utf-8")
    assert MARKER in first and "my notes" not in first
    write_report(small, notes)  # a report is replaced without --force
    assert notes.read_text(encoding="utf-8").count(MARKER) == 1
    assert not list(tmp_path.glob(".notes.html.*"))  # no temporary file left
