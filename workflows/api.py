"""The Python API of repose: what the ``repose`` command does, from a script or a notebook.

Contract: a handful of functions over the stages (``load_study`` → ``estimate`` → ``run`` →
``open_archive``, ``query``, ``compare``, ``robustness``; the figures ``plot_phase``,
``plot_line``, ``plot_packing``), re-exported by ``workflows`` itself (``from workflows
import run``). They take plain values (a path or the TOML text of a study, overrides as a
dict, a ``distributed.Client``) and return the project's own objects: a ``Study``, an
``xarray.Dataset`` (the archive, the same netCDF file the command writes), a
``pandas.DataFrame``, matplotlib Axes. Their errors are the command's: ``StudyErrors`` (every
problem of a study, each a ``StudyError`` naming file, key, value and what is allowed), an
engine ``ParameterError``, ``RunError`` (a path, a cluster), ``QueryError`` and ``PlotError``
(an axis or variable the archive does not have), ``NotAnArchive``. The command calls these
functions where it does the same thing (``repose validate`` prints ``estimate``'s text,
``repose plot packing`` draws ``case_packing``).

Each function imports the stage it needs when called (numba, dask, xarray, matplotlib take
seconds); importing this module loads only the engine, for ``ParameterError``.
"""

from __future__ import annotations

import json
import math
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from engine.errors import ParameterError

from .study.errors import StudyError, StudyErrors

if TYPE_CHECKING:  # annotations only: the stages import numba, xarray, dask when called
    from typing import TypeAlias

    import xarray as xr

    from engine import Packing

    from .analysis.robustness import RobustnessReport
    from .analysis.structure import StructureResult
    from .execution.clusters import BatchCluster
    from .study.estimate import Calibration, Estimate
    from .study.loader import Study

    # an archive: the path of its netCDF file, or the Dataset itself
    ArchiveSource: TypeAlias = str | Path | xr.Dataset


__all__ = [
    "CasePacking",
    "ParameterError",
    "StudyError",
    "StudyErrors",
    "StudyEstimate",
    "case_packing",
    "compare",
    "default_archive",
    "estimate",
    "load_study",
    "open_archive",
    "override_items",
    "plot_line",
    "plot_packing",
    "plot_phase",
    "query",
    "robustness",
    "run",
]


# ------------------------------------------------------------------------------- a study
def override_items(overrides: Mapping[str, Any] | Sequence[str] | None) -> tuple[str, ...]:
    """``--set`` strings ('KEY=VALUE', the value as TOML) of overrides given as a dict
    (dotted key → Python value: ``{"grid.seed": [0, 1], "model.dt": 0.005}``) or already as
    strings. They are what the archive keeps (``study_overrides``) to rebuild its cases.

    Raises:
        TypeError: a value TOML cannot hold (None, an object).
    """
    if overrides is None:
        return ()
    if isinstance(overrides, str):
        return (overrides,)
    if not isinstance(overrides, Mapping):
        return tuple(overrides)
    return tuple(f"{key}={_toml(value, key)}" for key, value in overrides.items())


def _toml(value: Any, key: str) -> str:
    """A Python value as a TOML value (numpy scalars as their Python value)."""
    if hasattr(value, "item") and not isinstance(value, list | tuple | dict | str):
        value = value.item()
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        return repr(value) if math.isfinite(value) else ("inf" if value > 0 else "-inf")
    if isinstance(value, str):
        return json.dumps(value, ensure_ascii=False)  # a JSON string is a TOML basic string
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_toml(v, key) for v in value) + "]"
    if isinstance(value, Mapping):
        return "{" + ", ".join(f"{json.dumps(str(k))} = {_toml(v, key)}"
                               for k, v in value.items()) + "}"
    raise TypeError(f"override {key} = {value!r}: allowed: a TOML value (bool, int, float, "
                    "str, or a list or table of them)")


