"""The ``repose`` command: validate, run, query, plot and check the robustness of studies.

Contract: ``main(argv)`` parses the arguments (argparse), runs one command and returns its exit
code: 0 on success, 2 for a bad study file, a bad ``--set`` or a bad query (the message names
file, key, value and what is allowed), 1 for other errors. Study problems are printed one per
line on stderr, all of them. A run whose cases fail still exits 0: failures are results,
recorded in the archive with their status and reason.

Each command imports the stage it needs when it runs: numba, xarray, dask and matplotlib take
seconds to import, and ``repose --help`` or a typo should not wait for them. Nothing here is
deferred to avoid an import cycle (there is none: cli → stages → engine).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from bench.cli import add_bench_parser

from ..study.errors import StudyErrors

if TYPE_CHECKING:  # annotations only: the loader imports the engine (see above)
    from ..study.loader import Study

def _study(path: str, overrides: Sequence[str], max_cases: int | None = None) -> Study:
    from ..study.loader import DEFAULT_MAX_CASES, load_study

    return load_study(path, overrides, max_cases=max_cases or DEFAULT_MAX_CASES)


def _add_max_cases(p: argparse.ArgumentParser) -> None:
    p.add_argument("--max-cases", type=_positive_int, metavar="N",
                   help="expand a grid of up to N cases (default 100000; a larger grid is "
                        "refused at once with its count and estimated cost)")


def _count(text: str, low: int) -> int:
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: allowed: an integer >= {low}") from None
    if n < low:
        raise argparse.ArgumentTypeError(f"{n}: allowed: an integer >= {low}")
    return n


def _workers_run(text: str) -> int:
    """--workers of run: 0 runs here without dask."""
    return _count(text, 0)


def _positive_int(text: str) -> int:
    return _count(text, 1)


def _add_set(p: argparse.ArgumentParser) -> None:
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override one value of the study by its dotted key (TOML value, e.g. "
                        "grid.seed=[0,1]); validated like the file")


def _default_archive(study: Study) -> Path:
    return Path("runs") / f"{study.name}.nc"


def _human_time(seconds: float) -> str:
    if not math.isfinite(seconds):
        return "?"
    if seconds < 120:
        return f"{seconds:.0f} s"
    if seconds < 7200:
        return f"{seconds / 60:.0f} min"
    return f"{seconds / 3600:.1f} h"


def cmd_validate(args: argparse.Namespace) -> int:
    from ..execution.execute import default_store, default_workers
    from ..execution.packings import packing_path
    from ..execution.store import Store
    from ..study.estimate import DEFAULT_RATE, StoreState, estimate, from_store
    from ..study.schema import describe_schema

    if args.schema:
        try:
            rows = describe_schema(args.schema)
        except KeyError as e:
            print(f"repose validate: --schema {e.args[0]}", file=sys.stderr)
            return 2
        import pandas as pd

        # pandas sizes the columns (a long type such as a choice list no longer pushes the
        # rest of its row out of line); text left-aligned, as a reader scans it
        df = pd.DataFrame(rows, columns=["key", "type", "default", "description"])
        align = {c: f"{{:<{int(df[c].str.len().max())}}}".format for c in df.columns}
        text = df.to_string(index=False, justify="left", formatters=align)
        print("\n".join(line.rstrip() for line in text.splitlines()))
        return 0
    if not args.study:
        print("repose validate: a study file is needed (or --schema PROTOCOL)", file=sys.stderr)
        return 2
    study = _study(args.study, args.overrides, args.max_cases)
    axes = " × ".join(f"{a.dim} ({a.size})" for a in study.grid.axes) or "(none: one case)"
    print(f"{study.file}: study '{study.name}', protocol {study.protocol.name}")
    print(f"axes: {axes}")
    n_unique = len({c.case_id for c in study.cases})
    print(f"{study.n_cases} cases" + (f" ({n_unique} distinct)" if n_unique != study.n_cases
                                      else ""))
    stages = study.stage_ids
    prep = proto = 0.0
    seen: set[str] = set()
    for c in study.cases:
        a, b = c.spec.element_steps()
        proto += b
        if c.stage_id not in seen:
            seen.add(c.stage_id)
            prep += a
    archive = Path(args.output) if args.output else _default_archive(study)
    store_root = Path(args.store) if args.store else default_store(archive)
    state = StoreState()
    if (store_root / "cases").is_dir():
        st = Store(store_root, clean=False)
        state = from_store(st, (c.case_id for c in study.cases), stages,
                           lambda s: packing_path(st.packings_dir, s).exists())
    done, calibration = state.done, state.calibration
    rate = calibration.speed()
    how = "measured in the store" if rate else "assumed"
    rate = rate or DEFAULT_RATE
    workers = args.workers or default_workers()
    total = prep + proto
    print(f"{len(stages)} preparation stages (packings shared by the cases that differ only "
          "after preparation)")
    if done:
        print(f"{len(done)} of {n_unique} cases already finished in {store_root}")
    print(f"estimated cost: <= {total:.3g} element-steps (preparations {prep:.3g}, "
          f"{study.protocol.name} {proto:.3g}); <= {_human_time(total / rate / workers)} on "
          f"{workers} workers at {rate:.3g} element-steps/s ({how}); upper bound: every "
          "preparation to max_time, every protocol to its end (tilts stop at the avalanche)")
    est = estimate([(c.case_id, c.stage_id, c.spec) for c in study.cases], calibration,
                   workers, DEFAULT_RATE, done, state.stages_done)
    if not est.n_cases:
        print("expected time: nothing to run")
    elif not est.calibrated:
        print(f"expected time: uncalibrated (no finished case of this kind in {store_root}): "
              "the upper bound above")
    else:
        rest = (f"; {', '.join(est.uncalibrated)} uncalibrated (no records): at the bound "
                f"and {DEFAULT_RATE:.3g} element-steps/s" if est.uncalibrated else "")
        print(f"expected time: {_human_time(est.seconds)} on {workers} workers for the "
              f"{est.n_cases} cases and {est.n_stages} packings to run, calibrated from "
              f"{calibration.n_records} records of the store ({calibration.describe()}){rest}; "
              "start-up (Numba cache, dask workers) not included")
    return 0


def _summary_plot(archive: Path | None) -> Path | None:
    """Θs (or P_d, or the collapse slope) against the grid, seed-averaged, next to the archive.

    Drawn when at most two axes besides the seed remain (x: aspect if varied, else the first
    axis; the other one as line colour); None otherwise.
    """
    if archive is None:
        return None
    from ..archive.dataset import open_archive
    from ..plots import figures as plots

    ds = open_archive(archive)
    var = next((v for v in ("theta_s", "p_d", "slope_deg") if v in ds.data_vars), None)
    if var is None or int(ds[var].notnull().sum()) == 0:
        return None
    axes = [str(d) for d in ds[var].dims if d != "seed"]
    if not 1 <= len(axes) <= 2:
        return None
    x = "aspect" if "aspect" in axes else axes[0]
    hue = next((a for a in axes if a != x), None)
    ax = plots.against_axis(ds, x, var, hue=hue)
    return plots.save(ax, Path(archive).with_suffix(".png"))


def _interrupt(signum: int, frame: object) -> None:
    import signal

    raise KeyboardInterrupt(signal.Signals(signum).name)


def cmd_run(args: argparse.Namespace) -> int:
    import signal

    from ..execution.execute import run_study

    # SIGTERM (and SIGINT where a non-interactive shell ignored it) stop the run like Ctrl-C:
    # finished cases stay in the store and the archive of what is done is written
    signal.signal(signal.SIGTERM, _interrupt)
    signal.signal(signal.SIGINT, _interrupt)

    study = _study(args.study, args.overrides, args.max_cases)
    archive = Path(args.output) if args.output else _default_archive(study)
    stream = None if args.quiet else sys.stderr
    summary = run_study(
        study, archive, store_root=args.store, workers=args.workers, scheduler=args.scheduler,
        resume=args.resume, retry_failed=args.retry_failed, stream=stream,
        command=" ".join(["repose", *sys.argv[1:]]), archive_only=args.archive_only,
        force=args.force,
    )
    print(f"archive: {summary.archive}")
    plot = _summary_plot(summary.archive)
    if plot is not None:
        print(f"plot: {plot}")
    print(f"{summary.n_cases} cases: {summary.n_reused} reused, {summary.n_run} run now "
          f"({summary.n_ok} ok, {summary.n_failed} failed, {summary.n_unstable} unstable); "
          f"{summary.n_stages_prepared} packings prepared, {summary.n_stages_reused} reused; "
          f"{summary.elapsed:.1f} s")
    if summary.dashboard:
        print(f"dashboard was at {summary.dashboard}")
    for f in summary.failures[:20]:
        print(f"  {f}")
    return 0


def _open(args: argparse.Namespace) -> Any:
    """The command's archive (``NotAnArchive`` for any other file); a partial archive is said
    on stderr, with the number of missing cases."""
    from ..archive.dataset import open_archive
    from ..archive.query import missing_note

    ds = open_archive(args.archive)
    note = missing_note(ds)
    if note:
        print(f"repose {args.command}: {args.archive}: {note}", file=sys.stderr)
    return ds


def _save_figure(ax: Any, ds: Any, output: str) -> Path:
    """Save a figure, with the partial-archive note in it when cases are missing."""
    from ..archive.query import missing_note
    from ..plots import figures as plots

    note = missing_note(ds)
    if note:
        ax.figure.text(0.01, 0.005, note, fontsize=7, color="0.35", ha="left", va="bottom")
    return plots.save(ax, output)


def _where(items: Sequence[str]) -> dict[str, str]:
    out = {}
    for item in items:
        if "=" not in item:
            raise ValueError(f"--where {item!r}: expected AXIS=VALUE[,VALUE…]")
        k, v = item.split("=", 1)
        out[k.strip()] = v.strip()
    return out


def cmd_query(args: argparse.Namespace) -> int:
    from ..archive.query import format_frame, query_archive

    df = query_archive(_open(args), _where(args.where), args.mean_over, args.variables)
    sys.stdout.write(format_frame(df, args.format))
    return 0


def cmd_plot(args: argparse.Namespace) -> int:
    from ..archive.query import reduce, select
    from ..plots import figures as plots

    full = _open(args)
    ds = select(full, _where(args.where))
    if args.mean_over:
        red = reduce(ds, args.mean_over, [args.var])
        ds = red.rename({f"{args.var}_mean": args.var})
        ds[args.var].attrs = full[args.var].attrs
    if args.kind == "phase":
        ax = plots.phase_diagram(ds, args.x, args.y, args.var)
    elif args.x == "aspect_ratio":  # derived from the aspect and spacing axes (plots.aspect)
        from ..plots import aspect

        others = [(label, select(o, _where(args.where_with)))
                  for label, o in aspect.open_others(args.with_)]
        ax = aspect.against_aspect_ratio(ds, args.var, others=others,
                                         reference=_reference(args.ref, args.paper, args.var))
    else:
        ax = plots.against_axis(ds, args.x, args.var, hue=args.hue,
                                reference=_reference(args.ref, args.paper, args.var))
    print(_save_figure(ax, full, args.output))
    return 0


def cmd_plot_series(args: argparse.Namespace) -> int:
    from ..archive.query import select
    from ..plots import figures as plots

    ds = select(_open(args), _where(args.where))
    ax = plots.series(ds, args.var, args.axis, args.offset, tmax=args.tmax)
    print(_save_figure(ax, ds, args.output))
    return 0


def cmd_plot_packing(args: argparse.Namespace) -> int:
    """Fig. 2 style picture of the packing of one case (found through its stage id)."""
    import numpy as np

    from engine import Packing

    from ..analysis.structure import analyze_structure
    from ..archive.query import QueryError, select
    from ..execution.packings import load_packing, packing_path
    from ..plots.figures import case_text
    from ..plots.pictures import packing_figure

    ds = select(_open(args), _where(args.where))
    stages = sorted({str(v) for v in np.asarray(ds["stage_id"].values).ravel() if str(v)})
    if len(stages) != 1:
        raise QueryError(f"--where selects {len(stages)} packings; allowed: exactly one "
                         "(select every axis of the preparation, e.g. aspect and seed)")
    store = Path(args.store) if args.store else Path(args.archive).parent / "store"
    packing = Packing.from_arrays(
        load_packing(packing_path(store / "packings", stages[0])).arrays or {})
    s = packing.state
    result = analyze_structure(s.pos, s.grain_of, s.grain_start, planes=s.planes)
    case = case_text(ds)  # the case's axes; the structure summary is the right panel's title
    fig = packing_figure(s.pos, s.grain_of, s.grain_start, result,
                         title=f"{case} — {packing.shape.name}" if case
                         else f"{packing.shape.name}, seed {packing.seed}")
    out = Path(args.output)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=150)
    print(out)
    return 0


def cmd_export(args: argparse.Namespace) -> int:
    """A case's pile as extended XYZ (OVITO, ASE) or a LAMMPS dump, recomputed on demand."""
    from ..export.frames import case_frames, locate
    from ..export.xyz import write_lammps_dump, write_xyz

    located = locate(args.archive, _where(args.where), args.store)
    if not located.same_code:
        print(f"repose export: note: the archive's case id {located.archived_id[:12]} is not "
              f"this code's {located.case.case_id[:12]} (another code version): the pile is "
              "recomputed with this code", file=sys.stderr)
    frames = case_frames(located, args.what)
    out = Path(args.output)
    fmt = args.format or ("lammps" if out.suffix in (".dump", ".lammpstrj") else "xyz")
    (write_lammps_dump if fmt == "lammps" else write_xyz)(out, frames)
    source = located.packing_file or "prepared again (no stored packing)"
    print(f"{out}: {len(frames)} frame(s), {frames[0].pos.shape[0] if frames else 0} elements; "
          f"{located.case.label()}; packing: {source}")
    return 0


