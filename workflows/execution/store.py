"""Per-case result files, written atomically; the done-id index for ``--resume``.

Contract: a store is a directory ``ROOT/cases/`` holding one JSON file per finished case,
``<case_id>.json``. A file is written to a temporary name in the same directory, flushed and
fsynced, then linked to its final name (``os.link`` refuses to overwrite, so a finished case is
never rewritten; ``replace=True`` — used only to retry a failed case or for ``--no-resume`` —
swaps it in with ``os.replace``). Either way a reader sees a complete file or none: a run killed
at any instant (SIGKILL included) leaves at most a stray temporary file, which is ignored and
removed on the next open. The done-id index is the set of final names, so it can never
disagree with the files. ``ROOT/locks/`` holds the claims of ``claims`` (one empty lock file per
case or stage, locked while a run computes it).

Each record carries the SHA-256 of its content (key ``sha256``: of the record's canonical JSON,
sorted keys). ``get`` checks it, so a record damaged after it was written (truncated, bytes
changed, not JSON) raises ``CorruptRecord`` instead of being read: the run computes the case
again (``claims`` moves the damaged file to ``ROOT/corrupt/`` first) and the archive never holds
it. Records written before checksums existed are read when they parse and name their case.
A write that fails (full disk, quota) raises ``errors.WriteFailed`` naming the file; its
temporary file is removed, so no half-written record is ever visible. Writes never create the
store's folders (only ``Store(root)`` in the run does): a store moved or deleted while a run
runs makes the next write fail (``ENOENT``) instead of starting a new store at the old place.
Records of lost tasks written by older versions (``Record.is_result`` false) are read, but
``records`` leaves them out, so the archive never shows them and the run computes them again.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import time
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from .errors import WriteFailed
from .records import STATUSES, Record

TMP_SUFFIX = ".tmp"
CHECKSUM_KEY = "sha256"
CASES_DIR = "cases"
PACKINGS_DIR = "packings"
CORRUPT_DIR = "corrupt"
LOCKS_DIR = "locks"
STORE_DIR = "store"


def default_store(archive_path: str | Path) -> Path:
    """The store next to an archive: ``<archive dir>/store`` (shared by every study there)."""
    return Path(archive_path).resolve().parent / STORE_DIR


class CorruptRecord(KeyError):
    """A stored record that cannot be read back intact: no usable record for this case (a
    ``KeyError``, as for a case without a record), with the file and why.

    Attributes:
        path: the record file; why: what is wrong with it.
    """

    def __init__(self, path: Path, why: str) -> None:
        super().__init__(str(path), why)
        self.path, self.why = Path(path), why

    def __str__(self) -> str:
        return f"{self.path}: {self.why}"


def _canonical(d: Any) -> bytes:
    return json.dumps(d, default=_json_default, allow_nan=True, sort_keys=True,
                      separators=(",", ":")).encode("utf-8")


def encode_record(d: dict[str, Any]) -> bytes:
    """A record's file content: its canonical JSON with the SHA-256 of that JSON added."""
    body = _canonical(d)
    plain = json.loads(body)  # the values as a reader sees them (numpy scalars now numbers)
    plain[CHECKSUM_KEY] = hashlib.sha256(body).hexdigest()
    return _canonical(plain)


def decode_record(data: bytes, path: Path) -> dict[str, Any]:
    """The record dict of a file's content, checked; ``CorruptRecord`` when it is damaged."""
    try:
        d = json.loads(data.decode("utf-8"))
    except (UnicodeDecodeError, ValueError) as e:
        raise CorruptRecord(path, f"not readable JSON ({e})") from None
    if not isinstance(d, dict):
        raise CorruptRecord(path, f"not a record (a JSON {type(d).__name__})")
    digest = d.pop(CHECKSUM_KEY, None)
    if digest is not None and hashlib.sha256(_canonical(d)).hexdigest() != digest:
        raise CorruptRecord(path, "checksum mismatch (the content changed after it was "
                                  "written)")
    if d.get("id") != path.stem or d.get("kind") != "case" or d.get("status") not in STATUSES:
        raise CorruptRecord(path, f"not the record of case {path.stem} (id {d.get('id')!r}, "
                                  f"kind {d.get('kind')!r}, status {d.get('status')!r})")
    return d


def _json_default(value: Any) -> Any:
    import numpy as np

    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, tuple):
        return list(value)
    raise TypeError(f"cannot store a value of type {type(value).__name__}")


def write_atomic(path: Path, data: bytes, replace: bool = True) -> bool:
    """Write ``data`` to ``path`` so that readers see all of it or nothing.

    Args:
        path: final file name.
        data: the bytes.
        replace: overwrite an existing file; when False an existing file is kept.

    Returns:
        True when the file was written, False when it existed and ``replace`` is False.

    Raises:
        WriteFailed: the data could not be written (full disk, quota, read-only), naming
            ``path``; nothing is left behind (the temporary file is removed).
    """
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}{TMP_SUFFIX}")
    try:
        return _write_then_link(path, tmp, data, replace)
    except OSError as e:
        raise WriteFailed(e.errno, e.strerror or str(e), str(path)) from e


def _write_then_link(path: Path, tmp: Path, data: bytes, replace: bool) -> bool:
    try:
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        if replace:
            os.replace(tmp, path)
        else:
            try:
                os.link(tmp, path)
            except FileExistsError:
                return False
            except OSError:  # pragma: no cover - file systems without hard links
                if path.exists():
                    return False
                os.replace(tmp, path)
        fsync_dir(path.parent)
        return True
    finally:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()


