"""One self-contained HTML page of a study archive: ``repose report ARCHIVE -o report.html``.

Contract: ``build_report(ds, source)`` returns the page as text; ``write_report(archive, out,
force)`` opens the archive (``archive.dataset.open_archive``: ``NotAnArchive`` for any other
file), builds the page and writes it atomically. The page holds, in order: the title and the
study's provenance (code version and commit, dates, host, command, study file and its text, the
versions), the axes, the cases by status (with the partial-archive note and the first reasons
of the cases not ok), a table of mean ± sd over the seeds per grid cell for each headline
variable of its protocol (``archive.query.headline``: Θs, P_d, … of a tilt), and for the first
two of them the ordering verdicts (``repose ordering``) and the robustness verdicts (``repose
robustness``) as those commands print them, and the figures ``repose plot`` draws (phase
diagram and line plot against the aspect ratio), as base64 PNG. Nothing on it
loads anything: no script, no stylesheet or image file, no network. Every text taken from the
archive is escaped (``html.escape``; the tables through ``DataFrame.to_html``, which escapes).

A page carries ``<meta name="generator" content="repose report">`` (``MARKER``):
``write_report`` writes through ``outputs``, which replaces an existing file only when it is
such a page, or with ``force``, and never the archive the page is of.
"""

from __future__ import annotations

import base64
import html
import io
import math
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..archive.dataset import ARCHIVE_STATUSES
from ..archive.query import headline, missing_note, reduce
from ..archive.summary import PROVENANCE
from ..outputs import REPORT_MARK

if TYPE_CHECKING:
    import xarray as xr

MARKER = REPORT_MARK  # what marks the page as ours (``outputs``)
SEED = "seed"
MAX_REASONS = 10  # cases not ok listed by their reason
STYLE = """
body { font-family: sans-serif; max-width: 1100px; margin: 1em auto; padding: 0 1em;
       color: #111; background: #fff; }
h1 { font-size: 1.6em; } h2 { border-bottom: 1px solid #999; margin-top: 1.6em; }
table { border-collapse: collapse; margin: 0.5em 0; }
th, td { border: 1px solid #bbb; padding: 3px 8px; text-align: right; }
th { background: #eee; }
table.kv td, table.kv th { text-align: left; }
pre { background: #f6f6f6; border: 1px solid #ddd; padding: 0.6em; white-space: pre-wrap;
      font-size: 0.85em; }
.note { color: #8a4b00; font-weight: bold; }
img { max-width: 100%; border: 1px solid #ddd; margin: 0.3em 0; }
"""


def esc(value: Any) -> str:
    """Text of any value, escaped for HTML."""
    return html.escape(str(value), quote=True)


def _cell(mean: float, std: float, n: int, digits: int) -> str:
    """'28.63 ± 0.42' ('28.63 ± ?' with one seed, '—' with none)."""
    if n == 0 or not math.isfinite(mean):
        return "—"
    spread = f"{std:.{digits}f}" if math.isfinite(std) else "?"
    return f"{mean:.{digits}f} ± {spread}"


def seed_table(ds: xr.Dataset, var: str, digits: int = 2) -> Any:
    """``var``'s mean ± sd (ddof = 1) and count over the seeds, one row per grid cell, shown
    as the figures show it (fractions in %): a ``pandas.DataFrame``."""
    import pandas as pd

    from ..plots.figures import display_factor

    factor = display_factor(var)
    cells = [str(d) for d in ds[var].dims if d != SEED]
    if SEED in ds[var].dims:
        red = reduce(ds, [SEED], [var])
        mean, std, n = red[f"{var}_mean"], red[f"{var}_std"], red[f"{var}_count"]
    else:  # one value per cell: no spread
        mean, std, n = ds[var], ds[var] * np.nan, ds[var].notnull().astype(int)
    rows = []
    for idx in np.ndindex(*(ds.sizes[d] for d in cells)):
        at = dict(zip(cells, idx, strict=True))
        m, s, k = (float(x.isel(at).values) for x in (mean, std, n))
        row = {d: ds[d].values[i].item() for d, i in at.items()}
        row["mean ± sd"] = _cell(factor * m, factor * s, int(k), digits)
        row["seeds"] = int(k)
        rows.append(row)
    return pd.DataFrame(rows, columns=[*cells, "mean ± sd", "seeds"])


def _table_html(df: Any, index: bool = False) -> str:
    return str(df.to_html(index=index, escape=True, border=0, na_rep="—"))


def _pivot(df: Any, cells: Sequence[str]) -> Any:
    """Two cell axes: rows the first, columns the second (one 'mean ± sd' per cell)."""
    table = df.pivot(index=cells[0], columns=cells[1], values="mean ± sd")
    return table.reindex(index=list(dict.fromkeys(df[cells[0]])),
                         columns=list(dict.fromkeys(df[cells[1]])))


