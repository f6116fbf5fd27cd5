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

def _study(args: argparse.Namespace) -> Study:
    """The command's study (``args.study``, ``--set``, ``--max-cases``); its notes (a file value
    a grid axis replaces) on stderr."""
    from ..api import load_study

    study = load_study(args.study, args.overrides, max_cases=args.max_cases)
    for note in study.notes:
        print(f"repose {args.command}: note: {note}", file=sys.stderr)
    return study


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


def _add_force(p: argparse.ArgumentParser, what: str) -> None:
    p.add_argument("--force", action="store_true",
                   help=f"replace the -o file even when it is not a repose {what} (never an "
                        "input of the command)")


def _alpha(text: str) -> float:
    """--alpha: a significance level in (0, 1) (5 read p = 0.13 as "confident yes")."""
    allowed = f"{text}: allowed: a significance level in (0, 1) (e.g. 0.01)"
    try:
        alpha = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(allowed) from None
    if not 0.0 < alpha < 1.0:  # (nan is not)
        raise argparse.ArgumentTypeError(allowed)
    return alpha


def _tolerance(text: str) -> float:
    """--tol of convergence: a finite number > 0."""
    allowed = (f"{text}: allowed: a finite number > 0 (the largest |paired change| in the "
               "variable's units)")
    try:
        tol = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(allowed) from None
    if not (math.isfinite(tol) and tol > 0.0):
        raise argparse.ArgumentTypeError(allowed)
    return tol


