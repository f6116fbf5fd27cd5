"""One case as the engine sees it: ``CaseSpec``, built once from a study's values.

Contract: ``build_spec(values, schema)`` maps a case's values (dotted study key → value, every
key of the schema) onto the engine's objects — Box, ContactParams, RunParams, PrepareSettings
and the protocol's settings — and returns a frozen ``CaseSpec``; with ``check=True`` it also
runs the checks that involve several keys (the step against the stability limit, the grain and
the pile against the box). A refusal raises ``KeyRefused`` naming the study key: an engine
``ParameterError`` names its class and field, and the schema knows which key feeds that field
of that object, so no message text is read.

The grid builds one ``CaseSpec`` per case; it is what a dask worker receives (the engine
objects themselves, nothing to rebuild) and what a case id hashes: ``payload()`` (and the stage
id ``stage_payload()``) is the canonical content of everything that determines the result.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import typing
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Generic, TypeAlias, TypeVar

import engine
from engine.params import check_range

from ..protocols import Protocol
from .schema import Schema

# triangular close packing of disks of radius r: area 2 sqrt(3) r^2 per element
AREA_PER_ELEMENT = 2.0 * math.sqrt(3.0)
# the shape family a study file describes (scene.aspect, scene.spacing)
SHAPE_KIND = "linear_nmer"

# the settings a protocol of the registry takes (None: a protocol without any, 'prepare')
ProtocolSettings: TypeAlias = engine.TiltSettings | engine.CollapseSettings | None
# covariant: a CaseSpec[TiltSettings] is a CaseSpec[ProtocolSettings] (the spec is frozen)
S = TypeVar("S", bound=ProtocolSettings, covariant=True)
T = TypeVar("T", engine.TiltSettings, engine.CollapseSettings)


class KeyRefused(ValueError):
    """A study value that the engine or a case check refuses, found before any work.

    Attributes:
        path: the dotted study key at fault.
        allowed: what would be accepted, in words.
    """

    def __init__(self, path: str, allowed: str) -> None:
        self.path = path
        self.allowed = allowed
        super().__init__(f"{path}: allowed: {allowed}")


@dataclass(frozen=True)
class CaseSpec(Generic[S]):
    """Everything one case runs with: engine objects, resolved (defaults filled in).

    Generic in its protocol's settings: ``CaseSpec[engine.TiltSettings]`` is a tilt case's
    (``ProtocolSettings``, the union, when the protocol is not known statically).

    Attributes:
        protocol: what the case does after the preparation (``workflows.protocols``).
        box: the container.
        aspect: elements per grain (a linear n-mer; aspect ratio = aspect).
        spacing: centre spacing of a grain's elements [length].
        contact: the force law.
        run: the integration (always the serial kernels: one thread per worker).
        prepare: how the packing is made.
        seed: random seed of the preparation.
        settings: the protocol's settings (None for a protocol without any).
        structure: also analyse the prepared packing (P_d, psi6, grain-axis order).
    """

    protocol: Protocol
    box: engine.Box
    aspect: int
    spacing: float
    contact: engine.ContactParams
    run: engine.RunParams
    prepare: engine.PrepareSettings
    seed: int
    settings: S
    structure: bool

    def settings_as(self, cls: type[T]) -> T:
        """The settings as the class of the protocol the caller checked it has.

        Raises:
            TypeError: they are another protocol's (a programming error: check first).
        """
        if not isinstance(self.settings, cls):
            raise TypeError(f"CaseSpec.settings_as: a {self.protocol.name!r} case has "
                            f"{type(self.settings).__name__}, not {cls.__name__}")
        return self.settings

    @property
    def shape(self) -> engine.Shape:
        """The grain (``engine.linear_nmer(aspect, spacing)``)."""
        return engine.linear_nmer(self.aspect, self.spacing)

    def stage_payload(self) -> dict[str, Any]:
        """Everything that determines the prepared packing (the stage id hashes it).

        ``run`` is the RunParams the preparation integrates with (``engine.preparation_run``):
        a drop with its own scheme does not depend on the model's dt or integrator, so studies
        that differ only there share its packings, and a different scheme is another packing.
        """
        return {
            "box": dataclasses.asdict(self.box),
            "shape": {"kind": SHAPE_KIND, "n": self.aspect, "spacing": self.spacing},
            "contact": dataclasses.asdict(self.contact),
            "run": dataclasses.asdict(engine.preparation_run(self.contact, self.run,
                                                             self.prepare)),
            "prepare": dataclasses.asdict(self.prepare),
            "seed": self.seed,
        }

    def payload(self) -> dict[str, Any]:
        """Everything that determines the case's result (the case id hashes it)."""
        out = self.stage_payload()
        out["model_run"] = dataclasses.asdict(self.run)
        out["protocol"] = self.protocol.name
        out["settings"] = None if self.settings is None else dataclasses.asdict(self.settings)
        out["outputs"] = {"structure": self.structure}
        return out

    def mobile_elements(self) -> float:
        """Mobile elements of the pile (from fill_height: the close-packed count) [1]."""
        p = self.prepare
        if p.fill_height is not None:
            r = self.contact.radius
            return self.box.right_x * p.fill_height / (AREA_PER_ELEMENT * r * r)
        return float(p.n_elements)

    def element_steps(self) -> tuple[float, float]:
        """Upper bounds on the element-steps of the case: (its preparation, its protocol).

        Preparation: a lattice relaxes at most ``max_time``; a stream drop feeds n/feed_rate
        time units (about n/2 elements present on average) then settles at most ``max_time``;
        a slow drop may settle up to ``max_time`` after every grain. Protocol: its registered
        ``cost`` (a ramp tilt runs at most max_angle/rate, a stepped tilt max_angle/step
        relaxations of relax_max, a collapse its duration).
        """
        dt = self.run.dt
        dt_prep = engine.preparation_run(self.contact, self.run, self.prepare).dt
        p = self.prepare
        n = self.mobile_elements()
        if p.method == "lattice":
            prep = p.max_time / dt_prep * n
        elif p.feed == "slow":
            prep = (n / self.aspect) * p.max_time / dt_prep * n / 2.0
        else:
            prep = (n / p.feed_rate) / dt_prep * n / 2.0 + p.max_time / dt_prep * n
        return prep, self.protocol.cost(self.settings, dt, n)


