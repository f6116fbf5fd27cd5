"""``repose plot …`` and ``repose animate``: stage 5, the figures and movies of an archive."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING, Any

from .common import _locate, _open, _output, _reference, _where
from .options import _add_archive_io, _level_value, _positive_int

if TYPE_CHECKING:
    import xarray as xr


def add_parsers(sub: Any) -> None:
    """Add ``plot`` (and its kinds) and ``animate`` to the ``repose`` sub-parsers."""
    pl = sub.add_parser("plot", help="figures of an archive (PNG or PDF)")
    psub = pl.add_subparsers(dest="kind", required=True)
    for kind, text in (("phase", "heat map of the seed mean over two axes"),
                       ("line", "a variable against one axis with error bars")):
        k = psub.add_parser(kind, help=text)
        _add_archive_io(k, "figure")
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
        k.add_argument("--mean-over", action="append", default=[], metavar="AXIS",
                       help="average these axes first (not the seed axis: it is the spread)")
        k.set_defaults(func=cmd_plot)

    se = psub.add_parser("series", help="a time series per axis level, offset (paper Fig. 4)")
    _add_archive_io(se, "figure")
    se.add_argument("--var", default="v_x", help="time-series variable (default v_x)")
    se.add_argument("--axis", default="aspect", help="one curve per value (default aspect)")
    se.add_argument("--offset", type=float, default=0.2, help="vertical offset between curves")
    se.add_argument("--tmax", type=float, help="draw the series up to this time [time]")
    se.set_defaults(func=cmd_plot_series)
    pk = psub.add_parser("packing", help="positions and Delaunay defects of one case's packing")
    _add_archive_io(pk, "figure", store=True)
    pk.set_defaults(func=cmd_plot_packing)

    av = psub.add_parser("avalanche", help="the pile at theta_s coloured by how far each "
                                           "element moved in the failing step")
    _add_archive_io(av, "figure", one="tilt case", store=True)
    av.set_defaults(func=cmd_plot_avalanche)
    co = psub.add_parser("collapse", help="a collapse case's trajectories over consecutive "
                                          "intervals, re-run (paper Fig. 3)")
    _add_archive_io(co, "figure", one="collapse case", store=True)
    co.add_argument("--at", type=float, action="append", metavar="T",
                    help="start of an interval [time] (repeatable: one panel each; default 200)")
    co.add_argument("--span", type=float, default=20.0, help="interval length [time] (20)")
    co.add_argument("--every", type=float, default=1.0, help="trajectory sampling [time] (1)")
    co.set_defaults(func=cmd_plot_collapse)
    cr = psub.add_parser("creep", help="slope and height against log t of every collapse case "
                                       "(one column per aspect, a colour per --hue level)")
    _add_archive_io(cr, "figure")
    cr.add_argument("--hue", default="floor", help="one colour per value (default floor)")
    cr.set_defaults(func=cmd_plot_creep)
    hi = psub.add_parser("history", help="fraction displaced, kinetic energy (aqs: residual) "
                                         "against the tilt angle, theta_s marked")
    _add_archive_io(hi, "figure", one="tilt case")
    hi.set_defaults(func=cmd_plot_history)

    an = sub.add_parser("animate", help="a collapse or a tilt avalanche of one case as mp4 "
                                        "(ffmpeg) or GIF, coloured by displacement")
    _add_archive_io(an, "movie", one="case", store=True)
    # the states of plots.motion.WHAT (Protocol.animate), written out so that --help needs no
    # engine import; tests/workflows/test_protocol_registry.py checks that they agree
    an.add_argument("--what", choices=("collapse", "avalanche"),
                    help="default: the first its protocol makes (collapse for a collapse "
                    "study, avalanche for a tilt)")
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
    an.set_defaults(func=cmd_animate)


def _save_figure(ax: Any, ds: xr.Dataset, output: Any) -> Path:
    """Save a figure, with the partial-archive note in it when cases are missing."""
    from ..archive.query import missing_note
    from ..plots import figures as plots

    note = missing_note(ds)
    if note:
        ax.figure.text(0.01, 0.005, note, fontsize=7, color="0.35", ha="left", va="bottom")
    return plots.save(ax, output)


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


def cmd_animate(args: argparse.Namespace) -> int:
    """A collapse or a tilt avalanche of one case as mp4 or GIF, displacement-coloured."""
    from ..plots.animation import write_animation, writer_for
    from ..plots.motion import animate_state, avalanche_clip, collapse_clip

    writer_for(Path(args.output), args.fps)  # a bad suffix or fps before minutes of work
    target = _output(args, "movie")
    _open(args)  # says so on stderr when the archive is partial
    located = _locate(args, "animate")
    what = animate_state(located, args.what)  # by default the protocol's (Protocol.animate)
    if what == "collapse":  # a state (--what), not the protocol's name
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
    from ..plots.animation import trajectories_figure
    from ..plots.history import save_figure
    from ..plots.motion import collapse_window

    target = _output(args, "figure")
    ds = _open(args)
    located = _locate(args, "plot collapse")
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
    from ..plots.animation import avalanche_figure
    from ..plots.history import save_figure
    from ..plots.motion import failing_step

    target = _output(args, "figure")
    ds = _open(args)
    located = _locate(args, "plot avalanche")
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
