"""``repose report``: stage 5, one HTML page of an archive."""

from __future__ import annotations

import argparse
from typing import Any

from .options import _add_force


def add_parsers(sub: Any) -> None:
    """Add ``report`` to the ``repose`` sub-parsers."""
    rp = sub.add_parser("report", help="one self-contained HTML page of an archive: Θs and "
                                       "P_d tables, verdicts, figures, provenance")
    rp.add_argument("archive")
    rp.add_argument("-o", "--output", default="report.html",
                    help="the page (default report.html)")
    _add_force(rp, "report")
    rp.set_defaults(func=cmd_report)


def cmd_report(args: argparse.Namespace) -> int:
    """One self-contained HTML page of an archive (tables, verdicts, figures, provenance)."""
    from ..report.page import write_report

    print(write_report(args.archive, args.output, force=args.force))
    return 0