def load_study(source: str | Path | Study, overrides: Mapping[str, Any] | Sequence[str] | None
               = None, *, max_cases: int | None = None) -> Study:
    """Read, check and expand a study, as ``repose validate`` does.

    Args:
        source: the study file's path (a ``Path``, or a ``str`` without a line break), or the
            study's TOML text (a ``str`` with one: errors then name the file ``<string>``), or
            a ``Study`` already loaded (returned as it is when no overrides are given).
        overrides: dotted key → value (``{"grid.seed": [0, 1]}``), or ``--set`` strings
            ('KEY=VALUE'); validated like the file.
        max_cases: refuse a larger grid (default ``loader.DEFAULT_MAX_CASES``).

    Returns:
        The ``Study``: its ``cases`` (each with its ``CaseSpec`` and ids), ``grid``, and
        ``notes`` (what ``repose`` prints as ``note:``, e.g. a file value an axis replaces).

    Raises:
        StudyErrors: every problem found, each a ``StudyError`` (``file``, ``key``, ``value``,
            ``allowed``) printed as ``file: key = value — allowed: …``.
    """
    from .study import loader

    items = override_items(overrides)
    limit = loader.DEFAULT_MAX_CASES if max_cases is None else max_cases
    if isinstance(source, loader.Study):
        if not items and max_cases is None:
            return source
        return loader.loads_study(source.text, file=source.file,
                                  overrides=(*source.overrides, *items), max_cases=limit)
    if isinstance(source, str) and "\n" in source:
        return loader.loads_study(source, overrides=items, max_cases=limit)
    return loader.load_study(source, items, max_cases=limit)


def default_archive(study: Study) -> Path:
    """Where a run writes its archive by default: ``runs/<study name>.nc``."""
    return Path("runs") / f"{study.name}.nc"


def _human_time(seconds: float) -> str:
    if not math.isfinite(seconds):
        return "?"
    if seconds < 10:  # "0 s" read as no time at all
        return f"{seconds:.2g} s"
    if seconds < 120:
        return f"{seconds:.0f} s"
    if seconds < 7200:
        return f"{seconds / 60:.0f} min"
    return f"{seconds / 3600:.1f} h"


@dataclass(frozen=True)
class StudyEstimate:
    """What a study will cost (``estimate``); ``str()`` is what ``repose validate`` prints.

    Attributes:
        study: the study.
        store: the store read for finished cases and the calibration.
        workers: workers assumed side by side.
        n_distinct: distinct cases (the same case may appear twice in a grid).
        prep_steps, protocol_steps: upper bounds of the element-steps of the preparations
            (one per stage) and of the protocols; longest_steps: of the longest case.
        done: distinct cases the store already holds.
        rate: element-steps per second of one worker, ``rate_measured`` in the store or not.
        expected: the calibrated expected time of what is left (``study.estimate``).
        calibration: the store's calibration.
    """

    study: Study = field(repr=False)
    store: Path
    workers: int
    n_distinct: int
    prep_steps: float
    protocol_steps: float
    longest_steps: float
    done: int
    rate: float
    rate_measured: bool
    expected: Estimate
    calibration: Calibration = field(repr=False)

    @property
    def bound_seconds(self) -> float:
        """Upper bound of the wall time [s]: never below the longest case (no case is shared
        between workers)."""
        total = self.prep_steps + self.protocol_steps
        return max(total / self.workers, self.longest_steps) / self.rate

    def __str__(self) -> str:
        from .study.estimate import DEFAULT_RATE

        s, est, cal = self.study, self.expected, self.calibration
        axes = " × ".join(f"{a.dim} ({a.size})" for a in s.grid.axes) or "(none: one case)"
        lines = [f"{s.file}: study '{s.name}', protocol {s.protocol.name}", f"axes: {axes}",
                 f"{s.n_cases} cases" + (f" ({self.n_distinct} distinct)"
                                         if self.n_distinct != s.n_cases else ""),
                 f"{len(s.stage_ids)} preparation stages (packings shared by the cases that "
                 "differ only after preparation)"]
        if self.done:
            lines.append(f"{self.done} of {self.n_distinct} cases already finished in "
                         f"{self.store}")
        how = "measured in the store" if self.rate_measured else "assumed"
        lines.append(
            f"estimated cost: <= {self.prep_steps + self.protocol_steps:.3g} element-steps "
            f"(preparations {self.prep_steps:.3g}, {s.protocol.name} "
            f"{self.protocol_steps:.3g}); <= {_human_time(self.bound_seconds)} on "
            f"{self.workers} workers at {self.rate:.3g} element-steps/s ({how}); upper bound: "
            "every preparation to max_time, every protocol to its end (tilts stop at the "
            "avalanche)")
        if not est.n_cases:
            lines.append("expected time: nothing to run")
        elif not est.calibrated:
            lines.append(f"expected time: uncalibrated (no finished case of this kind in "
                         f"{self.store}): the upper bound above")
        else:
            rest = (f"; {', '.join(est.uncalibrated)} uncalibrated (no records): at the bound "
                    f"and {DEFAULT_RATE:.3g} element-steps/s" if est.uncalibrated else "")
            lines.append(
                f"expected time: {_human_time(est.seconds)} on {self.workers} workers for the "
                f"{est.n_cases} cases and {est.n_stages} packings to run, calibrated from "
                f"{cal.n_records} records of the store ({cal.describe()}){rest}; start-up "
                "(Numba cache, dask workers) not included")
        return "\n".join(lines)


