"""What a study will cost: the element-step bounds, calibrated by the cases a store has finished.

Contract: ``CaseSpec.element_steps()`` bounds a case's work (its preparation to ``max_time``,
its protocol to its end). The bound is loose by design — an aqs tilt stops at the avalanche,
and each minimisation converges long before ``minimize.max_iterations`` — so on its own it
over-estimates the time many times over. The store holds, for every finished case, what it
really did: ``prep_element_steps`` and ``prep_wall_time`` of its packing, ``element_steps``
and ``run_time`` [s] of its protocol. ``sample(record)`` rebuilds the record's CaseSpec from
its parameters and pairs each measured part with its bound; ``calibrate(samples)`` fits, per
kind of work (``prep_key``: lattice, drop stream, drop slow; ``protocol_key``: tilt aqs, tilt
ramp, collapse, …), two ratios of sums:

- ``fill`` = Σ element-steps / Σ bound: the fraction of its bound a case really uses;
- ``seconds_per_step`` = Σ wall time / Σ element-steps [s]: the speed of one worker.

The records' start and end times and worker (host, pid) give a third figure, ``efficiency``:
the share of their time the workers spent running cases and preparing packings, the rest
being waits (the scheduler, packing and record files, a core taken by another process).
``estimate(cases, calibration, …)`` then predicts each remaining part as bound × fill ×
seconds_per_step (kinds without records: bound / ``default_rate``, and says so) and divides the
sum by the workers and the efficiency (never below the longest single case). Ratios of sums
weight big cases most, which is what a total needs; the fill assumes a case uses the same
share of its bound as the stored cases of its kind did, which holds for studies like the stored
ones (another seed, aspect or box of the same protocol), not for a change of the minimiser's
cap or detector; the efficiency, that the machine is as busy as it was then.
Start-up (interpreter, Numba cache, dask workers) is not in the records and not estimated.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any, Protocol

from .case import CaseSpec, ProtocolSettings, build_spec
from .schema import build_schema

DEFAULT_RATE = 1.5e7  # element-steps/s per worker without records (SPEC §7 prototype range)


def prep_key(spec: CaseSpec) -> str:
    """The kind of preparation work: 'lattice', 'drop stream' or 'drop slow'."""
    p = spec.prepare
    return "lattice" if p.method == "lattice" else f"drop {p.feed}"


def protocol_key(spec: CaseSpec) -> str:
    """The kind of protocol work: the protocol and its mode where it has one ('tilt aqs')."""
    mode = getattr(spec.settings, "mode", None)
    return spec.protocol.name + (f" {mode}" if mode else "")


@dataclass(frozen=True)
class Part:
    """One measured part of a stored case: its kind, bound, element-steps and wall time.

    Attributes:
        key: kind of work (``prep_key`` or ``protocol_key``).
        bound: the element-step bound of this part (``CaseSpec.element_steps``).
        steps: element-steps it did.
        seconds: its wall-clock time [s].
    """

    key: str
    bound: float
    steps: float
    seconds: float


@dataclass(frozen=True)
class Sample:
    """What one stored case measured: its preparation (with the stage that made it, shared by
    the cases of that stage) and its protocol."""

    stage_id: str
    prep: Part
    protocol: Part
    worker: str = ""
    start: float = math.nan
    end: float = math.nan


def _time(iso: Any) -> float:
    """POSIX seconds of an ISO 8601 time, NaN when there is none."""
    try:
        return datetime.fromisoformat(str(iso)).timestamp()
    except ValueError:
        return math.nan


def _number(values: Mapping[str, Any], name: str) -> float | None:
    v = values.get(name)
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        return None
    return float(v)


def sample(record: Any) -> Sample | None:
    """The Sample of a stored case record (``execution.records.Record``), or None when it
    cannot calibrate: not ok, without the cost values, or parameters this code no longer
    reads (a record of another code version)."""
    if getattr(record, "status", None) != "ok" or getattr(record, "kind", "case") != "case":
        return None
    values, params = record.values or {}, record.params or {}
    measured = [_number(values, k) for k in ("prep_element_steps", "prep_wall_time",
                                             "element_steps", "run_time")]
    if any(m is None for m in measured):
        return None
    prep_steps, prep_s, steps, seconds = (float(m or 0.0) for m in measured)
    try:
        schema = build_schema(str(params["study.protocol"]))
        spec = build_spec({k: params[k] for k in schema.params if k in params}, schema,
                          check=False)
        prep_bound, proto_bound = spec.element_steps()
    except (KeyError, TypeError, ValueError):  # keys of another code version
        return None
    return Sample(str(record.stage_id),
                  Part(prep_key(spec), prep_bound, prep_steps, prep_s),
                  Part(protocol_key(spec), proto_bound, steps, seconds),
                  f"{getattr(record, 'host', '')}:{getattr(record, 'pid', 0)}",
                  _time(getattr(record, "started", "")), _time(getattr(record, "finished", "")))


@dataclass(frozen=True)
class Rate:
    """The calibration of one kind of work: sums over its stored parts (module docstring).

    Attributes:
        key: the kind of work.
        n: parts it was fitted on.
        bound: Σ element-step bounds; steps: Σ element-steps done; seconds: Σ wall time [s].
    """

    key: str
    n: int
    bound: float
    steps: float
    seconds: float

    @property
    def fill(self) -> float:
        """Σ element-steps / Σ bound [1]: the share of its bound a part uses."""
        return self.steps / self.bound

    @property
    def seconds_per_step(self) -> float:
        """Σ wall time / Σ element-steps [s]."""
        return self.seconds / self.steps

    def expected(self, bound: float) -> float:
        """Expected wall time [s] of a part with this element-step bound."""
        return bound * self.fill * self.seconds_per_step


def fit(parts: Iterable[Part]) -> dict[str, Rate]:
    """One Rate per kind, from the parts with a positive bound, element-steps and wall time."""
    sums: dict[str, tuple[int, float, float, float]] = {}
    for p in parts:
        if p.bound > 0 and p.steps > 0 and p.seconds > 0:
            n, b, st, se = sums.get(p.key, (0, 0.0, 0.0, 0.0))
            sums[p.key] = (n + 1, b + p.bound, st + p.steps, se + p.seconds)
    return {k: Rate(k, *v) for k, v in sums.items()}


@dataclass(frozen=True)
class Calibration:
    """Rates of the preparations and of the protocols, and how many records gave them."""

    prep: Mapping[str, Rate] = field(default_factory=dict)
    protocol: Mapping[str, Rate] = field(default_factory=dict)
    n_records: int = 0
    efficiency: float | None = None

    def speed(self) -> float | None:
        """Element-steps/s of one worker over every stored part, None without records."""
        rates = [*self.prep.values(), *self.protocol.values()]
        seconds = sum(r.seconds for r in rates)
        return sum(r.steps for r in rates) / seconds if seconds > 0 else None

    def describe(self) -> str:
        """'tilt aqs: 24 records, 0.87% of the bound, 4.1e-08 s/element-step; …'."""
        text = "; ".join(f"{r.key}: {r.n} {'stages' if kind == 'prep' else 'cases'}, "
                         f"{100 * r.fill:.3g}% of the bound, {r.seconds_per_step:.3g} "
                         "s/element-step"
                         for kind, rates in (("prep", self.prep), ("protocol", self.protocol))
                         for r in rates.values())
        if self.efficiency is not None:
            text += f"; workers busy {100 * self.efficiency:.0f}% of the time between cases"
        return text


def efficiency(samples: Sequence[Sample]) -> float | None:
    """busy / available time of the workers that ran these cases, or None without timelines.

    A worker process lives for one run, so the cases of one (host, pid) are one worker's
    timeline, available from its first case's start to its last case's end. In that time the
    workers ran the cases and prepared every packing but the first of each worker (made before
    its first case; dask may run a packing on another worker than its cases, so packings are
    counted over all workers together); the rest they waited — on the scheduler, on a packing
    made elsewhere, on a core held by another process. Start-up is not counted.
    """
    by_worker: dict[str, list[Sample]] = {}
    for s in samples:
        if s.worker and math.isfinite(s.start) and math.isfinite(s.end) and s.end >= s.start:
            by_worker.setdefault(s.worker, []).append(s)
    if not by_worker:
        return None
    timed = [s for timeline in by_worker.values() for s in timeline]
    available = sum(max(s.end for s in t) - min(s.start for s in t)
                    for t in by_worker.values())
    preps = {s.stage_id: s.prep.seconds for s in timed}
    before = {min(t, key=lambda s: s.start).stage_id for t in by_worker.values()}
    busy = (sum(s.end - s.start for s in timed) + sum(preps.values())
            - sum(preps[sid] for sid in before))
    if available <= 0 or busy <= 0:
        return None
    return min(1.0, busy / available)


def calibrate(samples: Iterable[Sample | None]) -> Calibration:
    """Fit the rates of the stored cases (each stage's preparation counted once) and the
    workers' efficiency (``efficiency``)."""
    kept = [s for s in samples if s is not None]
    stages = {s.stage_id: s.prep for s in kept}  # cases of one stage share its packing
    return Calibration(fit(stages.values()), fit(s.protocol for s in kept), len(kept),
                       efficiency(kept))


@dataclass(frozen=True)
class Estimate:
    """The expected cost of the cases left to run.

    Attributes:
        seconds: expected wall time on the workers [s] (start-up not included).
        cpu_seconds: the sum over parts [s] (one worker).
        calibrated: kinds predicted from the store, and ``uncalibrated``: kinds that had no
            records there (predicted as bound / default rate, an upper bound).
        n_cases, n_stages: parts counted (cases left, packings not in the store).
    """

    seconds: float
    cpu_seconds: float
    calibrated: tuple[str, ...]
    uncalibrated: tuple[str, ...]
    n_cases: int
    n_stages: int


RECORDS_CALIBRATED = 400  # newest records read for a calibration (a big store has 10^4)


class StoreView(Protocol):
    """What an estimate reads of an ``execution.store.Store`` (a stage below it, so named by
    what it offers)."""

    def done_ids(self) -> set[str]: ...
    def path(self, case_id: str) -> Path: ...
    def has_packing(self, stage_id: str) -> bool: ...
    def records(self, case_ids: Iterable[str]) -> Mapping[str, Any]: ...


@dataclass(frozen=True)
class StoreState:
    """What a store says about a study: its cases done, its packings saved, the calibration."""

    done: frozenset[str] = frozenset()
    stages_done: frozenset[str] = frozenset()
    calibration: Calibration = field(default_factory=Calibration)


def from_store(store: StoreView, case_ids: Iterable[str], stage_ids: Iterable[str],
               limit: int = RECORDS_CALIBRATED) -> StoreState:
    """The study's done cases and saved packings, and the calibration from the ``limit``
    newest records of any study in the store.

    Args:
        store: the store.
        case_ids, stage_ids: the study's.
    """
    ids = store.done_ids()

    def mtime(cid: str) -> float:
        try:
            return float(store.path(cid).stat().st_mtime)
        except OSError:
            return 0.0

    newest = sorted(ids, key=mtime, reverse=True)[:limit]
    return StoreState(frozenset(c for c in case_ids if c in ids),
                      frozenset(s for s in stage_ids if store.has_packing(s)),
                      calibrate(sample(r) for r in store.records(newest).values()))


def estimate(specs: Sequence[tuple[str, str, CaseSpec[ProtocolSettings]]], calibration: Calibration,
             workers: int, default_rate: float, done: Iterable[str] = (),
             stages_done: Iterable[str] = ()) -> Estimate:
    """The expected time of the cases not in ``done`` (see the module docstring).

    Args:
        specs: (case id, stage id, spec) of every case of the study (repeats counted once).
        calibration: ``calibrate`` of the store's records (empty: every part uncalibrated).
        workers: workers running side by side.
        default_rate: element-steps/s of one worker for kinds without records.
        done: case ids already finished; stages_done: stage ids whose packing is stored.
    """
    done, stages = set(done), set(stages_done)
    used: set[str] = set()
    missing: set[str] = set()
    parts: list[float] = []
    n_cases = n_stages = 0
    case_cost: dict[str, float] = {}
    for case_id, stage_id, spec in specs:
        if case_id in done or case_id in case_cost:
            continue
        prep_bound, proto_bound = spec.element_steps()
        cost = 0.0
        for rates, key, bound, new in (
                (calibration.prep, prep_key(spec), prep_bound, stage_id not in stages),
                (calibration.protocol, protocol_key(spec), proto_bound, True)):
            if not new:
                continue
            rate = rates.get(key)
            (used if rate else missing).add(key)
            cost += rate.expected(bound) if rate else bound / default_rate
        if stage_id not in stages:
            stages.add(stage_id)
            n_stages += 1
        n_cases += 1
        case_cost[case_id] = cost
        parts.append(cost)
    total = sum(parts)
    longest = max(parts, default=0.0)
    eff = calibration.efficiency if used and calibration.efficiency else 1.0
    return Estimate(max(total / max(1, workers) / eff, longest), total, tuple(sorted(used)),
                    tuple(sorted(missing)), n_cases, n_stages)
