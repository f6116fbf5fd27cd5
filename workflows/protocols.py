"""The protocol registry: what a case does after its packing is prepared.

Contract: ``PROTOCOLS`` maps a protocol name (a study's ``study.protocol``) to a ``Protocol``:
its engine settings class (the keys of the study's [protocol] table), its engine result class
(whose fields, with their ``units`` and ``long_name`` metadata, are the archive's result
variables), the engine function that runs it, and a bound on its cost. Every other module asks
this registry; adding a protocol is one ``Protocol(...)`` entry here (and its engine code).

Every case also archives the variables of its preparation (``engine.PrepareInfo`` fields,
prefixed ``prep_``), the structure analysis of the packing when ``outputs.structure`` is set
(``STRUCTURE_NAMES``), and ``run_time`` and ``element_steps`` (``CASE_NAMES``).
"""

from __future__ import annotations

import dataclasses
import math
import typing
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

import engine

from .analysis.structure import STRUCTURE_ATTRS

# structure variables archived under another name (the canonical 'psi6')
STRUCTURE_RENAMED: Mapping[str, str] = {"psi6_global": "psi6"}
STRUCTURE_NAMES: tuple[str, ...] = tuple(STRUCTURE_RENAMED.get(k, k) for k in STRUCTURE_ATTRS)
PREP_NAMES: tuple[str, ...] = tuple(
    f.name if f.name.startswith("prep_") else f"prep_{f.name}"
    for f in dataclasses.fields(engine.PrepareInfo))
CASE_NAMES: tuple[str, ...] = ("run_time", "element_steps")

# (packing, contact, run, settings) -> result dataclass
RunFunction = Callable[[engine.Packing, engine.ContactParams, engine.RunParams, Any], Any]
# (settings, dt [time], mobile elements) -> upper bound on the protocol's element-steps
CostFunction = Callable[[Any, float, float], float]
# (contact, run, settings, mobile elements or None) -> the kernels it reaches (engine.warm_up)
KernelsFunction = Callable[[engine.ContactParams, engine.RunParams, Any, int | None],
                           engine.KernelUse]


@dataclass(frozen=True)
class Protocol:
    """One protocol.

    Attributes:
        name: the study's ``study.protocol`` value.
        settings: engine settings dataclass ([protocol] table keys), None when it has none.
        result: engine result dataclass (its fields are result variables), None when none.
        run: runs it on a prepared packing, None when the case ends with the packing.
        cost: upper bound on its element-steps (``repose validate``'s estimate).
        description: one line for ``repose validate --schema`` and messages.
        kernels: the Numba kernels ``run`` reaches (what the parent compiles before the
            workers start, ``execution.execute.warm_cache``); None when it runs none.
    """

    name: str
    settings: type | None
    result: type | None
    run: RunFunction | None
    cost: CostFunction
    description: str
    kernels: KernelsFunction | None = None

    def result_names(self) -> tuple[str, ...]:
        """The names a case of this protocol may archive (see the module docstring)."""
        own = [f.name for f in dataclasses.fields(self.result)] if self.result else []
        return tuple(dict.fromkeys([*own, *PREP_NAMES, *STRUCTURE_NAMES, *CASE_NAMES]))

    def result_dims(self) -> tuple[str, ...]:
        """The dimensions its array results get in the archive (``execution.tasks``'s rules):
        the ``dims`` their metadata names, else ``time``, their name's first word
        (history_theta, profile_x) or ``<name>_index``."""
        if self.result is None:
            return ()
        hints = typing.get_type_hints(self.result)
        out: list[str] = []
        for f in dataclasses.fields(self.result):
            hint = hints.get(f.name)
            if typing.get_origin(hint) not in (np.ndarray, tuple) and hint is not np.ndarray:
                continue
            dims = f.metadata.get("dims")
            out += list(dims) if dims else [
                "time", f.name.split("_", 1)[0], f"{f.name}_index"]
        return tuple(dict.fromkeys(out))


def _tilt_cost(s: engine.TiltSettings, dt: float, n: float) -> float:
    """A ramp runs at most max_angle/rate; a stepped tilt max_angle/step relaxations; an aqs
    tilt its coarse increments plus two trials per halving of the increment (one more set of
    halvings per false alarm of a coarse increment, not counted), each minimisation at most
    ``minimize.max_iterations`` force evaluations (one per FIRE iteration, as a step)."""
    if s.mode == "ramp":
        return s.max_angle / s.rate / dt * n
    if s.mode == "aqs":
        halvings = math.ceil(math.log2(s.coarse_step / s.bisection_tolerance))
        trials = 1 + math.ceil(s.max_angle / s.coarse_step) + 2 * halvings
        return trials * s.minimize.max_iterations * n
    return math.ceil(s.max_angle / s.step) * s.relax_max / dt * n


def _collapse_cost(s: engine.CollapseSettings, dt: float, n: float) -> float:
    return s.duration / dt * n


def _no_cost(s: None, dt: float, n: float) -> float:
    return 0.0


PROTOCOLS: Mapping[str, Protocol] = {p.name: p for p in (
    Protocol("tilt", engine.TiltSettings, engine.TiltFailureResult, engine.tilt_failure,
             _tilt_cost, "tilt the prepared pile until it avalanches (Theta_s), and how it "
             "failed", engine.tilt_use),
    Protocol("collapse", engine.CollapseSettings, engine.CollapseResult, engine.collapse,
             _collapse_cost, "move the right wall out and record the slump",
             engine.collapse_use),
    Protocol("prepare", None, None, None, _no_cost, "the prepared packing only"),
)}
NAMES: tuple[str, ...] = tuple(PROTOCOLS)


def get(name: str) -> Protocol:
    """The protocol of this name.

    Raises:
        KeyError: an unknown name; the message lists the allowed ones.
    """
    try:
        return PROTOCOLS[name]
    except KeyError:
        raise KeyError(f"protocol = {name!r}; allowed: {', '.join(NAMES)}") from None
