"""Extended XYZ and LAMMPS dump writers for a 2D pile (numpy only, no engine import).

Extended XYZ (the format ASE and OVITO read): per frame a line with the element count, a
comment line of ``key=value`` pairs, then one line per element. The comment line declares the
columns, ``Properties=species:S:1:pos:R:3:radius:R:1:grain:I:1:velo:R:3:orientation:R:1``
(name:type:count; S text, R real, I integer), the box as ``Lattice="Lx 0 0 0 Ly 0 0 0 Lz"``
(three cell vectors, row after row) and ``pbc="F F F"`` (the walls bound the box), and
``software="repose export"`` (what marks the file as ours: ``outputs``; ASE keeps it in
``atoms.info``). The pile is
2D: z = 0, the third cell vector is one element diameter deep. Species are chemical symbols
because ASE maps them to atomic numbers: ``C`` for the elements of grains, ``X`` (ASE's dummy
atom) for the immobile wall elements (grain id -1). Reals are written with 17 significant
digits, so a reader gets the state's float64 values back exactly.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TextIO

import numpy as np
from numpy.typing import NDArray

from .. import outputs

GRAIN_SPECIES = "C"
WALL_SPECIES = "X"
PROPERTIES = "species:S:1:pos:R:3:radius:R:1:grain:I:1:velo:R:3:orientation:R:1"


@dataclass(frozen=True)
class Frame:
    """One picture of the pile (paper units).

    Attributes:
        pos: (n, 2) element centres [length].
        vel: (n, 2) element velocities [length/time].
        grain: (n,) grain of each element, -1 for wall elements.
        orientation: (n,) the angle of the element's grain body frame [rad] (0 for walls).
        radius: element radius r_g [length].
        box: (width, height) of the container [length].
        info: further ``key=value`` pairs of the comment line (time [time], theta [degree], …).
    """

    pos: NDArray[np.float64]
    vel: NDArray[np.float64]
    grain: NDArray[np.int64]
    orientation: NDArray[np.float64]
    radius: float
    box: tuple[float, float]
    info: Mapping[str, float | int | str] = field(default_factory=dict)


def _real(x: float) -> str:
    return repr(float(x))


def _info_value(v: float | int | str) -> str:
    if isinstance(v, str):
        return '"' + v.replace('"', "'") + '"'
    if isinstance(v, float | np.floating):
        return _real(v)
    return str(int(v))


def write_frame_xyz(f: TextIO, frame: Frame) -> None:
    """Append one extended-XYZ frame to an open text file."""
    n = frame.pos.shape[0]
    w, h = frame.box
    depth = 2.0 * frame.radius
    head = [f'Lattice="{_real(w)} 0 0 0 {_real(h)} 0 0 0 {_real(depth)}"',
            f"Properties={PROPERTIES}", 'pbc="F F F"', outputs.EXPORT_MARK]
    head += [f"{k}={_info_value(v)}" for k, v in frame.info.items()]
    f.write(f"{n}\n{' '.join(head)}\n")
    r = _real(frame.radius)
    for i in range(n):
        g = int(frame.grain[i])
        f.write(f"{GRAIN_SPECIES if g >= 0 else WALL_SPECIES} {_real(frame.pos[i, 0])} "
                f"{_real(frame.pos[i, 1])} 0 {r} {g} {_real(frame.vel[i, 0])} "
                f"{_real(frame.vel[i, 1])} 0 {_real(frame.orientation[i])}\n")


def write_xyz(path: str | Path | outputs.Target, frames: Iterable[Frame]) -> Path:
    """Write frames to an extended XYZ file (a trajectory when there are several), through the
    guarded writer (``outputs``)."""

    def produce(tmp: Path) -> None:
        with open(tmp, "w", encoding="ascii") as f:
            for fr in frames:
                write_frame_xyz(f, fr)

    return outputs.as_target(path, "export").write(produce)


def write_lammps_dump(path: str | Path | outputs.Target, frames: Iterable[Frame]) -> Path:
    """Write frames as a LAMMPS text dump (``ITEM: ATOMS id type mol x y z radius vx vy vz
    orientation``; type 1 grain element, 2 wall element; mol = grain id + 1, 0 for walls), which
    OVITO and the LAMMPS tools read; TIMESTEP is the frame number. Through the guarded writer
    (``outputs``), which knows the file as ours by that ATOMS header."""
    return outputs.as_target(path, "export").write(lambda tmp: _dump(tmp, frames))


def _dump(path: Path, frames: Iterable[Frame]) -> None:
    with open(path, "w", encoding="ascii") as f:
        for k, fr in enumerate(frames):
            n = fr.pos.shape[0]
            w, h = fr.box
            f.write(f"ITEM: TIMESTEP\n{k}\nITEM: NUMBER OF ATOMS\n{n}\n"
                    f"ITEM: BOX BOUNDS ff ff ff\n0 {_real(w)}\n0 {_real(h)}\n"
                    f"{_real(-fr.radius)} {_real(fr.radius)}\n"
                    f"{outputs.LAMMPS_HEADER}\n")
            for i in range(n):
                g = int(fr.grain[i])
                f.write(f"{i + 1} {1 if g >= 0 else 2} {g + 1} {_real(fr.pos[i, 0])} "
                        f"{_real(fr.pos[i, 1])} 0 {_real(fr.radius)} {_real(fr.vel[i, 0])} "
                        f"{_real(fr.vel[i, 1])} 0 {_real(fr.orientation[i])}\n")
