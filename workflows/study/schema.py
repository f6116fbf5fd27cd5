"""The keys a study file may hold, read off the engine's parameter dataclasses.

Contract: ``build_schema(protocol)`` returns the ``Schema`` of a study of that protocol: one
``Param`` per key, with its type (a ``Literal`` field's values are its choices), its default (the
engine's), the engine object and field it feeds, and the ``units`` and ``long_name`` the engine
declares in the field's metadata (``engine.params.param``). A field added to an engine
dataclass is a study key at once; the engine's ``__post_init__`` checks are the single source of
the allowed ranges. The tables (see ``workflows.study.loader`` for the file format):

=============  ===============================================================================
table          keys
=============  ===============================================================================
[study]        name (str, required), description (str, ""), protocol (str, required: a name
               of ``workflows.protocols.PROTOCOLS``)
[scene]        engine.Box fields (width, height, wall_spacing, floor, top, inner_width);
               engine.PrepareSettings fields except ``method`` (n_elements, fill_height, feed,
               feed_rate, rest_vmax, rest_ke, hold, check_every, max_time, …, lattice_relax,
               prep_integrator, prep_dt_fraction: the drop's own scheme); plus
               preparation (PrepareSettings.method), aspect (int >= 1, elements per linear
               grain; 1), spacing (float > 0, element spacing in a grain; default 2 r_g), seed
               (int >= 0; 0)
[model]        engine.ContactParams fields and engine.RunParams fields except ``parallel``
               (cases always run the serial kernels, one thread per worker)
[protocol]     the fields of the protocol's settings dataclass; a nested dataclass field (e.g.
               ``detector``) is a sub-table [protocol.detector]
[outputs]      structure (bool, false: Delaunay analysis P_d, psi6 of the prepared packing),
               variables (list of str, []: archive only these result variables; [] = all)
[grid]         the axes; see ``workflows.study.grid``
=============  ===============================================================================
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import types
import typing
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import engine

from .. import protocols
from ..protocols import Protocol
from .errors import StudyError, format_value

MISSING = StudyError.MISSING
# integers the archive holds: netCDF int64 (seed 2^64 ran every case and then wrote no archive)
INT64 = (-(2**63), 2**63 - 1)
INT64_TEXT = "an integer in [-2^63, 2^63 - 1] (the archive's int64)"


class TypeRefused(TypeError):
    """A TOML value of a type (or a choice) the key does not take (``Param.coerce``).

    Attributes:
        allowed: what the key takes, in words (``Param.describe_type``).
    """

    def __init__(self, allowed: str) -> None:
        self.allowed = allowed
        super().__init__(allowed)
TABLES: tuple[str, ...] = ("study", "scene", "model", "protocol", "outputs", "grid")
# scene/model keys that are not engine dataclass fields
RUN_EXCLUDED = ("parallel",)
PREPARE_RENAMED = {"method": "preparation"}
# a protocol's nested PrepareSettings (its rest criterion) exposes only these fields
REST_FIELDS = ("rest_vmax", "rest_ke", "hold", "check_every")


# --------------------------------------------------------------------------- parameters
@dataclass(frozen=True)
class Param:
    """One study key.

    Attributes:
        path: dotted key path, e.g. 'model.k_g', 'protocol.detector.v_min'.
        kind: 'float', 'int', 'str', 'bool', 'list[str]' or 'any'.
        default: the default value (the engine's), ``MISSING`` when required.
        optional: None is a legal value (the engine treats it as "not set"); TOML cannot write
            None, so it is only ever the default.
        target: which engine object it feeds: 'box', 'prepare', 'shape', 'seed', 'contact',
            'run', 'protocol' (nested: 'protocol.detector'), 'study' or 'outputs'.
        attr: the field name on the target.
        long_name: what it is, from the engine field's metadata.
        units: its UDUNITS units ('1' for numbers without and for model units, '' for text and
            flags).
        units_model: its unit in the paper's model units ('length', 'time/degree'; as
            ``units`` where that is physical).
        choices: allowed strings of a choice field.
    """

    path: str
    kind: str
    default: Any
    optional: bool
    target: str
    attr: str
    long_name: str = ""
    units: str = ""
    choices: tuple[str, ...] = ()
    units_model: str = ""

    @property
    def doc(self) -> str:
        """One line for ``repose validate --schema``: the long name and the units."""
        unit = self.units_model or self.units
        shown = unit not in ("", "1")
        return self.long_name + (f" [{unit}]" if shown else "")

    @property
    def table(self) -> str:
        return self.path.split(".", 1)[0]

    @property
    def name(self) -> str:
        return self.path.rsplit(".", 1)[-1]

    def describe_type(self) -> str:
        base = {"float": "a number", "int": "an integer", "str": "a string", "bool": "true/false",
                "list[str]": "a list of strings", "list[float]": "a list of numbers",
                "any": "a value"}[self.kind]
        if self.choices:
            base = "one of " + ", ".join(f'"{c}"' for c in self.choices)
        return base

    def coerce(self, value: Any) -> Any:
        """Check a TOML value's type and convert it (int → float for float keys).

        Raises:
            TypeRefused: naming what the key takes.
        """
        k = self.kind
        if k == "float":
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise TypeRefused(self.describe_type())
            return float(value)
        if k == "int":
            if isinstance(value, bool) or not isinstance(value, int):
                raise TypeRefused(self.describe_type())
            if not INT64[0] <= value <= INT64[1]:
                raise TypeRefused(INT64_TEXT)
            return int(value)
        if k == "str":
            if not isinstance(value, str):
                raise TypeRefused(self.describe_type())
            if self.choices and value not in self.choices:
                raise TypeRefused(self.describe_type())
            return value
        if k == "bool":
            if not isinstance(value, bool):
                raise TypeRefused(self.describe_type())
            return value
        if k == "list[str]":
            if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
                raise TypeRefused(self.describe_type())
            return tuple(value)
        if k == "list[float]":
            if not isinstance(value, list) or any(
                    isinstance(v, bool) or not isinstance(v, int | float) for v in value):
                raise TypeRefused(self.describe_type())
            return tuple(float(v) for v in value)
        if isinstance(value, dict | list):
            raise TypeRefused("a scalar value")
        return value


def _kind(hint: Any) -> tuple[str, bool, tuple[str, ...], type | None]:
    """(kind, optional, choices, nested dataclass) of a resolved type hint."""
    optional = False
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(hint) if a is not type(None)]
        optional = len(args) < len(typing.get_args(hint))
        hint = args[0] if len(args) == 1 else Any
        origin = typing.get_origin(hint)
    if origin is typing.Literal:
        return "str", optional, tuple(str(a) for a in typing.get_args(hint)), None
    if dataclasses.is_dataclass(hint):
        return "table", optional, (), hint  # type: ignore[return-value]
    if hint is bool:
        return "bool", optional, (), None
    if hint is int:
        return "int", optional, (), None
    if hint is float:
        return "float", optional, (), None
    if hint is str:
        return "str", optional, (), None
    if origin in (tuple, list):
        args = [a for a in typing.get_args(hint) if a is not Ellipsis]
        if args and all(a is float for a in args):
            return "list[float]", optional, (), None
        if args and all(a is str for a in args):
            return "list[str]", optional, (), None
    return "any", optional, (), None


def _field_default(f: dataclasses.Field[Any]) -> Any:
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    return MISSING


def _dataclass_params(
    cls: type, table: str, target: str, exclude: Sequence[str] = (),
    rename: Mapping[str, str] | None = None, only: Sequence[str] | None = None,
) -> list[Param]:
    """Params for the fields of an engine dataclass (nested dataclasses become sub-tables).

    A nested ``PrepareSettings`` (a protocol's rest criterion) exposes only ``REST_FIELDS``.
    """
    rename = rename or {}
    hints = typing.get_type_hints(cls)
    out: list[Param] = []
    for f in dataclasses.fields(cls):
        if f.name in exclude or not f.init or (only is not None and f.name not in only):
            continue
        kind, optional, choices, nested = _kind(hints.get(f.name, Any))
        key = rename.get(f.name, f.name)
        if nested is not None:
            sub_only = REST_FIELDS if nested.__name__ == "PrepareSettings" else None
            out += _dataclass_params(nested, f"{table}.{key}", f"{target}.{f.name}",
                                     only=sub_only)
            continue
        default = _field_default(f)
        out.append(Param(f"{table}.{key}", kind, default, optional, target, f.name,
                         f.metadata.get("long_name", f.name), f.metadata.get("units", ""),
                         choices, f.metadata.get("units_model", "")))
    return out


@dataclass(frozen=True)
class Schema:
    """Every key a study file of one protocol may hold.

    Attributes:
        params: dotted path → Param, in table order.
        protocol: the protocol (``workflows.protocols``).
    """

    protocol: Protocol
    params: Mapping[str, Param]

    @property
    def result_names(self) -> tuple[str, ...]:
        return self.protocol.result_names()

    def table_keys(self, table: str) -> list[str]:
        return [p.path.split(".", 1)[1] for p in self.params.values() if p.table == table]

    def short_names(self) -> dict[str, str]:
        """Canonical short name → path (computed once per schema: a grid of 10^5 cases asks
        for it per case).

        A short name is a key's last component. When several keys share it, it names the one
        nested least deep, if that one is unique: ``check_every`` is ``scene.check_every``,
        not ``protocol.detector.check_every``; otherwise the short name is ambiguous.
        """
        return dict(self._short())

    def _short(self) -> dict[str, str]:
        cached: dict[str, str] | None = self.__dict__.get("_short_names")
        if cached is not None:
            return cached
        count: dict[str, list[str]] = {}
        for p in self.params.values():
            if p.table in ("study", "outputs"):
                continue
            count.setdefault(p.name, []).append(p.path)
        out: dict[str, str] = {}
        for n, paths in count.items():
            depth = min(p.count(".") for p in paths)
            top = [p for p in paths if p.count(".") == depth]
            if len(top) == 1:
                out[n] = top[0]
        object.__setattr__(self, "_short_names", out)  # frozen: params never change
        return out

    def resolve_key(self, key: str) -> tuple[str | None, str]:
        """Path of a grid key (dotted path or unique short name), or (None, why not)."""
        if key in self.params and self.params[key].table not in ("study", "outputs"):
            return key, ""
        short = self.short_names()
        if key in short:
            return short[key], ""
        ambiguous = [p.path for p in self.params.values()
                     if p.name == key and p.table not in ("study", "outputs")]
        if len(ambiguous) > 1:
            return None, "one of " + ", ".join(ambiguous) + " (the short name is ambiguous)"
        names = sorted(set(short) | {p for p in self.params if not p.startswith(("study.",
                                                                             "outputs."))})
        hint = difflib.get_close_matches(key, names, n=1)
        more = f" (did you mean {hint[0]!r}?)" if hint else ""
        return None, "a scene, model or protocol parameter" + more

    def dim_name(self, path: str) -> str:
        """Archive name of a parameter: its short name when unique, else the dotted path."""
        name = path.rsplit(".", 1)[-1]
        return name if self._short().get(name) == path else path


def flatten_table(table: Mapping[str, Any], prefix: str, schema: Schema) -> Iterable[
        tuple[str, Any]]:
    """Flatten sub-tables to dotted paths, keeping dicts that are not schema sub-tables."""
    for k, v in table.items():
        path = f"{prefix}.{k}"
        if isinstance(v, dict) and any(p.startswith(path + ".") for p in schema.params):
            yield from flatten_table(v, path, schema)
        else:
            yield path, v


def build_schema(protocol: str) -> Schema:
    """The schema of a study with this protocol (see the module docstring).

    Raises:
        KeyError: an unknown protocol (the message lists the allowed ones).
    """
    proto = protocols.get(protocol)
    params: list[Param] = [
        Param("study.name", "str", MISSING, False, "study", "name", "short name of the study"),
        Param("study.description", "str", "", False, "study", "description", "what it is for"),
        Param("study.protocol", "str", MISSING, False, "study", "protocol",
              "what a case does", "", protocols.NAMES),
    ]
    params += _dataclass_params(engine.Box, "scene", "box")
    params += [
        Param("scene.aspect", "int", 1, False, "shape", "n",
              "grain aspect ratio (elements per grain)", "1"),
        Param("scene.spacing", "float", None, True, "shape", "spacing",
              "centre spacing of a grain's elements; default 2 r_g", "length"),
        Param("scene.seed", "int", 0, False, "seed", "seed",
              "random seed of the preparation", "1"),
    ]
    params += _dataclass_params(engine.PrepareSettings, "scene", "prepare",
                                rename=PREPARE_RENAMED)
    params += _dataclass_params(engine.ContactParams, "model", "contact")
    params += _dataclass_params(engine.RunParams, "model", "run", exclude=RUN_EXCLUDED)
    if proto.settings is not None:
        params += _dataclass_params(proto.settings, "protocol", "protocol")
    params += [
        Param("outputs.structure", "bool", False, False, "outputs", "structure",
              "Delaunay analysis of the prepared packing: p_d, psi6"),
        Param("outputs.variables", "list[str]", (), False, "outputs", "variables",
              "archive only these result variables (empty: all)"),
    ]
    by_path: dict[str, Param] = {}
    for p in params:
        if p.path in by_path:
            raise RuntimeError(f"study schema: key {p.path} defined twice")  # engine clash
        by_path[p.path] = p
    return Schema(proto, by_path)


def describe_schema(protocol: str) -> list[tuple[str, str, str, str]]:
    """(key, type, default, description) rows of the schema, for ``repose validate --schema``."""
    schema = build_schema(protocol)
    rows = []
    for p in schema.params.values():
        d = "(required)" if p.default is MISSING else ("(not set)" if p.default is None
                                                      else format_value(p.default))
        if isinstance(p.default, float) and math.isfinite(p.default):
            d = f"{p.default:g}"
        rows.append((p.path, p.describe_type(), d, p.doc))
    return rows
