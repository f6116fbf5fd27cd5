"""The one guarded writer of every file a command writes for its user.

Contract: a command calls ``check(path, kind, inputs=…, force=…)`` before any work: it refuses
(``OutputRefused``, one line naming the option and the path) a path that is one of the
command's inputs (always, ``--force`` or not: a command never replaces what it reads), a
directory, and a file that exists and is not ours of the same kind (nor, for an archive, of the
same study) unless ``force``; it makes the folder and proves it writable by creating and
removing a file there, so a read-only folder is said before minutes of work, not after. The
returned ``Target`` writes later (``Target.write(produce)``): the file is made under a temporary
name in the same folder (``.NAME.PID.tmp``, what ``produce(tmp)`` writes), fsynced and renamed
over the path, so the path holds the old file or the whole new one, never half of one; a failed
write raises ``WriteFailed`` naming the path (a full disk, a read-only file system, its folder
moved away: no folder is made again at write time). The check is repeated at write time (a file
put there meanwhile is not replaced either).

What makes a file ours (its content, never its name; ``identify``):

- ``archive``: a netCDF file with the archive markers (a ``status`` variable, a
  ``dimensions_varied`` attribute). A run replaces it only when it is of the same study: same
  ``study_name``, ``study_protocol`` and study file (``study_path``, the resolved path of the
  study file; archives written before it was kept: name and protocol). Another study with the
  same name, or another study file, is refused.
- ``figure`` (``repose plot``), ``summary`` (the figure ``repose run`` writes beside ``-o``):
  a PNG whose ``Software`` text chunk, or a PDF whose ``Creator`` entry, is "repose figure" or
  "repose summary figure" (``figure_metadata``: matplotlib writes it).
- ``report``: the page's ``<meta name="generator" content="repose report">`` in its first
  4 KiB.
- ``export``: an extended XYZ file whose first comment line carries ``software="repose
  export"``; a LAMMPS dump has no place for a comment, so it is recognised by the exact ATOMS
  header repose writes (``ITEM: ATOMS id type mol x y z radius vx vy vz orientation``).
- ``movie``: a GIF with the comment "repose movie", or an mp4 with that ``comment`` metadata
  (ffmpeg's ``-metadata``), found in its first or last MiB.

Each recognizer reads a bounded part of the file (at most a few MiB; the netCDF attributes
through the netCDF library), so a hostile or huge file costs nothing.
"""

from __future__ import annotations

import contextlib
import errno
import os
import shutil
import tempfile
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from .execution.errors import RunError, WriteFailed
from .execution.store import fsync_dir

OutputKind = Literal["archive", "summary", "figure", "report", "export", "movie"]
# what each kind is called in a message
NAMES: dict[str, str] = {
    "archive": "a repose archive", "summary": "a repose summary figure",
    "figure": "a repose figure", "report": "a repose report", "export": "a repose export",
    "movie": "a repose movie",
}
FIGURE_MARK = {"figure": "repose figure", "summary": "repose summary figure"}
MOVIE_MARK = "repose movie"
EXPORT_MARK = 'software="repose export"'
LAMMPS_HEADER = "ITEM: ATOMS id type mol x y z radius vx vy vz orientation"
REPORT_MARK = '<meta name="generator" content="repose report">'
HEAD = 1 << 16  # [bytes] read from the start of a file to find its marker
MOVIE_SPAN = 1 << 20  # [bytes] searched at each end of a movie (mp4 keeps metadata at one end)
TMP = ".tmp"
# free space below which a failed netCDF write is taken for a full disk [bytes]
LOW_SPACE = 1 << 20


class OutputRefused(RunError):
    """An output path a command will not write (named with its option); nothing was done."""


