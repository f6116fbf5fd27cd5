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
