"""The argparse types and option helpers more than one stage's commands use.

A type turns a bad value into ``argparse.ArgumentTypeError`` with what is allowed (argparse
prints it with the option's name and exits 2); an ``_add_*`` helper adds options that read the
same in every command.
"""

from __future__ import annotations

import argparse
from typing import Any


def _count(text: str, low: int) -> int:
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: allowed: an integer >= {low}") from None
    if n < low:
        raise argparse.ArgumentTypeError(f"{n}: allowed: an integer >= {low}")
    return n


def _positive_int(text: str) -> int:
    return _count(text, 1)


def _add_force(p: argparse.ArgumentParser, what: str) -> None:
    p.add_argument("--force", action="store_true",
                   help=f"replace the -o file even when it is not a repose {what} (never an "
                        "input of the command)")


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


# the -o of each kind of file a command writes from an archive (``outputs.check`` kinds)
_OUTPUT_HELP = {"figure": "figure file (.png or .pdf)",
                "movie": "animation file (.mp4 or .gif)",
                "export": "output file (.xyz, .dump)"}


def _add_where(p: argparse.ArgumentParser, one: str | None = None) -> None:
    """``--where AXIS=VALUE`` (repeatable); ``one``: what it must select exactly one of."""
    p.add_argument("--where", action="append", default=[], metavar="AXIS=VALUE",
                   help=f"select exactly one {one} (every axis of the archive)" if one else None)


def _add_store(p: argparse.ArgumentParser) -> None:
    p.add_argument("--store", help="store directory (default: <archive dir>/store)")


def _add_archive_io(p: argparse.ArgumentParser, kind: str, *, one: str | None = None,
                    store: bool = False) -> None:
    """The archive a command reads and the file of ``kind`` it writes: ``archive``,
    ``--where`` (``one``: see ``_add_where``), ``--store`` (a command that takes a case's
    packing from the store), ``-o`` and ``--force``."""
    p.add_argument("archive")
    _add_where(p, one)
    if store:
        _add_store(p)
    p.add_argument("-o", "--output", required=True, help=_OUTPUT_HELP[kind])
    _add_force(p, kind)
