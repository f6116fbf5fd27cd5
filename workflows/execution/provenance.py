"""Provenance of an archive: study text, versions, code commit, host, times.

Contract: ``collect(study, started, finished, command)`` returns a flat dict of strings for the
archive's global attributes; nothing in it changes a case's identity (that is ``identity``).
"""

from __future__ import annotations

import platform
import socket
import subprocess
import sys
from datetime import UTC, datetime
from importlib import metadata
from pathlib import Path

from ..study import identity
from ..study.loader import Study
from ..study.names import HEADLINE_ATTR

PACKAGES: tuple[str, ...] = (
    "repose", "numpy", "numba", "scipy", "xarray", "netCDF4", "dask", "distributed",
    "matplotlib", "SALib",
)


def now() -> str:
    """The current time, ISO 8601 in UTC."""
    return datetime.now(UTC).isoformat(timespec="seconds")


def versions() -> dict[str, str]:
    """Installed versions of the package and its dependencies."""
    out = {"python": platform.python_version()}
    for name in PACKAGES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = "not installed"
    return out


def git_commit() -> str:
    """'<commit>' or '<commit>+dirty' of the source checkout, or 'unknown'."""
    root = Path(__file__).resolve().parents[2]
    try:
        commit = subprocess.run(
            ["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True,
            timeout=10, check=True,
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "-C", str(root), "status", "--porcelain", "--", "engine", "workflows"],
            capture_output=True, text=True, timeout=10, check=True,
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return commit + ("+dirty" if dirty else "")


def collect(study: Study, started: str, finished: str, command: str = "") -> dict[str, str]:
    """Global attributes describing where an archive came from."""
    attrs = {
        "study_name": study.name,
        "study_description": study.description,
        "study_protocol": study.protocol.name,
        HEADLINE_ATTR: " ".join(study.protocol.headline),
        "study_file": str(study.file),
        # the study an archive is of (``outputs.study_identity``): a run replaces an archive
        # only when it is of the same study file
        "study_path": str(Path(study.file).resolve()),
        "study_text": study.text,
        "study_overrides": "\n".join(study.overrides),
        "code_version": identity.code_version(),
        "code_commit": git_commit(),
        "host": socket.gethostname(),
        "platform": platform.platform(),
        "started": started,
        "finished": finished,
        "command": command or " ".join(sys.argv),
    }
    for k, v in versions().items():
        attrs[f"version_{k}"] = v
    return attrs
