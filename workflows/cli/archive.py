"""``repose query``, ``info``, ``ls`` and ``compare``: stage 3, the archive and the store."""

from __future__ import annotations

import argparse
import sys
from typing import Any

from .common import _open, _where


def add_parsers(sub: Any) -> None:
    """Add ``query``, ``info``, ``ls`` and ``compare`` to the ``repose`` sub-parsers."""
    q = sub.add_parser("query", help="select, reduce and print an archive")
    q.add_argument("archive")
    q.add_argument("variables", nargs="*", metavar="VAR", help="result variables (default: "
                   "the protocol's headline variables present, theta_s, p_d, … of a tilt)")
    q.add_argument("--where", action="append", default=[], metavar="AXIS=VALUE",
                   help="keep cases with this coordinate value (V1,V2 for several)")
    q.add_argument("--mean-over", action="append", default=[], metavar="AXIS",
                   help="average over this axis (mean, std, count)")
    q.add_argument("--format", choices=("table", "csv", "json"), default="table")
    q.set_defaults(func=cmd_query)

    inf = sub.add_parser("info", help="what an archive holds: axes, cases by status, "
                                      "variables, provenance")
    inf.add_argument("archive")
    inf.set_defaults(func=cmd_info)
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


def cmd_query(args: argparse.Namespace) -> int:
    from ..archive.query import format_frame, query_archive

    df = query_archive(_open(args), _where(args.where), args.mean_over, args.variables)
    sys.stdout.write(format_frame(df, args.format))
    return 0


def cmd_info(args: argparse.Namespace) -> int:
    from ..archive.dataset import open_archive
    from ..archive.summary import describe_archive

    sys.stdout.write(describe_archive(open_archive(args.archive), args.archive))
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
