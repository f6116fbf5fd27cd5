"""``repose ordering``, ``angles``, ``convergence``, ``reference`` and ``robustness``: stage 4,
the analyses of an archive."""

from __future__ import annotations

import argparse
import json
import math
import sys
from typing import Any

from .common import _open, _reference, _where
from .options import _add_force, _add_where, _level_value


def add_parsers(sub: Any) -> None:
    """Add the analysis commands to the ``repose`` sub-parsers."""
    od = sub.add_parser("ordering", help="is one axis level above the others? (Mann-Whitney)")
    od.add_argument("archive")
    od.add_argument("--var", default="theta_s", help="variable (default theta_s)")
    od.add_argument("--axis", default="aspect", help="levels compared (default aspect)")
    od.add_argument("--alpha", type=_alpha, default=0.01,
                    help="family-wise level per cell, in (0, 1) (default 0.01)")
    _add_where(od)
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
    _add_where(ag)
    ag.set_defaults(func=cmd_angles)

    cv = sub.add_parser("convergence",
                        help="does a variable converge along a refinement axis? (paired seeds)")
    cv.add_argument("archive")
    cv.add_argument("--var", action="append", help="variable (default: the first headline "
                    "variable of the protocol, theta_s of a tilt; repeatable)")
    cv.add_argument("--axis", required=True, help="refinement axis, e.g. a zipped 'tilt' axis")
    cv.add_argument("--chain", required=True, type=_chain,
                    help="level indices along the axis, coarse to fine, e.g. 0,1,2,3")
    cv.add_argument("--tol", type=_tolerance, required=True,
                    help="largest |paired change| of the last pair that counts as converged "
                         "(> 0)")
    _add_where(cv)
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
    _add_where(rf)
    rf.set_defaults(func=cmd_reference)

    rb = sub.add_parser("robustness", help="per-axis effects against the seed scatter")
    rb.add_argument("archive")
    rb.add_argument("--var", action="append", help="variable (default: the first two "
                    "headline variables of the protocol, theta_s and p_d of a tilt)")
    _add_where(rb)
    rb.add_argument("--alpha", type=_alpha, default=0.05,
                    help="significance level, in (0, 1) (default 0.05)")
    rb.add_argument("--format", choices=("table", "json"), default="table")
    rb.set_defaults(func=cmd_robustness)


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
    from ..archive.query import headline, select

    ds = select(_open(args), _where(args.where))
    variables = args.var or headline(ds)[:1]
    if not variables:
        print("repose convergence: no headline variable of its protocol in the archive; give "
              "--var", file=sys.stderr)
        return 2
    for var in variables:
        cells = convergence(ds, var, args.axis, args.chain, args.tol)
        print(format_convergence(cells, ds, var, args.axis, args.tol))
    return 0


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
    from ..archive.query import headline, select

    ds = select(_open(args), _where(args.where))
    variables = args.var or headline(ds)[:2]
    if not variables:
        print("repose robustness: no headline variable of its protocol in the archive; give "
              "--var", file=sys.stderr)
        return 2
    reports = [robustness.analyze(ds, v, alpha=args.alpha) for v in variables]
    if args.format == "json":
        print(json.dumps([r.to_dict() for r in reports], indent=1))
    else:
        print(robustness.format_report(reports), end="")
    return 0
