"""The record of one task (a stage or a case): what the store keeps and the archive reads.

Contract: a ``Record`` is JSON-able through ``to_dict``/``from_dict`` (the packing arrays of a
stage excepted; ``packings`` stores those); its ``values`` and ``meta`` are the result variables
with their ``units``, ``long_name`` and ``dims``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

STATUSES: tuple[str, ...] = ("ok", "failed", "unstable")


@dataclass
class Record:
    """What one task produced (a stage or a case); JSON-able through ``to_dict``.

    Attributes:
        id: case or stage id.
        kind: 'case' or 'stage'.
        status: 'ok', 'failed' or 'unstable'.
        reason: why it is not ok ('' when ok).
        values: variable → float, int, str or list of floats (1-D results).
        meta: variable → {'units', 'long_name', 'dims'} attributes.
        host, pid: where it ran; started, finished: ISO times (UTC).
        stage_id: the stage a case used.
        point: the case's grid coordinates (filled in by the executor, for readers of the store).
        params: the case's dotted-path values (idem).
        code: ``study.identity.code_version()`` of the code that produced it.
        run_id: the run (one ``run_study``) that computed it: a task that dask runs again after
            its worker died finds the record its first attempt wrote as its own, not another
            run's.
        arrays: the packing (stages only; ``engine.Packing.to_arrays``), not persisted in JSON.
    """

    id: str
    kind: str
    status: str
    reason: str = ""
    values: dict[str, Any] = field(default_factory=dict)
    meta: dict[str, dict[str, Any]] = field(default_factory=dict)
    host: str = ""
    pid: int = 0
    started: str = ""
    finished: str = ""
    stage_id: str = ""
    point: dict[str, Any] = field(default_factory=dict)
    params: dict[str, Any] = field(default_factory=dict)
    code: str = ""
    run_id: str = ""
    arrays: dict[str, Any] | None = None

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d.pop("arrays")
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Record:
        names = {f.name for f in dataclasses.fields(cls)}
        return cls(**{k: v for k, v in d.items() if k in names})