def _chain(text: str) -> list[int]:
    """--chain of convergence: level indices, comma-separated."""
    allowed = (f"{text!r}: allowed: two or more level indices >= 0, comma-separated, coarse to "
               "fine (e.g. 0,1,2)")
    try:
        chain = [int(x) for x in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(allowed) from None
    if len(chain) < 2 or min(chain) < 0:
        raise argparse.ArgumentTypeError(allowed)
    return chain


def _level_value(text: str) -> tuple[Any, float]:
    """--ref LEVEL=VALUE: (level, value); an integer level is an int (aspect = 2)."""
    allowed = f"{text!r}: allowed: LEVEL=VALUE with a number VALUE (e.g. 2=40)"
    key, sep, value = text.partition("=")
    key = key.strip()
    try:
        number = float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(allowed) from None
    if not sep or not key:
        raise argparse.ArgumentTypeError(allowed)
    return (int(key) if key.lstrip("-").isdigit() else key), number


def _add_set(p: argparse.ArgumentParser) -> None:
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override one value of the study by its dotted key (TOML value, e.g. "
                        "grid.seed=[0,1]); validated like the file")


def cmd_validate(args: argparse.Namespace) -> int:
    from ..api import default_archive, estimate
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
    study = _study(args)
    archive = Path(args.output) if args.output else default_archive(study)
    est = estimate(study, archive, store=args.store, workers=args.workers)
    print(est)
    problems = _path_problems(study, archive, est.store, bool(args.store),
                              bool(args.output), est.expected.n_cases > 0)
    for problem in problems:
        print(f"repose validate: {problem}", file=sys.stderr)
    return 1 if problems else 0


def _path_problems(study: Study, archive: Path, store_root: Path, store_given: bool,
                   output_given: bool, cases_to_run: bool) -> list[str]:
    """What ``repose run`` would refuse about its archive and store paths (``run_study``'s
    checks), found without making anything."""
    from ..execution.errors import RunError
    from ..execution.execute import (
        check_paths,
        check_store_folder,
        check_store_writable,
        store_label,
    )
    from ..execution.store import Store

    problems = []
    label = store_label(store_root, store_given)
    checks = [lambda: check_paths(study, archive, store_root, store_given, make=False,
                                  option="-o" if output_given else "the default -o"),
              lambda: check_store_folder(store_root, label)]
    if cases_to_run and Store.at(store_root).exists():
        checks.append(lambda: check_store_writable(
            Store.at(store_root), label))
    for check in checks:
        try:
            check()
        except RunError as e:
            problems.append(str(e))
    return problems


def _summary_target(archive: Path, study: Study, force: bool) -> Any:
    """The summary figure beside ``-o`` (``ARCHIVE.png``), checked before the run: a file
    there that is not a repose summary figure is not replaced without ``--force``."""
    from .. import outputs

    png = archive.with_suffix(".png")
    if png == archive:
        raise outputs.OutputRefused(f"-o {archive}: its summary figure would be the archive "
                                    "itself; allowed: an archive name ending .nc")
    return outputs.check(png, "summary", inputs=[study.file], force=force,
                         option="the summary figure (beside -o)")


def _summary_plot(archive: Path | None, target: Any = None) -> Path | None:
    """Θs (or P_d, or the collapse slope) against the grid, seed-averaged, next to the archive
    (``target``: its checked ``outputs.Target``; default: checked now).

    Drawn when at most two axes besides the seed remain (x: aspect if varied, else the first
    axis; the other one as line colour); None otherwise.
    """
    from .. import outputs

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
    return plots.save(ax, target if target is not None else outputs.check(
        Path(archive).with_suffix(".png"), "summary", inputs=[archive]))


def _interrupt(signum: int, frame: object) -> None:
    import signal

    raise KeyboardInterrupt(signal.Signals(signum).name)


def cmd_run(args: argparse.Namespace) -> int:
    import signal

    from ..api import default_archive
    from ..execution.execute import check_paths, default_store, run_study

    # SIGTERM (and SIGINT where a non-interactive shell ignored it) stop the run like Ctrl-C:
    # finished cases stay in the store and the archive of what is done is written
    signal.signal(signal.SIGTERM, _interrupt)
    signal.signal(signal.SIGINT, _interrupt)

    study = _study(args)
    archive = Path(args.output) if args.output else default_archive(study)
    batch = _batch_cluster(args)
    if args.dry_run:
        return _dry_run(args, study, archive, batch)
    # the archive and store paths first (run_study checks them again), then the figure beside
    store = Path(args.store) if args.store else default_store(archive)
    check_paths(study, archive, store, bool(args.store), args.force,
                option="-o" if args.output else "the default -o")
    sidecar = _summary_target(archive, study, args.force)
    stream = None if args.quiet else sys.stderr
    summary = run_study(
        study, archive, store_root=args.store, workers=args.workers, scheduler=args.scheduler,
        resume=args.resume, retry_failed=args.retry_failed, stream=stream,
        command=" ".join(["repose", *sys.argv[1:]]), archive_only=args.archive_only,
        force=args.force, batch=batch,
    )
    print(f"archive: {summary.archive}")
    plot = _summary_plot(summary.archive, sidecar)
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


def _batch_cluster(args: argparse.Namespace) -> Any:
    """The ``BatchCluster`` of ``--cluster KIND`` (None for the LocalCluster)."""
    from ..execution.errors import RunError

    if args.cluster == "local":
        for opt in ("min_jobs", "max_jobs", "shared_store"):
            if getattr(args, opt) not in (None, False):
                raise RunError(f"--{opt.replace('_', '-')} needs --cluster slurm|pbs|sge|lsf "
                               "(the jobs of a batch scheduler)")
        return None
    from ..execution.clusters import BatchCluster

    return BatchCluster(args.cluster, min_jobs=args.min_jobs or 0, max_jobs=args.max_jobs,
                        shared_store=args.shared_store)


def _dry_run(args: argparse.Namespace, study: Study, archive: Path, batch: Any) -> int:
    """``run --dry-run``: what the run would start, and a batch cluster's job script; nothing
    is run or submitted."""
    from ..execution import clusters
    from ..execution.execute import default_store, default_workers
    from ..execution.store import Store

    store_root = Path(args.store).absolute() if args.store else default_store(archive)
    ids = {c.case_id for c in study.cases}
    done = Store.at(store_root).done_ids()
    n_todo = len(ids) if not args.resume else len(ids - done)
    print(f"study {study.name}: {len(ids)} cases, {len(ids) - n_todo} already in {store_root}, "
          f"{n_todo} to run (archive {archive})")
    if batch is None:
        where = args.scheduler or (
            "this process, without dask" if args.workers == 0 else
            f"a LocalCluster of {args.workers or default_workers()} workers (1 thread each)")
        print(f"would run on {where}; nothing was run")
        return 0
    jobs = clusters.plan(batch, max(1, n_todo))
    clusters.check_store(store_root, batch)
    print(f"would run on {jobs.describe()}")
    print("job script (dask-jobqueue; not submitted, the scheduler's address is the run's):")
    print(jobs.job_script().rstrip("\n"))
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


def _output(args: argparse.Namespace, kind: str, *inputs: str) -> Any:
    """The command's ``-o`` checked before any work (``outputs.check``): never one of its
    inputs, never a file that is not ours of this kind unless ``--force``, in a writable
    folder."""
    from .. import outputs

    return outputs.check(args.output, kind, inputs=[args.archive, *inputs],  # type: ignore[arg-type]
                         force=args.force)


def _save_figure(ax: Any, ds: Any, output: Any) -> Path:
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

    out = _output(args, "figure", *getattr(args, "with_", []))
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
    print(_save_figure(ax, full, out))
    return 0


def cmd_plot_series(args: argparse.Namespace) -> int:
    from ..archive.query import select
    from ..plots import figures as plots

    out = _output(args, "figure")
    ds = select(_open(args), _where(args.where))
    ax = plots.series(ds, args.var, args.axis, args.offset, tmax=args.tmax)
    print(_save_figure(ax, ds, out))
    return 0


def cmd_plot_packing(args: argparse.Namespace) -> int:
    """Fig. 2 style picture of the packing of one case (found through its stage id)."""
    from .. import outputs
    from ..api import case_packing
    from ..plots.pictures import packing_figure

    target = _output(args, "figure")
    case = case_packing(_open(args), _where(args.where), args.store or None)
    s = case.packing.state
    shape, seed = case.packing.shape.name, case.packing.seed
    fig = packing_figure(s.pos, s.grain_of, s.grain_start, case.structure, case.radius,
                         title=f"{case.label} — {shape}" if case.label
                         else f"{shape}, seed {seed}")
    print(outputs.save_figure(fig, target))
    r = case.structure
    print(f"P_d = {100 * r.p_d:.1f} % (bulk {100 * r.p_d_bulk:.1f} %), |psi6| = "
          f"{r.psi6_global:.2f} at r_g = {case.radius:g}")
    return 0


def cmd_export(args: argparse.Namespace) -> int:
    """A case's pile as extended XYZ (OVITO, ASE) or a LAMMPS dump, recomputed on demand."""
    from dataclasses import replace

    from ..export.frames import case_frames, locate
    from ..export.xyz import write_lammps_dump, write_xyz

    target = _output(args, "export")
    located = locate(args.archive, _where(args.where), args.store)
    if located.packing_file is not None:  # an input too: never replaced
        target = replace(target, inputs=(*target.inputs, Path(located.packing_file)))
    if not located.same_code:
        print(f"repose export: note: the archive's case id {located.archived_id[:12]} is not "
              f"this code's {located.case.case_id[:12]} (another code version): the pile is "
              "recomputed with this code", file=sys.stderr)
    frames = case_frames(located, args.what)
    out = Path(args.output)
    fmt = args.format or ("lammps" if out.suffix in (".dump", ".lammpstrj") else "xyz")
    (write_lammps_dump if fmt == "lammps" else write_xyz)(target, frames)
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
    target = _output(args, "movie")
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
    out = write_animation(clip, target, fps=args.fps, dpi=args.dpi)
    print(f"{out}: {clip.n_frames} frames at {args.fps:g} fps; {clip.title}; "
          f"{clip.stamps[0]} … {clip.stamps[-1]}")
    return 0


def cmd_plot_collapse(args: argparse.Namespace) -> int:
    """The paper's Fig. 3: a collapse case's trajectories over consecutive intervals."""
    from ..export.frames import locate
    from ..plots.animation import trajectories_figure
    from ..plots.history import save_figure
    from ..plots.motion import collapse_window

    target = _output(args, "figure")
    ds = _open(args)
    located = locate(args.archive, _where(args.where), args.store)
    _note_code("plot collapse", located)
    clips = [collapse_window(located, t, args.span, args.every) for t in args.at or [200.0]]
    print(save_figure(trajectories_figure(clips), target, ds))
    return 0


def cmd_plot_creep(args: argparse.Namespace) -> int:
    """Slope and height against log t of every case of a collapse archive."""
    from ..archive.query import select
    from ..plots.creep import creep_figure
    from ..plots.history import save_figure

    target = _output(args, "figure")
    ds = _open(args)
    print(save_figure(creep_figure(select(ds, _where(args.where)), args.hue), target, ds))
    return 0


def cmd_plot_avalanche(args: argparse.Namespace) -> int:
    """The pile at Θs coloured by how far each element moved in the failing step."""
    from ..export.frames import locate
    from ..plots.animation import avalanche_figure
    from ..plots.history import save_figure
    from ..plots.motion import failing_step

    target = _output(args, "figure")
    ds = _open(args)
    located = locate(args.archive, _where(args.where), args.store)
    _note_code("plot avalanche", located)
    fig = avalanche_figure(failing_step(located), float(located.case.spec.contact.radius),
                           located.case.label())
    print(save_figure(fig, target, ds))
    return 0


def cmd_plot_history(args: argparse.Namespace) -> int:
    """Fraction displaced, kinetic energy (and the aqs residual) of one case against θ."""
    from ..plots.history import history_figure, one_case, save_figure

    target = _output(args, "figure")
    ds = _open(args)
    print(save_figure(history_figure(one_case(ds, _where(args.where))), target, ds))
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

    target = None
    if args.plot:
        from .. import outputs

        target = outputs.check(args.plot, "figure", inputs=[args.archive, args.static],
                               force=args.force)
    dynamic = select(_open(args), _where(args.where))
    static = select(open_archive(args.static), _where(args.where))
    print(format_angles(paired_angles(dynamic, static, args.var_r, args.var_s), args.alpha))
    if args.pool:
        print(f"\npooled over {', '.join(args.pool)} and the seeds:")
        print(format_angles(paired_angles(dynamic, static, args.var_r, args.var_s,
                                          pool=tuple(args.pool)), args.alpha))
    if target is not None:
        from ..plots.angles import angles_figure
        from ..plots.figures import save

        fig = angles_figure(dynamic, static, args.var_r, args.var_s)
        print(save(fig.axes[0], target))
    return 0


def cmd_convergence(args: argparse.Namespace) -> int:
    from ..analysis.convergence import convergence, format_convergence
    from ..archive.query import select

    ds = select(_open(args), _where(args.where))
    for var in args.var or ["theta_s"]:
        cells = convergence(ds, var, args.axis, args.chain, args.tol)
        print(format_convergence(cells, ds, var, args.axis, args.tol))
    return 0


def _reference(refs: list[tuple[Any, float]] | None, paper: bool,
               var: str) -> dict[Any, float] | None:
    """Reference values from ``--ref LEVEL=VALUE`` options (``_level_value``), or the paper's
    for ``var``."""
    from ..analysis.reference import PAPER_TABLE1

    if refs:
        return dict(refs)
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
    r.add_argument("--cluster", choices=("local", "slurm", "pbs", "sge", "lsf"),
                   default="local", help="where the workers come from: a LocalCluster "
                   "(default) or jobs of a batch scheduler through dask-jobqueue, set up by "
                   "dask's configuration jobqueue.KIND.* (README, 'Running on a cluster')")
    r.add_argument("--min-jobs", type=_workers_run, metavar="N",
                   help="--cluster: jobs kept while the run lasts (default 0)")
    r.add_argument("--max-jobs", type=_positive_int, metavar="N",
                   help="--cluster: jobs at most (default: as many as the cases can use)")
    r.add_argument("--shared-store", action="store_true",
                   help="--cluster: the store is shared by every job although its path looks "
                        "node-local (/tmp, tmpfs: a single-node cluster)")
    r.add_argument("--dry-run", action="store_true",
                   help="print what the run would start (with --cluster: the job script "
                        "dask-jobqueue would submit); run and submit nothing")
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
                   help="replace the -o file (and the summary figure beside it) even when it "
                        "is not an archive of this study (not a repose summary figure)")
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
            k.add_argument("--ref", action="append", metavar="X=VALUE", type=_level_value,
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
        _add_force(k, "figure")
        k.set_defaults(func=cmd_plot)

    se = psub.add_parser("series", help="a time series per axis level, offset (paper Fig. 4)")
    se.add_argument("archive")
    se.add_argument("--var", default="v_x", help="time-series variable (default v_x)")
    se.add_argument("--axis", default="aspect", help="one curve per value (default aspect)")
    se.add_argument("--offset", type=float, default=0.2, help="vertical offset between curves")
    se.add_argument("--tmax", type=float, help="draw the series up to this time [time]")
    se.add_argument("--where", action="append", default=[], metavar="AXIS=VALUE")
    se.add_argument("-o", "--output", required=True, help="figure file (.png or .pdf)")
    _add_force(se, "figure")
    se.set_defaults(func=cmd_plot_series)
    pk = psub.add_parser("packing", help="positions and Delaunay defects of one case's packing")
    pk.add_argument("archive")
    pk.add_argument("--where", action="append", default=[], metavar="AXIS=VALUE")
    pk.add_argument("--store", help="store directory (default: <archive dir>/store)")
    pk.add_argument("-o", "--output", required=True, help="figure file (.png or .pdf)")
    _add_force(pk, "figure")
    pk.set_defaults(func=cmd_plot_packing)

    av = psub.add_parser("avalanche", help="the pile at theta_s coloured by how far each "
                                           "element moved in the failing step")
    av.add_argument("archive")
    av.add_argument("--where", action="append", default=[], metavar="AXIS=VALUE",
                    help="select exactly one tilt case (every axis of the archive)")
    av.add_argument("--store", help="store directory (default: <archive dir>/store)")
    av.add_argument("-o", "--output", required=True, help="figure file (.png or .pdf)")
    _add_force(av, "figure")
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
    _add_force(co, "figure")
    co.set_defaults(func=cmd_plot_collapse)
    cr = psub.add_parser("creep", help="slope and height against log t of every collapse case "
                                       "(one column per aspect, a colour per --hue level)")
    cr.add_argument("archive")
    cr.add_argument("--hue", default="floor", help="one colour per value (default floor)")
    cr.add_argument("--where", action="append", default=[], metavar="AXIS=VALUE")
    cr.add_argument("-o", "--output", required=True, help="figure file (.png or .pdf)")
    _add_force(cr, "figure")
    cr.set_defaults(func=cmd_plot_creep)
    hi = psub.add_parser("history", help="fraction displaced, kinetic energy (aqs: residual) "
                                         "against the tilt angle, theta_s marked")
    hi.add_argument("archive")
    hi.add_argument("--where", action="append", default=[], metavar="AXIS=VALUE",
                    help="select exactly one tilt case (every axis of the archive)")
    hi.add_argument("-o", "--output", required=True, help="figure file (.png or .pdf)")
    _add_force(hi, "figure")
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
    _add_force(an, "movie")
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
    _add_force(ex, "export")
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
    _add_force(rp, "report")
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
    od.add_argument("--alpha", type=_alpha, default=0.01,
                    help="family-wise level per cell, in (0, 1) (default 0.01)")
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
    _add_force(ag, "figure")
    ag.add_argument("--pool", action="append", metavar="AXIS",
                    help="also the test with this axis pooled with the seeds (repeatable)")
    ag.add_argument("--where", action="append", default=[], metavar="AXIS=VALUE")
    ag.set_defaults(func=cmd_angles)

    cv = sub.add_parser("convergence",
                        help="does a variable converge along a refinement axis? (paired seeds)")
    cv.add_argument("archive")
    cv.add_argument("--var", action="append", help="variable (default theta_s; repeatable)")
    cv.add_argument("--axis", required=True, help="refinement axis, e.g. a zipped 'tilt' axis")
    cv.add_argument("--chain", required=True, type=_chain,
                    help="level indices along the axis, coarse to fine, e.g. 0,1,2,3")
    cv.add_argument("--tol", type=_tolerance, required=True,
                    help="largest |paired change| of the last pair that counts as converged "
                         "(> 0)")
    cv.add_argument("--where", action="append", default=[], metavar="AXIS=VALUE")
    cv.set_defaults(func=cmd_convergence)

    rf = sub.add_parser("reference", help="mean ± std per level beside reference values "
                                          "(default: the paper's Table I)")
    rf.add_argument("archive")
    rf.add_argument("--var", action="append", help="variable (default theta_s and p_d_bulk)")
    rf.add_argument("--axis", default="aspect", help="levels (default aspect)")
    rf.add_argument("--key", help="coordinate along the axis that indexes the reference "
                                  "(e.g. aspect on a zipped axis)")
    rf.add_argument("--ref", action="append", metavar="LEVEL=VALUE", type=_level_value,
                    help="reference values (default: Table I of the paper for theta_s, p_d)")
    rf.add_argument("--where", action="append", default=[], metavar="AXIS=VALUE")
    rf.set_defaults(func=cmd_reference)

    rb = sub.add_parser("robustness", help="per-axis effects against the seed scatter")
    rb.add_argument("archive")
    rb.add_argument("--var", action="append", help="variable (default: theta_s and p_d)")
    rb.add_argument("--where", action="append", default=[], metavar="AXIS=VALUE")
    rb.add_argument("--alpha", type=_alpha, default=0.05,
                    help="significance level, in (0, 1) (default 0.05)")
    rb.add_argument("--format", choices=("table", "json"), default="table")
    rb.set_defaults(func=cmd_robustness)

    add_bench_parser(sub)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``repose`` console script; returns the exit code."""
    from ..archive.query import QueryError
    from ..execution.errors import CasesLost, Interrupted, RunError, RunStopped, WriteFailed
    from ..plots.figures import PlotError
    from .streams import StdoutFailed, run_guarded, silence_stdout, stdout_closed

    parser = build_parser()
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["query"]:
        # VAR … may follow the options (repose query A.nc --mean-over seed theta_s)
        args = parser._query_parser.parse_intermixed_args(argv[1:])  # type: ignore[attr-defined]
        args.command = "query"
    else:
        args = parser.parse_args(argv)
    if stdout_closed():  # started with standard output closed (repose info A.nc >&-)
        print(f"repose {args.command}: standard output is closed, so nothing could be "
              "written; allowed: an open standard output (a terminal, a pipe, > FILE)",
              file=sys.stderr)
        return 1
    try:
        return run_guarded(args.func, args)
    except StdoutFailed as e:  # a full device, an I/O error (repose info A.nc > /dev/full)
        print(f"repose {args.command}: {e.describe()}", file=sys.stderr)
        silence_stdout()
        return 1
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
    except WriteFailed as e:  # an output that could not be written (read-only, full, gone)
        print(f"repose {args.command}: {e.describe()}", file=sys.stderr)
        return 1
    except FileNotFoundError as e:
        print(f"repose {args.command}: {e}", file=sys.stderr)
        return 2
    except Interrupted as e:  # a run stopped after writing the archive of what is done
        print(e.message(), file=sys.stderr)
        return 130
    except (RunStopped, CasesLost) as e:  # infrastructure (a write, the scheduler, workers)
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