def estimate(study: str | Path | Study, archive: str | Path | None = None, *,
             store: str | Path | None = None, workers: int | None = None) -> StudyEstimate:
    """What running the study would cost: its upper bound and its expected time, calibrated
    from the records of the store (README, "What a study will cost").

    Args:
        study: a ``Study``, or what ``load_study`` takes.
        archive: the archive a run would write (default ``default_archive``); it locates the
            store.
        store: the store (default ``<archive dir>/store``).
        workers: workers assumed (default: one per core).
    """
    from .execution.execute import default_workers
    from .execution.store import Store, default_store
    from .study.estimate import DEFAULT_RATE, StoreState, from_store
    from .study.estimate import estimate as expected_time

    study = load_study(study)
    prep = proto = longest = 0.0
    seen: set[str] = set()
    for c in study.cases:
        a, b = c.spec.element_steps()
        proto += b
        longest = max(longest, a + b)
        if c.stage_id not in seen:
            seen.add(c.stage_id)
            prep += a
    archive = Path(archive) if archive else default_archive(study)
    root = Path(store) if store else default_store(archive)
    state = StoreState()
    if Store.at(root).exists():
        state = from_store(Store.at(root), (c.case_id for c in study.cases), study.stage_ids)
    measured = state.calibration.speed()
    n = workers or default_workers()
    expected = expected_time([(c.case_id, c.stage_id, c.spec) for c in study.cases],
                             state.calibration, n, DEFAULT_RATE, state.done,
                             state.stages_done)
    return StudyEstimate(study, root, n, len({c.case_id for c in study.cases}), prep, proto,
                         longest, len(state.done), measured or DEFAULT_RATE, bool(measured),
                         expected, state.calibration)