@dataclass(frozen=True)
class Target:
    """A checked output path (``check``); ``write`` makes the file.

    Attributes:
        path: the file; kind: what it is; option: the option that named it ('-o').
        force: replace a file that is not ours; identity: the study an archive is of.
        inputs: the command's inputs (never replaced).
    """

    path: Path
    kind: OutputKind
    option: str = "-o"
    force: bool = False
    identity: Mapping[str, str] = field(default_factory=dict)
    inputs: tuple[Path, ...] = ()

    def write(self, produce: Callable[[Path], Any]) -> Path:
        """Make the file: ``produce(tmp)`` writes it under a temporary name beside the path,
        which is then fsynced and renamed over the path.

        Raises:
            OutputRefused: the path is an input (``inputs`` may have grown since ``check``:
                ``dataclasses.replace``), or a file that is not ours appeared there since.
            WriteFailed: the file could not be written (naming the path); no temporary file is
                left behind.
        """
        _refuse_inputs(self)
        _refuse_existing(self)
        path = self.path
        _remove_stale(path)
        tmp = path.with_name(f".{path.name}.{os.getpid()}{TMP}")
        try:
            produce(tmp)
            with open(tmp, "rb") as f:
                os.fsync(f.fileno())
            os.replace(tmp, path)
            fsync_dir(path.parent)
        except (OSError, RuntimeError) as e:  # netCDF reports a full disk as "HDF error"
            raise write_error(path, e) from e
        finally:
            with contextlib.suppress(OSError):
                tmp.unlink()
        return path


def check(path: str | Path, kind: OutputKind, *, inputs: Iterable[str | Path | None] = (),
          force: bool = False, option: str = "-o",
          identity: Mapping[str, str] | None = None, make: bool = True) -> Target:
    """Check, before any work, that ``path`` may be written as ``kind`` (module docstring).

    Args:
        path: the output file.
        kind: what the command writes there.
        inputs: the files the command reads (None entries are skipped).
        force: replace a file that exists and is not ours of this kind (or study).
        option: the option that named the path, for messages ('-o', 'the summary figure').
        identity: an archive's study (``study_identity``).
        make: make the folder (False: ``repose validate``, which makes nothing, tries the
            nearest folder that exists).

    Returns:
        The ``Target`` to write through.

    Raises:
        OutputRefused: an input, a directory, a file that is not ours (without ``force``), or a
            folder that cannot be made or written in.
    """
    target = Target(Path(path), kind, option, force, dict(identity or {}),
                    tuple(Path(p) for p in inputs if p is not None))
    _refuse_inputs(target)
    if target.path.is_dir():
        raise OutputRefused(f"{option} {path}: is a directory; allowed: a file name")
    _refuse_existing(target)
    _check_folder(target, make)
    return target


def as_target(out: str | Path | Target, kind: OutputKind) -> Target:
    """``out`` itself when it is a checked ``Target``, else ``check(out, kind)`` (a library
    caller that names a path gets the same guard, without inputs or force)."""
    return out if isinstance(out, Target) else check(out, kind)


def save_figure(fig: Any, out: str | Path | Target, kind: OutputKind = "figure",
                dpi: float = 150) -> Path:
    """Save a matplotlib figure through the guard, by the file's suffix, marked as ours."""
    t = as_target(out, kind)
    fmt = t.path.suffix.lower().lstrip(".")
    return t.write(lambda tmp: fig.savefig(tmp, format=fmt, dpi=dpi,
                                           metadata=figure_metadata(t.kind, t.path.suffix)))


def study_identity(name: str, protocol: str, study_file: str | Path) -> dict[str, str]:
    """The attributes that make an archive one study's: name, protocol, resolved study file."""
    return {"study_name": name, "study_protocol": protocol,
            "study_path": str(Path(study_file).resolve())}


def figure_metadata(kind: OutputKind, suffix: str) -> dict[str, str]:
    """The metadata matplotlib writes into a figure of ours (PNG text chunk, PDF Creator)."""
    mark = FIGURE_MARK["summary" if kind == "summary" else "figure"]
    return {"Creator": mark} if suffix.lower() == ".pdf" else {"Software": mark}


