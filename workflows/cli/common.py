"""What the ``repose`` commands share when they run: the archive they read (``_open``), the
``-o`` they write (``_output``), ``--where`` (``_where``), the one case it selects, rebuilt
(``_locate``), and the reference values of ``--ref``/``--paper`` (``_reference``).

Each helper imports its stage inside (start-up time: see ``main``).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from typing import Any


def _open(args: argparse.Namespace) -> Any:
    """The command's archive (``NotAnArchive`` for any other file); a partial archive is said
    on stderr, with the number of missing cases."""
    from ..archive.dataset import open_archive
    from ..archive.query import missing_note

    ds = open_archive(args.archive)
    note = missing_note(ds)
    if note:
        print(f"repose {args.command}: {args.archive}: {note}", file=sys.stderr)
    return ds


def _output(args: argparse.Namespace, kind: str, *inputs: str) -> Any:
    """The command's ``-o`` checked before any work (``outputs.check``): never one of its
    inputs, never a file that is not ours of this kind unless ``--force``, in a writable
    folder."""
    from .. import outputs

    return outputs.check(args.output, kind, inputs=[args.archive, *inputs],  # type: ignore[arg-type]
                         force=args.force)


def _where(items: Sequence[str]) -> dict[str, str]:
    out = {}
    for item in items:
        if "=" not in item:
            raise ValueError(f"--where {item!r}: expected AXIS=VALUE[,VALUE…]")
        k, v = item.split("=", 1)
        out[k.strip()] = v.strip()
    return out


def _locate(args: argparse.Namespace, command: str) -> Any:
    """The one case ``--where`` selects, rebuilt from the archive's study text
    (``export.frames.locate``); said on stderr when the archive came from another code version
    (the pile is then recomputed with this one)."""
    from ..export.frames import locate

    located = locate(args.archive, _where(args.where), args.store)
    if not located.same_code:
        print(f"repose {command}: note: the archive's case id {located.archived_id[:12]} is "
              f"not this code's {located.case.case_id[:12]} (another code version): the pile "
              "is recomputed with this code", file=sys.stderr)
    return located


def _reference(refs: list[tuple[Any, float]] | None, paper: bool,
               var: str) -> dict[Any, float] | None:
    """Reference values from ``--ref LEVEL=VALUE`` options (``_level_value``), or the paper's
    for ``var``."""
    from ..analysis.reference import PAPER_TABLE1

    if refs:
        return dict(refs)
    if not paper:
        return None
    if var not in PAPER_TABLE1:
        raise SystemExit(f"reference: no paper value for {var!r}; give --ref LEVEL=VALUE "
                         f"(paper values exist for {sorted(PAPER_TABLE1)})")
    return PAPER_TABLE1[var]
