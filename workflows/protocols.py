"""The protocol registry: what a case does after its packing is prepared.

Contract: ``PROTOCOLS`` maps a protocol name (a study's ``study.protocol``) to a ``Protocol``:
its engine settings class (the keys of the study's [protocol] table), its engine result class
(whose fields, with their ``units`` and ``long_name`` metadata, are the archive's result
variables), the engine function that runs it, a bound on its cost, its checks of a case before
any work, its headline variables (what a summary shows first) and the states of a case that
``repose export`` and ``repose animate`` recompute. Every other module asks this registry (no
protocol name is tested anywhere else: ``tests/workflows/test_protocol_registry.py``); adding a
protocol is one ``Protocol(...)`` entry here (and its engine code).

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
from typing import Any, Literal

import numpy as np

import engine
from engine.params import declared_dims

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
# (settings, contact, run, box, shape) -> None; raises engine.ParameterError naming the field
CheckFunction = Callable[
    [Any, engine.ContactParams, engine.RunParams, engine.Box, engine.Shape], None]
# the states of a case that `repose export --what` recomputes from its packing, besides the
# packing itself ('prepared', every case's), and the clips `repose animate --what` makes; state
# names, not protocol names ('collapse' is both: the collapse protocol's frames)
ExportState = Literal["before", "after", "collapse"]
AnimateState = Literal["avalanche", "collapse"]
StateKind = Literal["export", "animate"]
# the structure variables a summary shows (a case has them with outputs.structure)
STRUCTURE_HEADLINE: tuple[str, ...] = ("p_d", "p_d_bulk", "psi6")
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
        check: its own refusals of a case before any work, beyond every case's
            (``study.case.check_spec`` maps the ``ParameterError`` to the study key); None
            when it has none.
        headline: the variables a summary shows first, most telling first (the protocol's
            own result, then the structure's): ``repose run``'s figure and ``repose
            convergence`` take the first the archive has, ``repose robustness`` and the
            report's verdicts and figures the first two, the report's table and ``repose
            query`` all of them. Each is one of ``result_names()``.
        export: the states ``repose export --what`` recomputes for its cases besides
            'prepared' ('before'/'after': the tilted pile on either side of theta_s,
            ``engine.tilt_run``; 'collapse': the trajectory windows, ``engine.collapse``).
        animate: the clips ``repose animate --what`` makes of its cases ('avalanche': the
            failing step of a tilt, ``engine.tilt_run``; 'collapse': the slump,
            ``engine.collapse``); the first is the default.
        kernels: the Numba kernels ``run`` reaches (what the parent compiles before the
            workers start, ``execution.execute.warm_cache``); None when it runs none.
    """

    name: str
    settings: type | None
    result: type | None
    run: RunFunction | None
    cost: CostFunction
    description: str
    check: CheckFunction | None = None
    kernels: KernelsFunction | None = None
    headline: tuple[str, ...] = STRUCTURE_HEADLINE
    export: tuple[ExportState, ...] = ()
    animate: tuple[AnimateState, ...] = ()

    def states(self, kind: StateKind) -> tuple[str, ...]:
        """Its ``export`` or its ``animate`` states."""
        return self.export if kind == "export" else self.animate

    def result_names(self) -> tuple[str, ...]:
        """The names a case of this protocol may archive (see the module docstring)."""
        own = [f.name for f in dataclasses.fields(self.result)] if self.result else []
        return tuple(dict.fromkeys([*own, *PREP_NAMES, *STRUCTURE_NAMES, *CASE_NAMES]))

    def result_dims(self) -> tuple[str, ...]:
        """The dimensions its array results get in the archive: those their fields' metadata
        declares (``engine.params.declared_dims``; an array result without is refused)."""
        if self.result is None:
            return ()
        hints = typing.get_type_hints(self.result)
        out: list[str] = []
        for f in dataclasses.fields(self.result):
            hint = hints.get(f.name)
            if typing.get_origin(hint) not in (np.ndarray, tuple) and hint is not np.ndarray:
                continue
            out += declared_dims(self.result.__name__, f.name, f.metadata) or ()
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


def _tilt_check(s: engine.TiltSettings, contact: engine.ContactParams, run: engine.RunParams,
                box: engine.Box, shape: engine.Shape) -> None:
    """A quasi-static mode the model's statics allow (``engine.check_quasi_static``), and a
    tilt that can fail and is watched (gravity on, a detector that sees a grain:
    ``engine.check_tilt``)."""
    engine.check_quasi_static(s, contact, run)
    engine.check_tilt(s, contact, box, shape)


PROTOCOLS: Mapping[str, Protocol] = {p.name: p for p in (
    Protocol("tilt", engine.TiltSettings, engine.TiltFailureResult, engine.tilt_failure,
             _tilt_cost, "tilt the prepared pile until it avalanches (Theta_s), and how it "
             "failed", check=_tilt_check, kernels=engine.tilt_use,
             headline=("theta_s", *STRUCTURE_HEADLINE), export=("before", "after"),
             animate=("avalanche",)),
    Protocol("collapse", engine.CollapseSettings, engine.CollapseResult, engine.collapse,
             _collapse_cost, "move the right wall out and record the slump",
             kernels=engine.collapse_use,
             headline=("slope_deg", *STRUCTURE_HEADLINE, "vx_std"), export=("collapse",),
             animate=("collapse",)),
    Protocol("prepare", None, None, None, _no_cost, "the prepared packing only"),
)}
NAMES: tuple[str, ...] = tuple(PROTOCOLS)
# every protocol's states, in registry order (the --what choices of export and animate)
EXPORT_STATES: tuple[ExportState, ...] = tuple(dict.fromkeys(
    s for p in PROTOCOLS.values() for s in p.export))
ANIMATE_STATES: tuple[AnimateState, ...] = tuple(dict.fromkeys(
    s for p in PROTOCOLS.values() for s in p.animate))


def with_state(kind: StateKind, state: str) -> tuple[str, ...]:
    """The names of the protocols whose cases have this export or animate state."""
    return tuple(p.name for p in PROTOCOLS.values() if state in p.states(kind))


def headline(name: str | None) -> tuple[str, ...]:
    """The headline variables of protocol ``name`` (``Protocol.headline``); for None or a
    name the registry does not know (an archive of no known protocol), every protocol's, in
    registry order."""
    if name is not None and name in PROTOCOLS:
        return PROTOCOLS[name].headline
    return tuple(dict.fromkeys(v for p in PROTOCOLS.values() for v in p.headline))


def get(name: str) -> Protocol:
    """The protocol of this name.

    Raises:
        KeyError: an unknown name; the message lists the allowed ones.
    """
    try:
        return PROTOCOLS[name]
    except KeyError:
        raise KeyError(f"protocol = {name!r}; allowed: {', '.join(NAMES)}") from None