def write_error(path: Path, e: BaseException) -> WriteFailed:
    """A failed write as a ``WriteFailed`` naming the file. netCDF reports a full disk as
    "NetCDF: HDF error" or even "Permission denied" (HDF5 could not create the file): the free
    space of the file system tells."""
    if isinstance(e, WriteFailed):
        return e
    try:
        free: int | None = shutil.disk_usage(path.parent).free
    except OSError:
        free = None
    if free is not None and free < LOW_SPACE:
        return WriteFailed(errno.ENOSPC, f"{os.strerror(errno.ENOSPC)} ({free} bytes free; "
                                         f"{type(e).__name__}: {e})", str(path))
    if isinstance(e, OSError) and e.errno:
        return WriteFailed(e.errno, e.strerror or str(e), str(path))
    return WriteFailed(errno.EIO, f"{type(e).__name__}: {e}", str(path))


def identify(path: Path) -> tuple[OutputKind | None, str, dict[str, str]]:
    """(our kind or None, what the file is in words, an archive's study attributes)."""
    try:
        with open(path, "rb") as f:
            head = f.read(HEAD)
    except OSError as e:
        return None, f"a file that cannot be read ({e.strerror or e})", {}
    if head.startswith((b"\x89HDF\r\n\x1a\n", b"CDF\x01", b"CDF\x02")):
        return _netcdf(path)
    if head.startswith(b"\x89PNG\r\n\x1a\n"):
        text = _png_text(head).get("Software", "")
        return _figure(text, "PNG")
    if head.startswith(b"%PDF"):
        return _figure(_pdf_creator(path), "PDF")
    if head.startswith((b"GIF87a", b"GIF89a")) or head[4:8] == b"ftyp":
        what = "GIF" if head.startswith(b"GIF") else "mp4"
        return ("movie", NAMES["movie"], {}) if _movie_marked(path, head) else (
            None, f"a {what} file that repose did not write", {})
    text = head.decode("utf-8", errors="replace")
    if REPORT_MARK in text[:4096]:
        return "report", NAMES["report"], {}
    lines = text.splitlines()
    if (len(lines) > 1 and EXPORT_MARK in lines[1]) or LAMMPS_HEADER in lines[:12]:
        return "export", NAMES["export"], {}
    return None, "a file that repose did not write", {}


def _netcdf(path: Path) -> tuple[OutputKind | None, str, dict[str, str]]:
    import netCDF4

    try:
        with netCDF4.Dataset(path) as nc:
            attrs = {k: str(nc.getncattr(k)) for k in nc.ncattrs()}
            has_status = "status" in nc.variables
    except (OSError, RuntimeError, ValueError) as e:
        return None, f"a netCDF file that cannot be read ({e})", {}
    if not has_status or "dimensions_varied" not in attrs:
        return None, "a netCDF file that is not a repose archive", {}
    return "archive", (f"the archive of study '{attrs.get('study_name', '?')}' "
                       f"({attrs.get('study_protocol', '?')}"
                       + (f", {attrs['study_path']}" if "study_path" in attrs else "")
                       + ")"), attrs


def _figure(mark: str, what: str) -> tuple[OutputKind | None, str, dict[str, str]]:
    for kind, text in FIGURE_MARK.items():
        if mark == text:
            return kind, NAMES[kind], {}  # type: ignore[return-value]
    return None, f"a {what} that repose did not write", {}


def _png_text(head: bytes) -> dict[str, str]:
    """The tEXt chunks of a PNG before its image data (in the first bytes read)."""
    out: dict[str, str] = {}
    i = 8
    while i + 8 <= len(head):
        n = int.from_bytes(head[i:i + 4], "big")
        kind = head[i + 4:i + 8]
        if kind in (b"IDAT", b"IEND"):
            break
        if kind == b"tEXt":
            key, _, value = head[i + 8:i + 8 + n].partition(b"\0")
            out[key.decode("latin-1")] = value.decode("latin-1")
        i += 12 + n
    return out