def _figure_png(ax: Any, note: str | None) -> str:
    """The Axes' figure as a base64 PNG (with the partial-archive note in it), closed."""
    import matplotlib.pyplot as plt

    fig = ax.figure
    if note:
        fig.text(0.01, 0.005, note, fontsize=7, color="0.35", ha="left", va="bottom")
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    return base64.b64encode(buf.getvalue()).decode("ascii")


def _figure_axes(ds: xr.Dataset, var: str) -> tuple[Any, str, str | None, list[str]] | None:
    """(dataset, x, hue, axes averaged) for the figures of ``var``: x the aspect ratio when
    varied, else the first axis; hue the next; further axes averaged (as ``--mean-over``)."""
    axes = [str(d) for d in ds[var].dims if d != SEED]
    if not axes:
        return None
    x = "aspect" if "aspect" in axes else axes[0]
    rest = [a for a in axes if a != x]
    hue = rest[0] if rest else None
    extra = rest[1:]
    if extra:
        red = reduce(ds, extra, [var]).rename({f"{var}_mean": var})
        red[var].attrs = ds[var].attrs
        ds = red
    return ds, x, hue, extra


def figures(ds: xr.Dataset, var: str) -> list[tuple[str, str]]:
    """(caption, base64 PNG) of ``var``: the line plot against the x axis (with the paper's
    Table I values for Θs and P_d against the aspect ratio), and the phase diagram when there
    is a second axis."""
    from ..analysis.reference import PAPER_TABLE1
    from ..plots import figures as plots

    chosen = _figure_axes(ds, var)
    if chosen is None:
        return []
    sub, x, hue, extra = chosen
    note = missing_note(ds)
    avg = f"; averaged over {', '.join(extra)}" if extra else ""
    ref = PAPER_TABLE1.get(var) if x == "aspect" else None
    out = []
    ax = plots.against_axis(sub, x, var, hue=hue, reference=ref)
    out.append((f"{var} against {x}" + (f", one line per {hue}" if hue else "")
                + ("; stars: the paper's Table I" if ref else "") + avg + " (repose plot line)",
                _figure_png(ax, note)))
    if hue is not None:
        ax = plots.phase_diagram(sub, x, hue, var)
        out.append((f"{var} over {x} × {hue}{avg} (repose plot phase)", _figure_png(ax, note)))
    return out


def _provenance(ds: xr.Dataset, source: str) -> str:
    a = ds.attrs
    rows = [("archive", source)]
    rows += [(k, a[k]) for k in PROVENANCE if a.get(k) and k != "study_overrides"]
    if a.get("study_overrides"):
        rows.append(("--set", "; ".join(str(a["study_overrides"]).splitlines())))
    versions = [f"{k[len('version_'):]} {v}" for k, v in a.items() if k.startswith("version_")]
    if versions:
        rows.append(("versions", ", ".join(versions)))
    if a.get("references"):
        rows.append(("references", a["references"]))
    body = "".join(f"<tr><th>{esc(k)}</th><td>{esc(v)}</td></tr>" for k, v in rows)
    text = a.get("study_text")
    study = (f"<h3>Study file ({esc(a.get('study_file', ''))})</h3><pre>{esc(text)}</pre>"
             if text else "")
    return f'<table class="kv">{body}</table>{study}'


def _axes(ds: xr.Dataset) -> str:
    import pandas as pd

    dims = [d for d in str(ds.attrs.get("dimensions_varied", "")).split() if d]
    if not dims:
        return "<p>No axes: one case.</p>"
    rows = []
    for d in dims:
        unit = ds[d].attrs.get("units_model") or ds[d].attrs.get("units", "")
        members = [str(c) for c in ds.coords if ds[c].dims == (d,) and c != d]
        values = ", ".join(str(v) for v in np.asarray(ds[d].values).tolist())
        rows.append({"axis": d, "size": ds.sizes[d], "units": unit if unit != "1" else "",
                     "values": values,
                     "members": "; ".join(f"{m}: " + ", ".join(
                         str(v) for v in np.asarray(ds[m].values).tolist()) for m in members)})
    df = pd.DataFrame(rows)
    return _table_html(df[[c for c in df.columns if c in ("axis", "size", "values")
                           or (df[c] != "").any()]])


def _cases(ds: xr.Dataset) -> str:
    import pandas as pd

    status = np.asarray(ds["status"].values).astype(str)
    counts = {s: int(np.sum(status == s)) for s in ARCHIVE_STATUSES}
    parts = [_table_html(pd.DataFrame([{"cases": status.size, **counts}]))]
    note = missing_note(ds)
    if note:
        parts.append(f'<p class="note">{esc(note)}</p>')
    bad = [i for i in np.ndindex(status.shape) if status[i] in ("failed", "unstable")]
    if bad:
        reasons = np.asarray(ds["status_reason"].values).astype(str)
        rows = [{**{str(d): ds[d].values[k].item() for d, k in
                    zip(ds["status"].dims, i, strict=True)},
                 "status": status[i], "reason": reasons[i]} for i in bad[:MAX_REASONS]]
        parts.append(_table_html(pd.DataFrame(rows)))
        if len(bad) > MAX_REASONS:
            parts.append(f"<p>… and {len(bad) - MAX_REASONS} more.</p>")
    return "".join(parts)