def _note_code(command: str, located: Any) -> None:
    """Say on stderr when the archive came from another code version (piles recomputed)."""
    if not located.same_code:
        print(f"repose {command}: note: the archive's case id {located.archived_id[:12]} is "
              f"not this code's {located.case.case_id[:12]} (another code version): the pile "
              "is recomputed with this code", file=sys.stderr)


def cmd_animate(args: argparse.Namespace) -> int:
    """A collapse or a tilt avalanche of one case as mp4 or GIF, displacement-coloured."""
    from ..export.frames import locate
    from ..plots.animation import write_animation, writer_for
    from ..plots.motion import avalanche_clip, collapse_clip

    writer_for(Path(args.output), args.fps)  # a bad suffix or fps before minutes of work
    _open(args)  # says so on stderr when the archive is partial
    located = locate(args.archive, _where(args.where), args.store)
    _note_code("animate", located)
    what = args.what or ("collapse" if located.case.spec.protocol.name == "collapse"
                         else "avalanche")
    if what == "collapse":
        clip = collapse_clip(located, args.archive, args.frames, args.every)
    else:
        clip = avalanche_clip(located, 60 if args.frames is None else args.frames,
                              args.every, args.until_moved, args.max_time)
    out = write_animation(clip, args.output, fps=args.fps, dpi=args.dpi)
    print(f"{out}: {clip.n_frames} frames at {args.fps:g} fps; {clip.title}; "
          f"{clip.stamps[0]} … {clip.stamps[-1]}")
    return 0


