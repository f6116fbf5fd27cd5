"""Stable identities of cases and stages (the signac ``calc_id`` idea).

Contract: an identity is the sha256 of the canonical JSON of everything that determines a
result — the fully resolved engine parameters (defaults filled in, see ``cases.resolve``) and the
code version. Canonical JSON: keys sorted, no whitespace, floats in Python's shortest
round-trip ``repr``, integers as integers, NaN/inf refused. A case id is taken over the whole
payload, a stage id over the preparation-only part (scene, model, seed), so cases that differ
only after preparation share a stage.

The code version is the package version plus a digest of the source files that compute results
(``engine/*.py`` and the workflows modules that turn a packing into numbers): editing the
physics gives new ids, so stale results are never reused; editing the CLI, plots or archives
does not.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from functools import lru_cache
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np

ID_LENGTH = 24  # hex characters kept (96 bits)
# workflows modules whose code changes a case's numbers
RESULT_MODULES = ("cases.py", "packings.py", "structure.py")


def normalize(value: Any) -> Any:
    """Turn numpy scalars/arrays, tuples and dataclass-like values into plain JSON values."""
    if isinstance(value, dict):
        return {str(k): normalize(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [normalize(v) for v in value]
    if isinstance(value, np.ndarray):
        return normalize(value.tolist())
    if isinstance(value, np.bool_ | bool):
        return bool(value)
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.floating | float):
        f = float(value)
        if not math.isfinite(f):
            raise ValueError(f"identity: non-finite value {f!r} cannot be hashed")
        return f
    if value is None or isinstance(value, int | str):
        return value
    raise TypeError(f"identity: cannot hash a value of type {type(value).__name__}: {value!r}")


def canonical_json(payload: Any) -> str:
    """Canonical JSON text of a payload (sorted keys, compact, exact floats)."""
    return json.dumps(
        normalize(payload), sort_keys=True, separators=(",", ":"), ensure_ascii=True,
        allow_nan=False,
    )


def digest(payload: Any) -> str:
    """sha256 hex digest of the canonical JSON, cut to ``ID_LENGTH`` characters."""
    return hashlib.sha256(canonical_json(payload).encode("ascii")).hexdigest()[:ID_LENGTH]


def _package_root() -> Path:
    return Path(__file__).resolve().parent.parent


CODE_VERSION_ENV = "REPOSE_CODE_VERSION"


@lru_cache(maxsize=1)
def code_version() -> str:
    """'repose <version>+<digest of the result-determining sources>'.

    ``REPOSE_CODE_VERSION`` in the environment replaces it; only ``repose run --archive-only``
    should use that, to assemble the archive of cases an earlier code version computed (the
    archive's provenance then names that version and nothing is run).
    """
    override = os.environ.get(CODE_VERSION_ENV)
    if override:
        return override
    try:
        version = metadata.version("repose")
    except metadata.PackageNotFoundError:  # pragma: no cover - running from a checkout
        version = "0+unknown"
    root = _package_root()
    files = sorted((root / "engine").glob("*.py"))
    files += [root / "workflows" / m for m in RESULT_MODULES if (root / "workflows" / m).exists()]
    h = hashlib.sha256()
    for f in files:
        h.update(f.relative_to(root).as_posix().encode())
        h.update(b"\0")
        h.update(f.read_bytes())
        h.update(b"\0")
    return f"repose {version}+{h.hexdigest()[:12]}"


def case_id(resolved: dict[str, Any]) -> str:
    """Identity of a case from its resolved parameters (``cases.resolve(...).payload()``)."""
    return digest({"code": code_version(), "case": resolved})


def stage_id(preparation: dict[str, Any]) -> str:
    """Identity of a preparation stage from its preparation-only parameters."""
    return digest({"code": code_version(), "stage": preparation})
