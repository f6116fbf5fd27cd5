"""``repose export``: stage 5, a case's pile as extended XYZ or a LAMMPS dump."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from .common import _locate, _output
from .options import _add_archive_io


def add_parsers(sub: Any) -> None:
    """Add ``export`` to the ``repose`` sub-parsers."""
    ex = sub.add_parser("export", help="a case's pile for OVITO/ASE (extended XYZ) or LAMMPS "
                                       "tools: prepared, before/after theta_s, collapse frames")
    _add_archive_io(ex, "export", one="case", store=True)
    # export.frames.WHAT (Protocol.export), written out as animate's --what is
    ex.add_argument("--what", choices=("prepared", "before", "after", "collapse"),
                    default="prepared", help="prepared pile (default); the tilted pile at "
                    "theta_stable (before) or when the avalanche was detected (after); every "
                    "sample of the collapse trajectory windows (collapse)")
    ex.add_argument("--format", choices=("xyz", "lammps"),
                    help="default: from the suffix (.dump/.lammpstrj: lammps, else xyz)")
    ex.set_defaults(func=cmd_export)


def cmd_export(args: argparse.Namespace) -> int:
    """A case's pile as extended XYZ (OVITO, ASE) or a LAMMPS dump, recomputed on demand."""
    from dataclasses import replace

    from ..export.frames import case_frames
    from ..export.xyz import write_lammps_dump, write_xyz

    target = _output(args, "export")
    located = _locate(args, "export")
    if located.packing_file is not None:  # an input too: never replaced
        target = replace(target, inputs=(*target.inputs, Path(located.packing_file)))
    frames = case_frames(located, args.what)
    out = Path(args.output)
    fmt = args.format or ("lammps" if out.suffix in (".dump", ".lammpstrj") else "xyz")
    (write_lammps_dump if fmt == "lammps" else write_xyz)(target, frames)
    source = located.packing_file or "prepared again (no stored packing)"
    print(f"{out}: {len(frames)} frame(s), {frames[0].pos.shape[0] if frames else 0} elements; "
          f"{located.case.label()}; packing: {source}")
    return 0
