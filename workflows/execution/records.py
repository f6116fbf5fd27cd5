"""The record of one task (a stage or a case): what the store keeps and the archive reads.

Contract: a ``Record`` is JSON-able through ``to_dict``/``from_dict`` (the packing arrays of a
stage excepted; ``packings`` stores those); its ``values`` and ``meta`` are the result variables
with their ``units``, ``long_name`` and ``dims``.

A record holds a case's own outcome only: ok, or the case's own failure ('case': its
computation raised, e.g. parameters its physics cannot run) or numerical blow-up ('unstable').
Infrastructure (a lost scheduler or worker, a cancelled task, a failed write) is never recorded;
stores written before this rule may hold such records ("task error: …", "worker died: …"),
which are read with ``failure = 'infrastructure'``: never archived as failed, and computed again
by the next plain run (``is_result``).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Literal, get_args

# what a record is of: a case, or a stage (a prepared packing)
Kind = Literal["case", "stage"]
KINDS: tuple[Kind, ...] = get_args(Kind)
# a task's outcome (the archive adds 'missing' for a case without a record: archive.dataset)
Status = Literal["ok", "failed", "unstable"]
STATUSES: tuple[Status, ...] = get_args(Status)
# whose outcome a record holds: none (ok), the case's own failure, a numerical blow-up, or (read
# from an older store only) the loss of the machinery that ran it
FailureKind = Literal["none", "case", "unstable", "infrastructure"]
FAILURE_KINDS: tuple[FailureKind, ...] = get_args(FailureKind)
# reasons the executor of earlier versions recorded for a task it lost (never the case's own)
LEGACY_LOST = ("task error: ", "worker died: ")


def failure_kind(status: Status, reason: str) -> FailureKind:
    """The failure kind of a status and reason written without one (an older store)."""
    if status == "ok":
        return "none"
    if status == "unstable":
        return "unstable"
    return "infrastructure" if reason.startswith(LEGACY_LOST) else "case"


@dataclass
class Record:
    """What one task produced (a stage or a case); JSON-able through ``to_dict``.

    Attributes:
        id: case or stage id.
        kind: 'case' or 'stage'.
        status: 'ok', 'failed' or 'unstable'.
        reason: why it is not ok ('' when ok).
        failure: whose failure it is (``FailureKind``): 'none' when ok, 'case' (the case's
            own computation failed), 'unstable'; 'infrastructure' only for records of older
            stores (module docstring).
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
    kind: Kind
    status: Status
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
    failure: FailureKind = "none"
    arrays: dict[str, Any] | None = None

    def is_result(self) -> bool:
        """Whether the record is the case's outcome (ok, its own failure, unstable), not a
        legacy record of a lost task, which is computed again and never archived."""
        return self.failure != "infrastructure"

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d.pop("arrays")
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Record:
        names = {f.name for f in dataclasses.fields(cls)}
        rec = cls(**{k: v for k, v in d.items() if k in names})
        if rec.failure not in FAILURE_KINDS or (rec.failure == "none") != (rec.status == "ok"):
            rec.failure = failure_kind(rec.status, rec.reason)
        return rec