def _results(ds: xr.Dataset, variables: Sequence[str]) -> str:
    from ..plots.figures import _label

    parts = []
    for var in variables:
        df = seed_table(ds, var)
        cells = [c for c in df.columns if c not in ("mean ± sd", "seeds")]
        head = (f'<h3 id="table-{esc(var)}">{esc(_label(ds, var))}: mean ± sd over the '
                f"{SEED}s ({esc(var)})</h3>")
        long_name = ds[var].attrs.get("long_name")
        if long_name:
            head += f"<p>{esc(long_name)}</p>"
        counts = sorted(set(df["seeds"]))
        if len(counts) == 1:  # the same seeds everywhere: said once
            head += f"<p>{counts[0]} {SEED}s with a value in every cell.</p>"
            df = df.drop(columns="seeds")
        else:  # a partial archive or failed cases: each cell says how many
            df["mean ± sd"] = [f"{c} (n={k})" for c, k in zip(df["mean ± sd"], df["seeds"],
                                                               strict=True)]
        if len(cells) == 2:
            parts.append(head + _table_html(_pivot(df, cells), index=True))
        else:
            parts.append(head + _table_html(df))
    return "".join(parts) or "<p>No scalar result with a seed axis in this archive.</p>"


def _verdicts(ds: xr.Dataset, variables: Sequence[str]) -> tuple[str, str]:
    """The ordering (over the aspect ratio) and robustness sections, as the commands print."""
    from ..analysis import robustness
    from ..analysis.ordering import format_ordering, ordering

    order = []
    axis = "aspect"
    for var in variables:
        if axis not in ds[var].dims or SEED not in ds[var].dims:
            order.append(f"{var}: no {axis} and {SEED} axes: no ordering")
            continue
        try:
            comps, largest = ordering(ds, var, axis)
            order.append(format_ordering(comps, largest, var, axis))
        except ValueError as e:  # QueryError: too few levels with data
            order.append(f"{var}: {e}")
    try:
        robust = robustness.format_report([robustness.analyze(ds, v) for v in variables])
    except ValueError as e:
        robust = f"robustness not computed: {e}"
    return (f"<pre>{esc(chr(10).join(order))}</pre>",
            f"<pre>{esc(robust.rstrip())}</pre>")


def build_report(ds: xr.Dataset, source: str = "") -> str:
    """The page of an archive Dataset (see the module docstring)."""
    a = ds.attrs
    title = str(a.get("title") or f"repose study {a.get('study_name', '?')}")
    # the protocol's headline variables (``Protocol.headline``): a table each, verdicts and
    # figures for the first two
    variables = [v for v in headline(ds) if set(ds[v].dims) <= set(ds["status"].dims)]
    shown = variables[:2]
    order, robust = _verdicts(ds, shown) if shown else ("<p>No result to compare.</p>",) * 2
    figs = "".join(f'<figure><img alt="{esc(cap)}" src="data:image/png;base64,{png}">'
                   f"<figcaption>{esc(cap)}</figcaption></figure>"
                   for v in shown for cap, png in figures(ds, v))
    sections = [
        ("Study and provenance", _provenance(ds, source)),
        ("Axes", _axes(ds)),
        ("Cases", _cases(ds)),
        ("Results", _results(ds, variables)),
        ("Ordering (repose ordering)", order),
        ("Robustness (repose robustness)", robust),
        ("Figures", figs or "<p>No figure: no axis besides the seeds.</p>"),
    ]
    body = "".join(f"<h2>{esc(h)}</h2>{s}" for h, s in sections)
    text = str(a.get("study_description", ""))
    description = f"<p>{esc(text)}</p>" if text and text not in title else ""
    return ("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
            f"{MARKER}<title>{esc(title)}</title><style>{STYLE}</style></head>"
            f"<body><h1>{esc(title)}</h1>{description}{body}</body></html>\n")


def write_report(archive: str | Path, output: str | Path, force: bool = False) -> Path:
    """Open the archive, build its page and write it to ``output`` through the guarded writer
    (``outputs``: checked before the page is built, written whole or not at all).

    Raises:
        FileNotFoundError: no archive file.
        NotAnArchive: the file is not a repose archive.
        OutputRefused: ``output`` is the archive, a directory, a file that is not a report
            (without ``force``), or in a folder that cannot be written.
    """
    from .. import outputs
    from ..archive.dataset import open_archive

    target = outputs.check(output, "report", inputs=[archive], force=force)
    ds = open_archive(archive)
    text = build_report(ds, str(archive))
    return target.write(lambda tmp: tmp.write_text(text, encoding="utf-8"))
