"""``repose validate`` and ``repose run``: stage 1 (the study file) and stage 2 (its run)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

from .options import _add_store, _count, _positive_int

if TYPE_CHECKING:  # annotations only: the loader imports the engine (see main)
    from ..study.loader import Study


def add_parsers(sub: Any) -> None:
    """Add ``validate`` and ``run`` to the ``repose`` sub-parsers."""
    v = sub.add_parser("validate", help="check a study file; print cases and estimated cost")
    v.add_argument("study", nargs="?", help="study file (TOML)")
    _add_set(v)
    v.add_argument("-o", "--output", help="archive the run would write (locates the store)")
    _add_store(v)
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
    _add_store(r)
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


def _workers_run(text: str) -> int:
    """--workers of run: 0 runs here without dask."""
    return _count(text, 0)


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
    """The first headline variable of the archive's protocol (Θs of a tilt, the slope of a
    collapse, P_d of a packing: ``archive.query.headline``) against the grid, seed-averaged,
    next to the archive (``target``: its checked ``outputs.Target``; default: checked now).

    Drawn when at most two axes besides the seed remain (x: aspect if varied, else the first
    axis; the other one as line colour); None otherwise.
    """
    from .. import outputs

    if archive is None:
        return None
    from ..archive.dataset import open_archive
    from ..archive.query import headline
    from ..plots import figures as plots

    ds = open_archive(archive)
    var = next(iter(headline(ds)), None)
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