# ------------------------------------------------------------------------------- a run
def run(study: str | Path | Study, archive: str | Path | None = None, *,
        overrides: Mapping[str, Any] | Sequence[str] | None = None,
        store: str | Path | None = None, workers: int | None = None, client: Any = None,
        cluster: str | BatchCluster | None = None, resume: bool = True,
        retry_failed: bool = False, force: bool = False, progress: bool = True) -> Any:
    """Run what is missing of a study and return its archive, as ``repose run`` does.

    The cases run on a dask LocalCluster of ``workers`` processes by default, on the cluster
    of ``client`` when one is given, or as jobs of a batch scheduler with ``cluster``
    (README, "Running on a cluster"). Finished cases are kept in the store one by one, so a
    run stopped (a kernel interrupt) resumes where it was.

    Args:
        study: a ``Study``, or what ``load_study`` takes (a path or the TOML text).
        archive: the netCDF archive to write (default ``runs/<study name>.nc``).
        overrides: applied to the study as ``load_study`` does.
        store: the store (default ``<archive dir>/store``).
        workers: LocalCluster worker processes (default: one per core); 0 runs the cases in
            this process, without dask.
        client: a ``distributed.Client``: its cluster runs the cases; it is left open.
        cluster: 'slurm', 'pbs', 'sge' or 'lsf' (its settings are dask's ``jobqueue.<kind>``
            configuration), or a ``BatchCluster`` with job bounds.
        resume: skip the cases the store holds (default); False runs them again.
        retry_failed: also run again the cases recorded as failed or unstable.
        force: replace ``archive`` even when it is not an archive of this study.
        progress: show progress (a tqdm.auto bar: a widget in Jupyter) and what goes wrong
            on stderr; False: silent.

    Returns:
        The archive, an ``xarray.Dataset`` (loaded; the file is closed).

    Raises:
        StudyErrors: a bad study or override, before any work.
        RunError: a bad path, worker count or cluster, before any work.
        Interrupted, RunStopped, CasesLost: as ``execution.execute.run_study``; the archive of
            what is done was written.
    """
    from .archive.dataset import open_archive as _open
    from .execution.clusters import BatchCluster
    from .execution.execute import run_study

    study = load_study(study, overrides)
    batch = BatchCluster(cluster) if isinstance(cluster, str) else cluster  # type: ignore[arg-type]
    target = Path(archive) if archive else default_archive(study)
    summary = run_study(study, target, store_root=store, workers=workers, resume=resume,
                        retry_failed=retry_failed, stream=sys.stderr if progress else None,
                        command=f"workflows.run({study.file!r})", force=force, batch=batch,
                        client=client, notebook=progress)
    assert summary.archive is not None  # written, or run_study raised
    return _open(summary.archive)


# ------------------------------------------------------------------------------- archives
def open_archive(path: str | Path) -> xr.Dataset:
    """An archive as an ``xarray.Dataset`` (loaded into memory, the file closed).

    Raises:
        FileNotFoundError: no such file.
        NotAnArchive: a file that is not a repose archive.
    """
    from .archive.dataset import open_archive as _open

    return _open(path)


def _dataset(archive: ArchiveSource) -> xr.Dataset:
    return open_archive(archive) if isinstance(archive, str | Path) else archive


def query(archive: ArchiveSource, where: Mapping[str, Any] | None = None,
          mean_over: Sequence[str] = (), variables: Sequence[str] = ()) -> Any:
    """``repose query``: select cases, average axes; a ``pandas.DataFrame``, one row per
    grid point left.

    Args:
        archive: an archive path or Dataset.
        where: axis → value or list of values to keep (``{"aspect": 2}``).
        mean_over: axes averaged over: ``<var>_mean``, ``_std`` (ddof = 1), ``_count``.
        variables: result variables (default: theta_s, p_d, … where present).

    Raises:
        QueryError: an axis, value or variable the archive does not have.
    """
    from .archive.query import query_archive

    return query_archive(_dataset(archive), where, mean_over, variables)


def compare(first: Any, second: Any) -> list[str]:
    """``repose compare``: the differences in results between two archives (paths or
    Datasets), one line each; empty when they are identical in results (timings and
    provenance are not compared)."""
    from .archive.compare import compare as _compare

    return _compare(_dataset(first), _dataset(second))


def robustness(archive: ArchiveSource, var: str = "theta_s", where: Mapping[str, Any] | None = None,
               alpha: float = 0.05) -> RobustnessReport:
    """``repose robustness``: the effect of each grid axis on ``var`` against the seed
    scatter, with a verdict per axis (``report.effects[i].verdict``; ``str(report)`` is the
    command's table).

    Raises:
        QueryError: a ``where`` the archive does not fit.
        ValueError: an unknown variable, or no axis but the seeds.
    """
    from .analysis import robustness as _robustness
    from .archive.query import select

    return _robustness.analyze(select(_dataset(archive), where or {}), var, alpha=alpha)