def fsync_dir(directory: Path) -> None:
    """Make a rename in ``directory`` durable (best effort: some file systems refuse it)."""
    with contextlib.suppress(OSError):
        fd = os.open(directory, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


class Store:
    """A directory of finished case records (see the module docstring), and the one place
    that knows the store's layout: every other module asks it for a path.

    Layout of ``root``: ``cases/<case id>.json`` (``path``, ``record_files``),
    ``packings/<stage id>.nc`` (``packing_path``, ``packing_files``), ``locks/<id>.lock``
    (``lock_path``, the claims), ``corrupt/<case id>.<time>.json`` (``set_aside``).

    Args:
        root: the store directory; ``root/cases``, ``root/packings`` and ``root/locks`` are
            created (unless ``create`` is False).
        clean: remove stray temporary files of dead runs (a run does it when it starts; a
            worker that opens the store for one case does not).
        create: make the folders; False in workers, so that a store moved or deleted during
            a run is not made again at its old place (module docstring).
    """

    def __init__(self, root: str | Path, clean: bool = True, create: bool = True) -> None:
        self.root = Path(root)
        self.cases_dir = self.root / CASES_DIR
        self.packings_dir = self.root / PACKINGS_DIR
        self.locks_dir = self.root / LOCKS_DIR
        self.corrupt_dir = self.root / CORRUPT_DIR
        if create:
            for d in (self.cases_dir, self.packings_dir, self.locks_dir):
                if not d.is_dir():  # a read-only store that has them all is opened as it is
                    d.mkdir(parents=True, exist_ok=True)
        if clean:
            self._remove_stray_tmp()

    @classmethod
    def at(cls, root: str | Path) -> Store:
        """The store at ``root`` as it is: nothing made, nothing cleaned (to look at it, or to
        work in it from a worker)."""
        return cls(root, clean=False, create=False)

    def exists(self) -> bool:
        """Whether ``root`` holds a store (its ``cases`` folder)."""
        return self.cases_dir.is_dir()

    def _remove_stray_tmp(self) -> None:
        for d in (self.cases_dir, self.packings_dir):
            for f in d.glob(f".*{TMP_SUFFIX}"):
                pid = f.name.rsplit(".", 2)[-2]
                if pid.isdigit() and _pid_alive(int(pid)) and int(pid) != os.getpid():
                    continue  # another live run is writing it
                with contextlib.suppress(OSError):  # gone, or a read-only store: ignored
                    f.unlink()

    def path(self, case_id: str) -> Path:
        """The record file of a case."""
        return self.cases_dir / f"{case_id}.json"

    def packing_path(self, stage_id: str) -> Path:
        """The packing file of a stage (``packings.save_packing`` writes it)."""
        return self.packings_dir / f"{stage_id}.nc"

    def has_packing(self, stage_id: str) -> bool:
        return self.packing_path(stage_id).exists()

    def lock_path(self, key: str) -> Path:
        """The lock file of a case or stage id (``claims``; its folder is not made here)."""
        return self.locks_dir / f"{key}.lock"

    def record_files(self) -> list[Path]:
        """The finished record files, sorted (no temporary files); none when there is no
        store."""
        return sorted(p for p in self.cases_dir.glob("*.json") if not p.name.startswith("."))

    def packing_files(self) -> list[Path]:
        """The saved packing files, sorted (no temporary files)."""
        return sorted(p for p in self.packings_dir.glob("*.nc") if not p.name.startswith("."))

    def done_ids(self) -> set[str]:
        """Ids of every case with a finished record (ok, failed or unstable)."""
        return {p.stem for p in self.record_files()}

    def has(self, case_id: str) -> bool:
        return self.path(case_id).exists()

    def get(self, case_id: str) -> Record:
        """The stored record of a case.

        Raises:
            KeyError: no record for this id.
        """
        path = self.path(case_id)
        try:
            data = path.read_bytes()
        except FileNotFoundError as e:
            raise KeyError(case_id) from e
        except OSError as e:  # an I/O error reading it: as unusable as a damaged file
            raise CorruptRecord(path, f"cannot be read ({e.strerror or e})") from None
        return Record.from_dict(decode_record(data, path))

    def set_aside(self, case_id: str) -> Path | None:
        """Move a case's (damaged) record to ``ROOT/corrupt/`` so it is computed again; the
        new path, or None when there was no file. Call it under the case's claim."""
        src = self.path(case_id)
        dst = self.corrupt_dir / f"{src.stem}.{time.strftime('%Y%m%dT%H%M%S')}.json"
        dst.parent.mkdir(parents=True, exist_ok=True)
        try:
            os.replace(src, dst)
        except FileNotFoundError:
            return None
        return dst

    def records(self, case_ids: Iterable[str],
                corrupt: list[CorruptRecord] | None = None) -> dict[str, Record]:
        """Stored records of those ids that have an intact one holding the case's outcome (a
        damaged record is left out, and appended to ``corrupt`` when given; a legacy record
        of a lost task is left out: ``Record.is_result``)."""
        out = {}
        for cid in case_ids:
            try:
                rec = self.get(cid)
                if rec.is_result():
                    out[cid] = rec
            except CorruptRecord as e:
                if corrupt is not None and all(c.path != e.path for c in corrupt):
                    corrupt.append(e)
            except KeyError:
                continue
        return out

    def put(self, record: Record, replace: bool = False) -> bool:
        """Persist a finished case atomically.

        Args:
            record: a 'case' Record.
            replace: overwrite an existing record (retrying a failed case, ``--no-resume``).

        Returns:
            True when written; False when a record existed and was kept.
        """
        if record.kind != "case":
            raise ValueError(f"Store.put: record kind {record.kind!r}; allowed: 'case'")
        return write_atomic(self.path(record.id), encode_record(record.to_dict()),
                            replace=replace)


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # pragma: no cover
        return True
    return True
