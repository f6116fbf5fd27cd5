"""The ``repose bench`` command: one parser for every benchmark.

A benchmark module registers by appearing in ``COMMANDS`` and providing ``HELP`` (one line),
``add_arguments(parser)`` (its options) and ``run(args) -> int`` (the exit code); its module
docstring's first paragraph is the command's description. Nothing else builds a parser.
"""

from __future__ import annotations

import argparse
from types import ModuleType
from typing import Any

from . import (
    accuracy,
    engine,
    estimate,
    failure,
    history,
    minimizer,
    prepare,
    skips,
    sleep,
    stability,
    study,
    theta,
)

COMMANDS: dict[str, ModuleType] = {
    "engine": engine,
    "accuracy": accuracy,
    "prepare": prepare,
    "stability": stability,
    "skips": skips,
    "study": study,
    "theta": theta,
    "minimizer": minimizer,
    "sleep": sleep,
    "estimate": estimate,
    "history": history,
    "failure": failure,
}


def add_bench_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Add ``bench`` and its sub-commands to a ``repose`` sub-parser set (each sets ``func``)."""
    b = subparsers.add_parser("bench", help="performance: element-steps/s, LAMMPS side by side")
    bsub = b.add_subparsers(dest="bench_command", required=True)
    for name, mod in COMMANDS.items():
        p = bsub.add_parser(name, help=mod.HELP, description=(mod.__doc__ or "").split("\n\n")[0])
        mod.add_arguments(p)
        p.set_defaults(func=mod.run)
    return b