# ------------------------------------------------------------------------------- figures
def plot_phase(archive: ArchiveSource, x: str, y: str, var: str = "theta_s", *,
               where: Mapping[str, Any] | None = None, ax: Any = None) -> Any:
    """``repose plot phase``: the seed mean of ``var`` over two axes as a heat map, each cell
    with mean ± std; the other axes selected by ``where``. Returns the Axes (drawn into
    ``ax``, or a new figure)."""
    from .archive.query import select
    from .plots.figures import phase_diagram

    return phase_diagram(select(_dataset(archive), where or {}), x, y, var, ax=ax)


def plot_line(archive: ArchiveSource, x: str, var: str = "theta_s", *, hue: str | None = None,
              where: Mapping[str, Any] | None = None,
              reference: Mapping[Any, float] | None = None, ax: Any = None) -> Any:
    """``repose plot line``: ``var`` against one axis, seed mean ± std, one line per ``hue``
    value; ``reference`` (x value → value) drawn as stars. Returns the Axes."""
    from .archive.query import select
    from .plots.figures import against_axis

    return against_axis(select(_dataset(archive), where or {}), x, var, hue=hue, ax=ax,
                        reference=dict(reference) if reference else None)


@dataclass(frozen=True)
class CasePacking:
    """The prepared packing of one case of an archive, and its structure analysis.

    Attributes:
        packing: the ``engine.Packing`` read from the store.
        structure: its Delaunay analysis (P_d, ψ6, defects, surface).
        radius: the element radius r_g of the case [length].
        label: the case's axes ("aspect = 2, seed = 0"), '' when the selection names none.
    """

    packing: Packing
    structure: StructureResult
    radius: float
    label: str


def case_packing(archive: ArchiveSource, where: Mapping[str, Any] | None = None,
                 store: str | Path | None = None) -> CasePacking:
    """The packing of the one preparation ``where`` selects, from the store.

    Args:
        archive: an archive path, or a Dataset ``open_archive`` or ``run`` returned (its file
            locates the store).
        where: axis → value, down to one preparation (aspect and seed, say).
        store: the store (default ``<archive dir>/store``).

    Raises:
        QueryError: a selection of more or fewer than one packing.
        FileNotFoundError: no such packing in the store (an archive copied without it).
    """
    import numpy as np

    from engine import Packing

    from .analysis.structure import analyze_packing
    from .archive.query import QueryError, select
    from .execution.packings import load_packing
    from .execution.store import Store, default_store
    from .plots.figures import case_text

    ds = select(_dataset(archive), where or {})
    stages = sorted({str(v) for v in np.asarray(ds["stage_id"].values).ravel() if str(v)})
    if len(stages) != 1:
        raise QueryError(f"--where selects {len(stages)} packings; allowed: exactly one "
                         "(select every axis of the preparation, e.g. aspect and seed)")
    if store is None:
        source = archive if isinstance(archive, str | Path) else ds.encoding.get("source")
        if not source:
            raise QueryError("store: needed for a Dataset that was not read from a file; "
                             "allowed: the store folder (store=…)")
        store = default_store(source)
    packing = Packing.from_arrays(
        load_packing(Store.at(store).packing_path(stages[0])).arrays or {})
    return CasePacking(packing, analyze_packing(packing), packing.radius, case_text(ds))


def plot_packing(archive: ArchiveSource, where: Mapping[str, Any] | None = None, *,
                 store: str | Path | None = None, delaunay: bool = False,
                 ax: Any = None) -> Any:
    """One case's packing (``case_packing``) as the paper's Fig. 2 draws it: the elements
    with their grain bonds, or with ``delaunay`` the Delaunay bonds and defects. Returns the
    Axes (drawn into ``ax``, or a new figure)."""
    from .plots.pictures import draw_delaunay, draw_packing

    case = case_packing(archive, where, store)
    s = case.packing.state
    if delaunay:
        ax = draw_delaunay(s.pos, case.structure, ax=ax)
    else:
        ax = draw_packing(s.pos, s.grain_of, s.grain_start, case.radius, ax=ax)
    ax.set_title(case.label or case.packing.shape.name)
    return ax