def cmd_plot_collapse(args: argparse.Namespace) -> int:
    """The paper's Fig. 3: a collapse case's trajectories over consecutive intervals."""
    from ..export.frames import locate
    from ..plots.animation import trajectories_figure
    from ..plots.history import save_figure
    from ..plots.motion import collapse_window

    ds = _open(args)
    located = locate(args.archive, _where(args.where), args.store)
    _note_code("plot collapse", located)
    clips = [collapse_window(located, t, args.span, args.every) for t in args.at or [200.0]]
    print(save_figure(trajectories_figure(clips), args.output, ds))
    return 0


def cmd_plot_creep(args: argparse.Namespace) -> int:
    """Slope and height against log t of every case of a collapse archive."""
    from ..archive.query import select
    from ..plots.creep import creep_figure
    from ..plots.history import save_figure

    ds = _open(args)
    print(save_figure(creep_figure(select(ds, _where(args.where)), args.hue), args.output, ds))
    return 0


def cmd_plot_avalanche(args: argparse.Namespace) -> int:
    """The pile at Θs coloured by how far each element moved in the failing step."""
    from ..export.frames import locate
    from ..plots.animation import avalanche_figure
    from ..plots.history import save_figure
    from ..plots.motion import failing_step

    ds = _open(args)
    located = locate(args.archive, _where(args.where), args.store)
    _note_code("plot avalanche", located)
    fig = avalanche_figure(failing_step(located), float(located.case.spec.contact.radius),
                           located.case.label())
    print(save_figure(fig, args.output, ds))
    return 0


