"""The ``repose bench`` command: one parser for every benchmark, each module imported lazily.

``COMMANDS`` is the registry: a benchmark's name (its module is ``bench.NAME``) and its one-line
help. The module provides ``add_arguments(parser)`` (its options) and ``run(args) -> int`` (the
exit code); its module docstring's first paragraph is the command's description. A module is
imported when its command is parsed (``repose bench NAME …``, its ``--help`` too), never
before: ``repose --help``, ``repose run`` and ``repose bench --help`` import no benchmark (they
import numpy and more at module level). Nothing else builds a parser.
"""

from __future__ import annotations

import argparse
import importlib
from typing import Any

COMMANDS: dict[str, str] = {
    "engine": "engine element-steps/s on fixed scenes, side by side with LAMMPS",
    "accuracy": "work-precision of euler and verlet over dt: collision, trajectories, Theta_s",
    "prepare": "drop preparation schemes against the reference (structure and Theta_s within "
               "seed scatter)",
    "stability": "steps near and past the limit, extreme k_g, gamma, gamma_s; measured vs "
                 "computed limit; a 10^7-step run",
    "skips": "each skip of a scene measured against the same run without it",
    "study": "a study on 1 and 2 dask workers, cold and warm Numba cache; Table I split",
    "theta": "Theta_s by aqs against the dynamic reference, on the same piles",
    "minimizer": "the aqs tilt of Table I's piles: record_all's cost, FIRE against L-BFGS",
    "sleep": "collapse with sleeping grains against the awake collapse (V_x, slope, CPU)",
    "estimate": "validate's expected time (calibrated from the store) against the real run",
    "history": "static friction against LAMMPS gran/hooke/history: trajectories at dt, dt/2, "
               "dt/4",
    "failure": "the tilt's failure outputs (engine.failure_measures) against the tilt's own "
               "cost",
}


class _BenchmarkParser(argparse.ArgumentParser):
    """The parser of ``repose bench NAME``: its description, options and ``func`` come from
    ``bench.NAME`` when it first parses (argparse hands a sub-command's parser the words after
    the name, through ``parse_known_args``)."""

    benchmark: str | None = None  # the module still to load

    def parse_known_args(self, args=None, namespace=None):  # argparse's own signature
        if self.benchmark is not None:
            mod = importlib.import_module(f"{__package__}.{self.benchmark}")
            self.benchmark = None
            self.description = (mod.__doc__ or "").split("\n\n")[0]
            mod.add_arguments(self)
            self.set_defaults(func=mod.run)
        return super().parse_known_args(args, namespace)


def add_bench_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Add ``bench`` and its sub-commands to a ``repose`` sub-parser set (each sets ``func``
    when it parses)."""
    b = subparsers.add_parser("bench", help="performance: element-steps/s, LAMMPS side by side")
    bsub = b.add_subparsers(dest="bench_command", required=True, parser_class=_BenchmarkParser)
    for name, text in COMMANDS.items():
        bsub.add_parser(name, help=text).benchmark = name
    return b