def allowed_of(e: engine.ParameterError) -> str:
    """What an engine refusal that names no study key allows, with the field it names."""
    return f"{e.allowed_text} ({e.owner}.{e.name})"


def _construct(cls: type, kwargs: dict[str, Any], paths: Mapping[str, str]) -> Any:
    """cls(**kwargs); an engine ParameterError becomes a KeyRefused naming the study key."""
    try:
        return cls(**kwargs)
    except engine.ParameterError as e:
        if e.name in paths:
            raise KeyRefused(paths[e.name], e.allowed_text) from e
        raise


def _groups(values: Mapping[str, Any], schema: Schema) -> tuple[
        dict[str, dict[str, Any]], dict[str, dict[str, str]]]:
    """Engine object ('box', 'contact', …, 'protocol.detector') → field → value, and → key."""
    groups: dict[str, dict[str, Any]] = {}
    paths: dict[str, dict[str, str]] = {}
    for path, p in schema.params.items():
        if p.target == "study":
            continue
        groups.setdefault(p.target, {})[p.attr] = values.get(path, p.default)
        paths.setdefault(p.target, {})[p.attr] = path
    return groups, paths


@functools.cache
def _type_hints(cls: type) -> dict[str, Any]:
    """``typing.get_type_hints`` (about 0.5 ms a class) once per settings class."""
    return typing.get_type_hints(cls)


def _settings(cls: type, target: str, groups: dict[str, dict[str, Any]],
              paths: dict[str, dict[str, str]]) -> Any:
    """The protocol's settings, nested dataclasses (detector, rest) built first."""
    kwargs = dict(groups.get(target, {}))
    hints = _type_hints(cls)
    for f in dataclasses.fields(cls):
        sub = f"{target}.{f.name}"
        if sub in groups and dataclasses.is_dataclass(hints.get(f.name)):
            kwargs[f.name] = _settings(hints[f.name], sub, groups, paths)
    return _construct(cls, kwargs, paths.get(target, {}))


def build_spec(values: Mapping[str, Any], schema: Schema,
               check: bool = True) -> CaseSpec[ProtocolSettings]:
    """The CaseSpec of one case's values.

    Args:
        values: every schema key's value (``loader.load_study`` fills the defaults).
        schema: the study's schema.
        check: also check the step against the stability limit and grain/pile against the box.

    Raises:
        KeyRefused: a value the engine or the checks refuse, naming its study key.
        ValueError: an engine refusal that names no single key.
    """
    groups, paths = _groups(values, schema)
    box = _construct(engine.Box, groups["box"], paths["box"])
    contact = _construct(engine.ContactParams, groups["contact"], paths["contact"])
    run = _construct(engine.RunParams, {**groups["run"], "parallel": False}, paths["run"])
    prep = _construct(engine.PrepareSettings, groups["prepare"], paths["prepare"])
    n = groups["shape"]["n"]
    if n < 1:
        raise KeyRefused("scene.aspect", "an integer >= 1 (elements per grain)")
    spacing = groups["shape"]["spacing"]
    spacing = 2.0 * contact.radius if spacing is None else float(spacing)
    try:  # a length like the engine's: in the magnitude range
        check_range("Shape", "spacing", spacing, 0.0, open_low=True)
    except engine.ParameterError as e:
        raise KeyRefused("scene.spacing", e.allowed_text) from e
    seed = groups["seed"]["seed"]
    if seed < 0:
        raise KeyRefused("scene.seed", "an integer >= 0")
    proto = schema.protocol
    settings: ProtocolSettings = None
    if proto.settings is not None:
        settings = _settings(proto.settings, "protocol", groups, paths)
    structure = bool(groups.get("outputs", {}).get("structure", False))
    spec = CaseSpec[ProtocolSettings](proto, box, int(n), spacing, contact, run, prep,
                                      int(seed), settings, structure)
    if check:
        check_spec(spec, paths)
    return spec