def cmd_plot_history(args: argparse.Namespace) -> int:
    """Fraction displaced, kinetic energy (and the aqs residual) of one case against θ."""
    from ..plots.history import history_figure, one_case, save_figure

    ds = _open(args)
    print(save_figure(history_figure(one_case(ds, _where(args.where))), args.output, ds))
    return 0


def cmd_info(args: argparse.Namespace) -> int:
    from ..archive.dataset import open_archive
    from ..archive.summary import describe_archive

    sys.stdout.write(describe_archive(open_archive(args.archive), args.archive))
    return 0


def cmd_report(args: argparse.Namespace) -> int:
    """One self-contained HTML page of an archive (tables, verdicts, figures, provenance)."""
    from ..report.page import write_report

    print(write_report(args.archive, args.output, force=args.force))
    return 0


def cmd_ls(args: argparse.Namespace) -> int:
    from ..archive.summary import describe_store

    sys.stdout.write(describe_store(args.store))
    return 0


def cmd_compare(args: argparse.Namespace) -> int:
    from ..archive.compare import compare
    from ..archive.dataset import open_archive, result_variables

    a, b = open_archive(args.first), open_archive(args.second)
    diffs = compare(a, b)
    left_out = sorted(str(v) for v in [*a.coords, *a.data_vars] if v not in result_variables(a))
    if diffs:
        print(f"{args.first} and {args.second} differ in results:")
        for d in diffs:
            print(f"  {d}")
        return 1
    print(f"{args.first} and {args.second}: identical in results ({len(result_variables(a))} "
          f"variables; not compared: provenance and the wall-clock variables "
          f"{', '.join(left_out) or '(none)'})")
    return 0


def cmd_ordering(args: argparse.Namespace) -> int:
    from ..analysis.ordering import format_ordering, ordering
    from ..archive.query import select

    ds = select(_open(args), _where(args.where))
    comps, largest = ordering(ds, args.var, args.axis, alpha=args.alpha)
    print(format_ordering(comps, largest, args.var, args.axis))
    return 0


def cmd_angles(args: argparse.Namespace) -> int:
    """Θr of a collapse archive against Θs of a tilt archive of the same piles."""
    from ..analysis.angles import format_angles, paired_angles
    from ..archive.dataset import open_archive
    from ..archive.query import select

    dynamic = select(_open(args), _where(args.where))
    static = select(open_archive(args.static), _where(args.where))
    print(format_angles(paired_angles(dynamic, static, args.var_r, args.var_s), args.alpha))
    if args.pool:
        print(f"\npooled over {', '.join(args.pool)} and the seeds:")
        print(format_angles(paired_angles(dynamic, static, args.var_r, args.var_s,
                                          pool=tuple(args.pool)), args.alpha))
    if args.plot:
        from ..plots.angles import angles_figure
        from ..plots.figures import save

        fig = angles_figure(dynamic, static, args.var_r, args.var_s)
        print(save(fig.axes[0], args.plot))
    return 0


