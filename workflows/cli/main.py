"""The ``repose`` command: validate, run, query, plot and check the robustness of studies.

Contract: ``main(argv)`` parses the arguments (argparse), runs one command and returns its exit
code: 0 on success, 2 for a bad study file, a bad ``--set`` or a bad query (the message names
file, key, value and what is allowed), 1 for other errors. Study problems are printed one per
line on stderr, all of them. A run whose cases fail still exits 0: failures are results,
recorded in the archive with their status and reason.

Each command imports the stage it needs when it runs: numba, xarray, dask and matplotlib take
seconds to import, and ``repose --help`` or a typo should not wait for them. Nothing here is
deferred to avoid an import cycle (there is none: cli → stages → engine).

The commands live beside the stage they drive: ``study`` (validate, run), ``archive`` (query,
info, ls, compare), ``analysis`` (ordering, angles, convergence, reference, robustness),
``plots`` (plot …, animate), ``report``, ``export``; ``bench.cli`` adds ``bench``. Each module's
``add_parsers(sub)`` adds its commands; ``options`` and ``common`` hold what they share.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence

from bench.cli import add_bench_parser

from ..study.errors import StudyErrors
from . import analysis, archive, export, plots, report, study


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``repose`` (every command; each sets ``func``)."""
    p = argparse.ArgumentParser(prog="repose", description="Parameter studies of the granular "
                                "model of Olson et al.: study files in, netCDF archives out.")
    sub = p.add_subparsers(dest="command", required=True)
    for stage in (study, archive, analysis, plots, report, export):
        stage.add_parsers(sub)
    p._query_parser = sub.choices["query"]  # type: ignore[attr-defined]  # main(): intermixed
    add_bench_parser(sub)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``repose`` console script; returns the exit code."""
    parser = build_parser()
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["query"]:
        # VAR … may follow the options (repose query A.nc --mean-over seed theta_s)
        args = parser._query_parser.parse_intermixed_args(argv[1:])  # type: ignore[attr-defined]
        args.command = "query"
    else:
        args = parser.parse_args(argv)
    # after parsing: --help and a typo wait for none of them (numpy, via query and figures)
    from ..archive.query import QueryError
    from ..execution.errors import CasesLost, Interrupted, RunError, RunStopped, WriteFailed
    from ..plots.figures import PlotError
    from .streams import StdoutFailed, run_guarded, silence_stdout, stdout_closed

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