def _owners(o: CaseSpec[ProtocolSettings]) -> dict[str, str]:
    """Engine class name → the target of its fields in the schema ('box', 'protocol.detector')."""
    out = {"Box": "box", "ContactParams": "contact", "RunParams": "run",
           "PrepareSettings": "prepare", "Shape": "shape"}
    if o.settings is not None:
        out[type(o.settings).__name__] = "protocol"
        for f in dataclasses.fields(o.settings):
            v = getattr(o.settings, f.name)
            if dataclasses.is_dataclass(v):
                out.setdefault(type(v).__name__, f"protocol.{f.name}")
    return out


def _engine_check(o: CaseSpec[ProtocolSettings], paths: Mapping[str, Mapping[str, str]], check: Any,
                  *args: Any) -> None:
    """Run an engine check; its ParameterError becomes a KeyRefused naming the study key of
    the field it names (an unknown field: the error as it is)."""
    try:
        check(*args)
    except engine.ParameterError as e:
        path = paths.get(_owners(o).get(e.owner, ""), {}).get(e.name)
        if path is None:
            raise
        raise KeyRefused(path, e.allowed_text) from e


def check_spec(o: CaseSpec[ProtocolSettings], paths: Mapping[str, Mapping[str, str]]) -> None:
    """Checks that involve several keys, before any work (SPEC §1 time step, §2 scenes, and
    the engine's checks of what cannot work: ``engine.check_preparation``, then the protocol's
    own, ``Protocol.check``).

    Args:
        o: the case.
        paths: schema target → engine field → study key (``_groups``).

    Raises:
        KeyRefused: naming the key to change.
    """
    scheme = (f"integrator '{o.run.integrator}'" if o.run.dynamics == "inertial"
              else "the overdamped dynamics")
    try:
        engine.check_dt(o.contact, o.run)
    except engine.StepTooLarge as e:
        raise KeyRefused(
            "model.dt",
            f"dt < {e.limit:.4g}, the stability limit of {scheme} for "
            f"k_g = {o.contact.k_g:g}, gamma = {o.contact.gamma:g}, "
            f"gamma_s = {o.contact.gamma_s:g}, eta = {o.contact.eta:g}",
        ) from e
    except engine.ParameterError as e:  # the run against the contact law (check_dynamics)
        raise KeyRefused(f"model.{e.name}", e.allowed_text) from e
    if (o.contact.friction and o.prepare.method == "drop"
            and o.prepare.prep_integrator == "verlet"):
        raise KeyRefused("scene.prep_integrator",
                         "'euler' or 'model' with static friction (mu > 0 or stick plates; the "
                         "frictional kernels integrate by semi-implicit Euler)")
    # the radius, the grain, one grain's elements and a lattice's spacing against the box:
    # the worker's check
    _engine_check(o, paths, engine.check_scene, o.box, o.shape, o.contact, o.prepare)
    r = o.contact.radius
    inner = o.box.right_x
    height = o.box.height
    if o.prepare.fill_height is not None:
        if o.prepare.fill_height > height - r:
            raise KeyRefused("scene.fill_height", f"<= box height - r_g = {height - r:g}")
    else:
        capacity = math.floor(inner * height / (AREA_PER_ELEMENT * r * r))
        if o.prepare.n_elements > capacity:
            raise KeyRefused(
                "scene.n_elements",
                f"<= {capacity}, the close-packed capacity of a {inner:g} x {height:g} box of "
                f"elements of radius {r:g}",
            )
    _engine_check(o, paths, engine.check_preparation, o.box, o.contact, o.run, o.prepare)
    if o.protocol.check is not None:  # the protocol's own (``Protocol.check``)
        _engine_check(o, paths, o.protocol.check, o.settings, o.contact, o.run, o.box, o.shape)