def cmd_convergence(args: argparse.Namespace) -> int:
    from ..analysis.convergence import convergence, format_convergence
    from ..archive.query import select

    ds = select(_open(args), _where(args.where))
    chain = [int(x) for x in args.chain.split(",")]
    for var in args.var or ["theta_s"]:
        cells = convergence(ds, var, args.axis, chain, args.tol)
        print(format_convergence(cells, ds, var, args.axis, args.tol))
    return 0


def _reference(refs: list[str] | None, paper: bool, var: str) -> dict[Any, float] | None:
    """Reference values from ``--ref LEVEL=VALUE`` options, or the paper's for ``var``."""
    from ..analysis.reference import PAPER_TABLE1

    if refs:
        return {int(k) if k.lstrip("-").isdigit() else k: float(v)
                for k, v in (r.split("=", 1) for r in refs)}
    if not paper:
        return None
    if var not in PAPER_TABLE1:
        raise SystemExit(f"reference: no paper value for {var!r}; give --ref LEVEL=VALUE "
                         f"(paper values exist for {sorted(PAPER_TABLE1)})")
    return PAPER_TABLE1[var]


def cmd_reference(args: argparse.Namespace) -> int:
    from ..analysis.reference import against_reference, format_reference
    from ..archive.query import select

    ds = select(_open(args), _where(args.where))
    for var in args.var or ["theta_s", "p_d_bulk"]:
        ref = _reference(args.ref, True, var)
        assert ref is not None  # with paper=True there is always one (or SystemExit)
        rows = against_reference(ds, var, args.axis, ref, key=args.key)
        print(format_reference(rows, var, args.axis))
    return 0