def _pdf_creator(path: Path) -> str:
    """The text of a PDF's /Creator entry (matplotlib writes the Info dictionary at the end,
    uncompressed), searched in the last bytes."""
    try:
        with open(path, "rb") as f:
            f.seek(max(0, path.stat().st_size - HEAD))
            tail = f.read()
    except OSError:
        return ""
    k = tail.rfind(b"/Creator (")
    if k < 0:
        return ""
    end = tail.find(b")", k)
    return tail[k + len(b"/Creator ("):end].decode("latin-1") if end > 0 else ""


def _movie_marked(path: Path, head: bytes) -> bool:
    mark = MOVIE_MARK.encode()
    if mark in head:
        return True
    try:
        size = path.stat().st_size
        with open(path, "rb") as f:
            first = f.read(MOVIE_SPAN)
            f.seek(max(0, size - MOVIE_SPAN))
            last = f.read()
    except OSError:
        return False
    return mark in first or mark in last


def _same_file(a: Path, b: Path) -> bool:
    try:
        return os.path.samefile(a, b)
    except OSError:  # one of them does not exist (yet)
        return a.resolve() == b.resolve()


def _refuse_inputs(t: Target) -> None:
    for p in t.inputs:
        if _same_file(t.path, p):
            raise OutputRefused(f"{t.option} {t.path}: is an input of this command ({p}); "
                                "allowed: another path (a command never replaces what it "
                                "reads, --force or not)")


def _refuse_existing(t: Target) -> None:
    """Refuse a file at the path that is not ours of this kind (or, an archive, study)."""
    if not t.path.exists() and not t.path.is_symlink():
        return
    if t.path.is_dir():
        raise OutputRefused(f"{t.option} {t.path}: is a directory; allowed: a file name")
    kind, what, attrs = identify(t.path)
    ok = kind == t.kind
    if ok and t.kind == "archive" and t.identity:
        same = all(attrs.get(k) == v for k, v in t.identity.items()
                   if k != "study_path" or "study_path" in attrs)
        if not same:
            ok = False
    if ok or t.force:
        return
    ours = (f"the archive of study '{t.identity.get('study_name')}' from "
            f"{t.identity.get('study_path')}" if t.kind == "archive" and t.identity
            else NAMES[t.kind])
    raise OutputRefused(f"{t.option} {t.path}: exists and is {what}, not {ours}; allowed: a "
                        "new path, or --force to replace it")


def _check_folder(t: Target, make: bool = True) -> None:
    """Make the output's folder and prove it writable (``writable``); with ``make`` False the
    nearest folder that exists is tried instead, and nothing is made."""
    folder = t.path.parent
    if make:
        try:
            folder.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise OutputRefused(f"{t.option} {t.path}: cannot make its folder {folder}: "
                                f"{e.strerror or e}; allowed: a path in a writable folder"
                                ) from e
    else:
        while not folder.exists() and folder != folder.parent:
            folder = folder.parent
    error = writable(folder)
    if error is not None:
        raise OutputRefused(f"{t.option} {t.path}: cannot write in {folder}: {error}; allowed: "
                            "a path in a writable folder")


def writable(folder: Path) -> str | None:
    """None when a file can be made in ``folder`` (one is created and removed: the real test,
    which a read-only mount, an immutable folder or a full quota fail even for root), else the
    system's reason."""
    try:
        fd, probe = tempfile.mkstemp(prefix=".repose-", suffix=".probe", dir=folder)
    except OSError as e:
        return e.strerror or str(e)
    os.close(fd)
    with contextlib.suppress(OSError):
        os.unlink(probe)
    return None


def _remove_stale(path: Path) -> None:
    """Remove temporary files of this output left by killed writers (their pid is gone)."""
    for tmp in path.parent.glob(f".{path.name}.*{TMP}"):
        pid = tmp.name[len(path.name) + 2:-len(TMP)]
        if not pid.isdigit():
            continue
        try:
            os.kill(int(pid), 0)
        except ProcessLookupError:
            with contextlib.suppress(OSError):
                tmp.unlink()
        except PermissionError:  # pragma: no cover - someone else's live process
            continue