def cmd_robustness(args: argparse.Namespace) -> int:
    from ..analysis import robustness
    from ..archive.query import select

    ds = select(_open(args), _where(args.where))
    variables = args.var or [v for v in ("theta_s", "p_d") if v in ds.data_vars]
    if not variables:
        print("repose robustness: no theta_s or p_d in the archive; give --var",
              file=sys.stderr)
        return 2
    reports = [robustness.analyze(ds, v, alpha=args.alpha) for v in variables]
    if args.format == "json":
        print(json.dumps([r.to_dict() for r in reports], indent=1))
    else:
        print(robustness.format_report(reports), end="")
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``repose`` (subcommands validate, run, query, plot, robustness)."""
    p = argparse.ArgumentParser(prog="repose", description="Parameter studies of the granular "
                                "model of Olson et al.: study files in, netCDF archives out.")
    sub = p.add_subparsers(dest="command", required=True)

    v = sub.add_parser("validate", help="check a study file; print cases and estimated cost")
    v.add_argument("study", nargs="?", help="study file (TOML)")
    _add_set(v)
    v.add_argument("-o", "--output", help="archive the run would write (locates the store)")
    v.add_argument("--store", help="store directory (default: <archive dir>/store)")
    v.add_argument("--workers", type=_positive_int, help="workers for the time estimate")
    v.add_argument("--schema", metavar="PROTOCOL",
                   help="print every key of a study with this protocol, with type and default")
    _add_max_cases(v)
    v.set_defaults(func=cmd_validate)

    r = sub.add_parser("run", help="run what is missing of a study and write its archive")
    r.add_argument("study", help="study file (TOML)")
    r.add_argument("-o", "--output", help="archive (default runs/<study name>.nc)")
    r.add_argument("--workers", type=_workers_run, help="LocalCluster worker processes "
                   "(default: one per core; 0: run here without dask)")
    r.add_argument("--scheduler", help="address of an existing dask scheduler (tcp://…)")
    r.add_argument("--store", help="store directory (default: <archive dir>/store)")
    r.add_argument("--resume", action=argparse.BooleanOptionalAction, default=True,
                   help="skip cases already finished in the store (default; --no-resume "
                        "re-runs and replaces them)")
    r.add_argument("--archive-only", action="store_true",
                   help="run nothing: write the archive of the cases already in the store "
                        "(with REPOSE_CODE_VERSION: those an earlier code version computed)")
    r.add_argument("--retry-failed", action="store_true",
                   help="also re-run cases recorded as failed or unstable")
    r.add_argument("--force", action="store_true",
                   help="replace the -o file even when it is not an archive of this study")
    r.add_argument("-q", "--quiet", action="store_true", help="no progress output")
    _add_set(r)
    _add_max_cases(r)
    r.set_defaults(func=cmd_run)

    q = sub.add_parser("query", help="select, reduce and print an archive")
    q.add_argument("archive")
    q.add_argument("variables", nargs="*", metavar="VAR", help="result variables (default: "
                   "theta_s, p_d, … where present)")
    q.add_argument("--where", action="append", default=[], metavar="AXIS=VALUE",
                   help="keep cases with this coordinate value (V1,V2 for several)")
    q.add_argument("--mean-over", action="append", default=[], metavar="AXIS",
                   help="average over this axis (mean, std, count)")
    q.add_argument("--format", choices=("table", "csv", "json"), default="table")
    q.set_defaults(func=cmd_query)
    p._query_parser = q  # type: ignore[attr-defined]  # main() parses query intermixed

    pl = sub.add_parser("plot", help="figures of an archive (PNG or PDF)")
    psub = pl.add_subparsers(dest="kind", required=True)
    for kind, text in (("phase", "heat map of the seed mean over two axes"),
                       ("line", "a variable against one axis with error bars")):
        k = psub.add_parser(kind, help=text)
        k.add_argument("archive")
        k.add_argument("--x", required=True, help="axis along x (line: also aspect_ratio, "
                       "1 + (n - 1) spacing / 2 r_g from the aspect and spacing axes)")
        if kind == "phase":
            k.add_argument("--y", required=True, help="axis along y")
        else:
            k.add_argument("--hue", help="one line per value of this axis")
            k.add_argument("--ref", action="append", metavar="X=VALUE",
                           help="reference values drawn as stars")
            k.add_argument("--paper", action="store_true",
                           help="draw the paper's Table I values of the variable as stars")
            k.add_argument("--with", dest="with_", action="append", default=[],
                           metavar="ARCHIVE", help="--x aspect_ratio: add the lines of another "
                           "archive (one per value of its remaining axis)")
            k.add_argument("--where-with", action="append", default=[], metavar="AXIS=VALUE",
                           help="selection of the --with archives")
        k.add_argument("--var", default="theta_s", help="variable (default theta_s)")
        k.add_argument("--where", action="append", default=[], metavar="AXIS=VALUE")
        k.add_argument("--mean-over", action="append", default=[], metavar="AXIS",
                       help="average these axes first (not the seed axis: it is the spread)")
        k.add_argument("-o", "--output", required=True, help="figure file (.png or .pdf)")
        k.set_defaults(func=cmd_plot)

    se = psub.add_parser("series", help="a time series per axis level, offset (paper Fig. 4)")
    se.add_argument("archive")
    se.add_argument("--var", default="v_x", help="time-series variable (default v_x)")
    se.add_argument("--axis", default="aspect", help="one curve per value (default aspect)")
    se.add_argument("--offset", type=float, default=0.2, help="vertical offset between curves")
    se.add_argument("--tmax", type=float, help="draw the series up to this time [time]")
    se.add_argument("--where", action="append", default=[], metavar="AXIS=VALUE")
    se.add_argument("-o", "--output", required=True, help="figure file (.png or .pdf)")
    se.set_defaults(func=cmd_plot_series)
    pk = psub.add_parser("packing", help="positions and Delaunay defects of one case's packing")
    pk.add_argument("archive")
    pk.add_argument("--where", action="append", default=[], metavar="AXIS=VALUE")
    pk.add_argument("--store", help="store directory (default: <archive dir>/store)")
    pk.add_argument("-o", "--output", required=True, help="figure file (.png or .pdf)")
    pk.set_defaults(func=cmd_plot_packing)

    av = psub.add_parser("avalanche", help="the pile at theta_s coloured by how far each "
                                           "element moved in the failing step")
    av.add_argument("archive")
    av.add_argument("--where", action="append", default=[], metavar="AXIS=VALUE",
                    help="select exactly one tilt case (every axis of the archive)")
    av.add_argument("--store", help="store directory (default: <archive dir>/store)")
    av.add_argument("-o", "--output", required=True, help="figure file (.png or .pdf)")
    av.set_defaults(func=cmd_plot_avalanche)
    co = psub.add_parser("collapse", help="a collapse case's trajectories over consecutive "
                                          "intervals, re-run (paper Fig. 3)")
    co.add_argument("archive")
    co.add_argument("--where", action="append", default=[], metavar="AXIS=VALUE",
                    help="select exactly one collapse case (every axis of the archive)")
    co.add_argument("--store", help="store directory (default: <archive dir>/store)")
    co.add_argument("--at", type=float, action="append", metavar="T",
                    help="start of an interval [time] (repeatable: one panel each; default 200)")
    co.add_argument("--span", type=float, default=20.0, help="interval length [time] (20)")
    co.add_argument("--every", type=float, default=1.0, help="trajectory sampling [time] (1)")
    co.add_argument("-o", "--output", required=True, help="figure file (.png or .pdf)")
    co.set_defaults(func=cmd_plot_collapse)
    cr = psub.add_parser("creep", help="slope and height against log t of every collapse case "
                                       "(one column per aspect, a colour per --hue level)")
    cr.add_argument("archive")
    cr.add_argument("--hue", default="floor", help="one colour per value (default floor)")
    cr.add_argument("--where", action="append", default=[], metavar="AXIS=VALUE")
    cr.add_argument("-o", "--output", required=True, help="figure file (.png or .pdf)")
    cr.set_defaults(func=cmd_plot_creep)
    hi = psub.add_parser("history", help="fraction displaced, kinetic energy (aqs: residual) "
                                         "against the tilt angle, theta_s marked")
    hi.add_argument("archive")
    hi.add_argument("--where", action="append", default=[], metavar="AXIS=VALUE",
                    help="select exactly one tilt case (every axis of the archive)")
    hi.add_argument("-o", "--output", required=True, help="figure file (.png or .pdf)")
    hi.set_defaults(func=cmd_plot_history)

    an = sub.add_parser("animate", help="a collapse or a tilt avalanche of one case as mp4 "
                                        "(ffmpeg) or GIF, coloured by displacement")
    an.add_argument("archive")
    an.add_argument("--where", action="append", default=[], metavar="AXIS=VALUE",
                    help="select exactly one case (every axis of the archive)")
    an.add_argument("--what", choices=("collapse", "avalanche"),
                    help="default: collapse for a collapse study, avalanche for a tilt")
    an.add_argument("--frames", type=_positive_int,
                    help="number of frames (avalanche: default 60; collapse: default every "
                    "sample of the archived trajectory windows, or 60 with --every)")
    an.add_argument("--every", type=float, metavar="DT",
                    help="time between frames [time] (avalanche: default from --until-moved; "
                    "collapse: re-run from the stored packing with frames DT apart from t = 0)")
    an.add_argument("--until-moved", type=float, default=2.0, metavar="D",
                    help="avalanche without --every: the frames span the time until some "
                    "element moved D r_g (default 2), or until the pile, moved past the "
                    "detector's d*, is at rest again")
    an.add_argument("--max-time", type=float, default=5000.0, metavar="T",
                    help="avalanche without --every: at most this long [time] (default 5000)")
    an.add_argument("--fps", type=float, default=10.0, help="frames per second (default 10)")
    an.add_argument("--dpi", type=float, default=100.0, help="resolution (default 100)")
    an.add_argument("--store", help="store directory (default: <archive dir>/store)")
    an.add_argument("-o", "--output", required=True, help="animation file (.mp4 or .gif)")
    an.set_defaults(func=cmd_animate)

    ex = sub.add_parser("export", help="a case's pile for OVITO/ASE (extended XYZ) or LAMMPS "
                                       "tools: prepared, before/after theta_s, collapse frames")
    ex.add_argument("archive")
    ex.add_argument("--what", choices=("prepared", "before", "after", "collapse"),
                    default="prepared", help="prepared pile (default); the tilted pile at "
                    "theta_stable (before) or when the avalanche was detected (after); every "
                    "sample of the collapse trajectory windows (collapse)")
    ex.add_argument("--where", action="append", default=[], metavar="AXIS=VALUE",
                    help="select exactly one case (every axis of the archive)")
    ex.add_argument("--store", help="store directory (default: <archive dir>/store)")
    ex.add_argument("--format", choices=("xyz", "lammps"),
                    help="default: from the suffix (.dump/.lammpstrj: lammps, else xyz)")
    ex.add_argument("-o", "--output", required=True, help="output file (.xyz, .dump)")
    ex.set_defaults(func=cmd_export)

    inf = sub.add_parser("info", help="what an archive holds: axes, cases by status, "
                                      "variables, provenance")
    inf.add_argument("archive")
    inf.set_defaults(func=cmd_info)
    rp = sub.add_parser("report", help="one self-contained HTML page of an archive: Θs and "
                                       "P_d tables, verdicts, figures, provenance")
    rp.add_argument("archive")
    rp.add_argument("-o", "--output", default="report.html",
                    help="the page (default report.html)")
    rp.add_argument("--force", action="store_true",
                    help="replace the -o file even when it is not a repose report")
    rp.set_defaults(func=cmd_report)
    ls = sub.add_parser("ls", help="what a store holds: cases per study and code version, "
                                   "packings, sizes")
    ls.add_argument("store", nargs="?", default="runs/store",
                    help="store directory (default runs/store)")
    ls.set_defaults(func=cmd_ls)

    cp = sub.add_parser("compare", help="are two archives identical in results? (exit 0 if so, "
                                        "1 if not; timings and provenance left out)")
    cp.add_argument("first")
    cp.add_argument("second")
    cp.set_defaults(func=cmd_compare)

    od = sub.add_parser("ordering", help="is one axis level above the others? (Mann-Whitney)")
    od.add_argument("archive")
    od.add_argument("--var", default="theta_s", help="variable (default theta_s)")
    od.add_argument("--axis", default="aspect", help="levels compared (default aspect)")
    od.add_argument("--alpha", type=float, default=0.01, help="family-wise level per cell")
    od.add_argument("--where", action="append", default=[], metavar="AXIS=VALUE")
    od.set_defaults(func=cmd_ordering)

    ag = sub.add_parser("angles", help="Theta_r (collapse) against Theta_s (tilt) of the same "
                                       "piles: paired Wilcoxon test of Theta_r < Theta_s")
    ag.add_argument("archive", help="the collapse archive (Theta_r: --var-r)")
    ag.add_argument("static", help="the tilt archive of the same piles (Theta_s: --var-s)")
    ag.add_argument("--var-r", default="slope_deg", help="dynamic angle (default slope_deg)")
    ag.add_argument("--var-s", default="theta_s", help="static angle (default theta_s)")
    ag.add_argument("--alpha", type=float, default=0.01, help="family-wise level (0.01)")
    ag.add_argument("--plot", metavar="FILE", help="also the figure, one point per pile")
    ag.add_argument("--pool", action="append", metavar="AXIS",
                    help="also the test with this axis pooled with the seeds (repeatable)")
    ag.add_argument("--where", action="append", default=[], metavar="AXIS=VALUE")
    ag.set_defaults(func=cmd_angles)

    cv = sub.add_parser("convergence",
                        help="does a variable converge along a refinement axis? (paired seeds)")
    cv.add_argument("archive")
    cv.add_argument("--var", action="append", help="variable (default theta_s; repeatable)")
    cv.add_argument("--axis", required=True, help="refinement axis, e.g. a zipped 'tilt' axis")
    cv.add_argument("--chain", required=True,
                    help="level indices along the axis, coarse to fine, e.g. 0,1,2,3")
    cv.add_argument("--tol", type=float, required=True,
                    help="largest |paired change| of the last pair that counts as converged")
    cv.add_argument("--where", action="append", default=[], metavar="AXIS=VALUE")
    cv.set_defaults(func=cmd_convergence)

    rf = sub.add_parser("reference", help="mean ± std per level beside reference values "
                                          "(default: the paper's Table I)")
    rf.add_argument("archive")
    rf.add_argument("--var", action="append", help="variable (default theta_s and p_d_bulk)")
    rf.add_argument("--axis", default="aspect", help="levels (default aspect)")
    rf.add_argument("--key", help="coordinate along the axis that indexes the reference "
                                  "(e.g. aspect on a zipped axis)")
    rf.add_argument("--ref", action="append", metavar="LEVEL=VALUE",
                    help="reference values (default: Table I of the paper for theta_s, p_d)")
    rf.add_argument("--where", action="append", default=[], metavar="AXIS=VALUE")
    rf.set_defaults(func=cmd_reference)

    rb = sub.add_parser("robustness", help="per-axis effects against the seed scatter")
    rb.add_argument("archive")
    rb.add_argument("--var", action="append", help="variable (default: theta_s and p_d)")
    rb.add_argument("--where", action="append", default=[], metavar="AXIS=VALUE")
    rb.add_argument("--alpha", type=float, default=0.05, help="significance level (0.05)")
    rb.add_argument("--format", choices=("table", "json"), default="table")
    rb.set_defaults(func=cmd_robustness)

    add_bench_parser(sub)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``repose`` console script; returns the exit code."""
    from ..archive.query import QueryError
    from ..execution.errors import Interrupted, RunError, RunStopped
    from ..plots.figures import PlotError

    parser = build_parser()
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["query"]:
        # VAR … may follow the options (repose query A.nc --mean-over seed theta_s)
        args = parser._query_parser.parse_intermixed_args(argv[1:])  # type: ignore[attr-defined]
        args.command = "query"
    else:
        args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except BrokenPipeError:
        # the reader went away (repose query … | head -1): stop quietly; stdout goes to
        # /dev/null so the interpreter's final flush does not raise again
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 141  # 128 + SIGPIPE, what a shell reports for a writer killed by the pipe
    except StudyErrors as e:
        for err in e.errors:
            print(str(err), file=sys.stderr)
        print(f"{len(e.errors)} problem(s); nothing was run", file=sys.stderr)
        return 2
    except RunError as e:
        print(f"repose {args.command}: {e}", file=sys.stderr)
        return 1
    except (QueryError, PlotError) as e:
        print(f"repose {args.command}: {e}", file=sys.stderr)
        return 2
    except FileNotFoundError as e:
        print(f"repose {args.command}: {e}", file=sys.stderr)
        return 2
    except Interrupted as e:  # a run stopped after writing the archive of what is done
        print(e.message(), file=sys.stderr)
        return 130
    except RunStopped as e:  # a store or archive write failed (full disk): said in one line
        print(f"repose {args.command}: {e.message()}", file=sys.stderr)
        return 1
    except KeyboardInterrupt as e:
        what = f" ({e})" if str(e) else ""
        extra = ("; finished cases are in the store (nothing else was written), run again "
                 "to resume") if args.command == "run" else ""
        print(f"repose {args.command}: interrupted{what}{extra}", file=sys.stderr)
        return 130
    except ValueError as e:
        print(f"repose {args.command}: {e}", file=sys.stderr)
        return 2


