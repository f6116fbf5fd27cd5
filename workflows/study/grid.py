"""Grid axes and their expansion into cases.

Contract: ``parse_grid`` reads the [grid] table into ``Axis`` objects (appending a StudyError for
every bad axis), ``expand`` takes the product of the axes in file order (C order: the last axis
varies fastest) over the base values, and ``check_cases`` builds the engine objects of every
case, checks them (stability limit, grain and pile against the box) and gives each its
identity. Axis forms, keyed by a dotted path ('model.k_g') or a unique short name ('k_g')::

    aspect = [1, 2, 3]                                   # explicit list
    k_g = {start = 10, stop = 40, num = 4}               # linear range, both ends included
    dt = {start = 1e-3, stop = 1e-2, num = 3, scale = "log"}   # logarithmic range
    tilt_rate = {start = 1e-3, stop = 4e-3, step = 1e-3}       # linear range by step
    seed = 10                                            # seeds 0..9 (also a list, or
                                                         #   {start = 100, num = 10})
    [grid.zip.size]                                      # axes that vary together: one
    radius = [0.4, 0.2]                                  #   dimension 'size' (index 0..n-1)
    width = [20.0, 10.0]                                 #   with one coordinate per member
    height = [36.0, 18.0]

Values made by ranges are rounded to 12 significant digits, so 0.1 + 0.2 style noise never
reaches a case's identity; the rounded value is the one the case runs with.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from engine.errors import ParameterError

from . import identity
from .case import CaseSpec, KeyRefused, ProtocolSettings, allowed_of, build_spec
from .errors import StudyError
from .names import group_name_problem, names_in_use
from .schema import INT64, INT64_TEXT, MISSING, Schema, TypeRefused

RANGE_KEYS = frozenset({"start", "stop", "num", "step", "scale"})
SEED_PATH = "scene.seed"
SIG_DIGITS = 12


def round_sig(x: float) -> float:
    """Round to ``SIG_DIGITS`` significant digits (range values; see module docstring)."""
    return float(f"{x:.{SIG_DIGITS}g}")


@dataclass(frozen=True)
class Axis:
    """One dimension of the grid.

    Attributes:
        dim: dimension name in the archive (a parameter's short name, or the zip group name).
        key: the key as written, for messages ('grid.aspect', 'grid.zip.size').
        members: (path, values) pairs; one for a plain axis, several for a zip group.
        zipped: True for a zip group (coordinate = index, one coordinate per member).
    """

    dim: str
    key: str
    members: tuple[tuple[str, Sequence[Any]], ...]
    zipped: bool = False

    @property
    def size(self) -> int:
        return len(self.members[0][1])

    @property
    def paths(self) -> tuple[str, ...]:
        return tuple(p for p, _ in self.members)

    def coord(self) -> Sequence[Any]:
        """Values of the dimension coordinate (index for a zip group)."""
        return range(self.size) if self.zipped else self.members[0][1]


@dataclass(frozen=True)
class Grid:
    """The axes of a study, in file order."""

    axes: tuple[Axis, ...]

    @property
    def dims(self) -> tuple[str, ...]:
        return tuple(a.dim for a in self.axes)

    @property
    def shape(self) -> tuple[int, ...]:
        return tuple(a.size for a in self.axes)

    @property
    def n_cases(self) -> int:
        return math.prod(self.shape)

    def axis(self, dim: str) -> Axis:
        for a in self.axes:
            if a.dim == dim:
                return a
        raise KeyError(dim)

    def member_dims(self, schema: Schema) -> dict[str, str]:
        """Coordinate name → dimension, for every varied parameter (zip members included)."""
        out: dict[str, str] = {}
        for a in self.axes:
            for p in a.paths:
                out[schema.dim_name(p)] = a.dim
        return out


@dataclass(frozen=True)
class Case:
    """One fully resolved case.

    Attributes:
        index: position along each grid dimension.
        point: dimension/coordinate name → value of the varied parameters (zip members too).
        params: dotted path → value of every parameter (what the study file said, resolved;
            kept in the store's records for their readers).
        spec: the engine objects the case runs with (what a worker receives).
        case_id: identity of the case (``identity.case_id`` of ``spec.payload()``).
        stage_id: identity of its preparation (``identity.stage_id``).
    """

    index: tuple[int, ...]
    point: Mapping[str, Any]
    params: Mapping[str, Any]
    spec: CaseSpec[ProtocolSettings]
    case_id: str
    stage_id: str

    def label(self) -> str:
        return ", ".join(f"{k} = {v!r}" for k, v in self.point.items()) or "(single case)"


def _values(
    file: str, key: str, spec: Any, path: str, schema: Schema, errors: list[StudyError],
    distinct: bool = True,
) -> Sequence[Any] | None:
    """The values of one axis spec, or None after appending errors.

    A plain axis needs distinct values (they are its coordinate); a zip member may repeat
    values (``preparation = ["lattice", "lattice", "drop"]`` next to ``aspect = [1, 2, 3]``).
    """
    p = schema.params[path]
    forms = ("a list of values, a range table {start, stop, num[, scale = \"log\"]} or "
             "{start, stop, step}")
    if path == SEED_PATH:
        forms = "a number of seeds N (seeds 0..N-1), a list of seeds or {start, num}"
    if path == SEED_PATH and isinstance(spec, int) and not isinstance(spec, bool):
        if spec < 1:
            errors.append(StudyError(file, key, spec, "a number of seeds >= 1"))
            return None
        return range(spec)  # a range, not a tuple: seed = 10**7 costs no memory
    if isinstance(spec, list):
        if not spec:
            errors.append(StudyError(file, key, spec, "a non-empty list"))
            return None
        out = []
        for v in spec:
            try:
                out.append(p.coerce(v))
            except TypeRefused as e:
                errors.append(StudyError(file, key, spec, f"a list of {e.allowed}"))
                return None
        if distinct and len(set(out)) != len(out):
            errors.append(StudyError(file, key, spec, "distinct values (a value repeats)"))
            return None
        return tuple(out)
    if isinstance(spec, dict) and set(spec) <= RANGE_KEYS and spec:
        return _range(file, key, spec, path, p.kind, errors)
    errors.append(StudyError(file, key, spec, forms))
    return None


def _range(
    file: str, key: str, spec: Mapping[str, Any], path: str, kind: str,
    errors: list[StudyError],
) -> Sequence[Any] | None:
    if kind not in ("float", "int"):
        errors.append(StudyError(file, key, spec, f"a list (a range needs a numeric key; "
                                 f"{path} is {kind})"))
        return None
    nums = {k: v for k, v in spec.items() if k != "scale"}
    for k, v in nums.items():
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            errors.append(StudyError(file, f"{key}.{k}", v, "a finite number"))
            return None
    scale = spec.get("scale", "linear")
    if scale not in ("linear", "log"):
        errors.append(StudyError(file, f"{key}.scale", scale, '"linear" or "log"'))
        return None
    if path == SEED_PATH and "stop" not in spec and "start" in spec and "num" in spec:
        start, num = spec["start"], spec["num"]
        if not (isinstance(start, int) and isinstance(num, int) and num >= 1 and start >= 0):
            errors.append(StudyError(file, key, spec, "{start >= 0, num >= 1} integers"))
            return None
        if start + num - 1 > INT64[1]:
            errors.append(StudyError(file, key, spec, "{start >= 0, num >= 1} integers, "
                                     "start + num - 1 <= 2^63 - 1 (the archive's int64)"))
            return None
        return range(start, start + num)
    if "start" not in spec or "stop" not in spec or ("num" in spec) == ("step" in spec):
        errors.append(StudyError(file, key, spec, "{start, stop, num[, scale]} or "
                                 "{start, stop, step}: start, stop and exactly one of num, step"))
        return None
    start, stop = float(spec["start"]), float(spec["stop"])
    if "num" in spec:
        num = spec["num"]
        if not isinstance(num, int) or num < 1:
            errors.append(StudyError(file, f"{key}.num", num, "an integer >= 1"))
            return None
        if scale == "log":
            if not (start > 0 and stop > 0):
                errors.append(StudyError(file, key, spec, "start > 0 and stop > 0 for a "
                                         "logarithmic range"))
                return None
            raw: np.ndarray = np.geomspace(start, stop, num)
        else:
            raw = np.linspace(start, stop, num)
    else:
        step = float(spec["step"])
        if scale == "log":
            errors.append(StudyError(file, key, spec, "num (not step) for a logarithmic range"))
            return None
        if step == 0 or (stop - start) / step < 0:
            errors.append(StudyError(file, f"{key}.step", spec["step"],
                                     "a non-zero step going from start towards stop"))
            return None
        n = math.floor((stop - start) / step + 1e-9) + 1
        raw = start + step * np.arange(n)
    vals = [round_sig(float(v)) for v in raw]
    if kind == "int":
        if any(v != round(v) for v in vals):
            errors.append(StudyError(file, key, spec, f"a range of integers ({path} is an "
                                     "integer key)"))
            return None
        vals = [round(v) for v in vals]
        if not all(INT64[0] <= v <= INT64[1] for v in vals):
            errors.append(StudyError(file, key, spec, f"a range of {INT64_TEXT}"))
            return None
    if len(set(vals)) != len(vals):
        errors.append(StudyError(file, key, spec, "a range of distinct values"))
        return None
    return tuple(vals)


def _flatten(spec: Mapping[str, Any], prefix: str, schema: Schema) -> list[tuple[str, Any]]:
    """Nested TOML tables (unquoted dotted keys: model.k_g = […]) → ('model.k_g', spec)."""
    out: list[tuple[str, Any]] = []
    for k, v in spec.items():
        name = f"{prefix}.{k}" if prefix else k
        is_range = isinstance(v, dict) and v and set(v) <= RANGE_KEYS
        if isinstance(v, dict) and not is_range and (
                name in ("scene", "model", "protocol") or
                any(p.startswith(name + ".") for p in schema.params)):
            out += _flatten(v, name, schema)
        else:
            out.append((name, v))
    return out


def _names_in_use(schema: Schema) -> dict[str, str]:
    """Every name an archive of this schema holds besides its zip groups' (``names``), the
    parameters' included: a group named after one (``seed``) would read as that parameter."""
    used = names_in_use(schema.result_names, schema.protocol.result_dims())
    short = schema.short_names()
    for p in schema.params.values():
        if p.table not in ("study", "outputs"):
            for name in (p.path, schema.dim_name(p.path), p.name):
                used.setdefault(name, f"the parameter {short.get(name, p.path)}")
    return used


def parse_grid(
    file: str, grid: Mapping[str, Any], schema: Schema, errors: list[StudyError]
) -> Grid:
    """Read the [grid] table (see the module docstring); append a StudyError per problem."""
    axes: list[Axis] = []
    seen: dict[str, str] = {}
    in_use = _names_in_use(schema)

    def resolve(key: str, shown: str, spec: Any) -> str | None:
        path, why = schema.resolve_key(key)
        if path is None:
            errors.append(StudyError(file, shown, spec, why))
            return None
        if path in seen:
            errors.append(StudyError(file, shown, spec,
                                     f"each parameter on one axis only ({path} is already "
                                     f"varied by {seen[path]})"))
            return None
        seen[path] = shown
        return path

    for key, spec in grid.items():
        if key == "zip":
            if not isinstance(spec, dict) or not spec:
                errors.append(StudyError(file, "grid.zip", spec,
                                         "named tables [grid.zip.NAME] of equal-length axes"))
                continue
            for group, members_raw in spec.items():
                gkey = f"grid.zip.{group}"
                why = group_name_problem(group, in_use)
                if why is not None:
                    errors.append(StudyError(file, gkey, group, why))
                    continue
                if not isinstance(members_raw, dict) or len(members_raw) < 2:
                    errors.append(StudyError(file, gkey, members_raw,
                                             "a table of two or more parameters to zip"))
                    continue
                members: list[tuple[str, Sequence[Any]]] = []
                for mkey, mspec in _flatten(members_raw, "", schema):
                    shown = f"{gkey}.{mkey}"
                    path = resolve(mkey, shown, mspec)
                    if path is None:
                        continue
                    vals = _values(file, shown, mspec, path, schema, errors, distinct=False)
                    if vals is not None:
                        members.append((path, vals))
                if len(members) != len(_flatten(members_raw, "", schema)):
                    continue
                lengths = {len(v) for _, v in members}
                if len(lengths) > 1:
                    errors.append(StudyError(
                        file, gkey, {schema.dim_name(p): len(v) for p, v in members},
                        "zipped axes of equal length"))
                    continue
                axes.append(Axis(group, gkey, tuple(members), zipped=True))
            continue
        for akey, aspec in _flatten({key: spec}, "", schema):
            shown = f"grid.{akey}"
            path = resolve(akey, shown, aspec)
            if path is None:
                continue
            vals = _values(file, shown, aspec, path, schema, errors)
            if vals is not None:
                axes.append(Axis(schema.dim_name(path), shown, ((path, vals),)))
    names: dict[str, str] = {}
    for a in axes:
        for n in (a.dim, *(schema.dim_name(p) for p in a.paths if a.zipped)):
            if n in names and names[n] != a.key:
                errors.append(StudyError(file, a.key, MISSING,
                                         f"a dimension name not used by {names[n]} ({n!r})"))
            names[n] = a.key
    return Grid(tuple(axes))


class CaseParams(Mapping[str, Any]):
    """The values of one case: the study's base values under the case's axis values.

    A view, not a copy: a grid of 10^5 cases shares one base dict (about 60 keys) instead of
    holding 10^5 copies of it.
    """

    __slots__ = ("_base", "_over")

    def __init__(self, base: Mapping[str, Any], over: Mapping[str, Any]) -> None:
        self._base = base
        self._over = over

    def __getitem__(self, key: str) -> Any:
        if key in self._over:
            return self._over[key]
        return self._base[key]

    def __iter__(self) -> Iterator[str]:
        yield from self._base
        yield from (k for k in self._over if k not in self._base)

    def __len__(self) -> int:
        return len(self._base) + sum(1 for k in self._over if k not in self._base)


Point = tuple[tuple[int, ...], dict[str, Any], CaseParams]


def expand(grid: Grid, base: Mapping[str, Any], schema: Schema) -> Iterator[Point]:
    """(index, point, params) of every grid point, C order over the axes in file order.

    A generator: ``check_cases`` consumes the points one by one.
    """
    names = [[(path, vals, schema.dim_name(path)) for path, vals in a.members]
             for a in grid.axes]
    for index in itertools.product(*(range(a.size) for a in grid.axes)):
        over: dict[str, Any] = {}
        point: dict[str, Any] = {}
        for a, members, i in zip(grid.axes, names, index, strict=True):
            if a.zipped:
                point[a.dim] = i
            for path, vals, name in members:
                over[path] = vals[i]
                point[name] = vals[i]
        yield tuple(index), point, CaseParams(base, over)


def count_cases(grid: Grid) -> int:
    """Number of cases of the grid, from the axis lengths alone (nothing expanded)."""
    return grid.n_cases


def sample_points(grid: Grid, base: Mapping[str, Any], schema: Schema, n: int) -> list[Point]:
    """Up to ``n`` grid points spread evenly over the flat C-order index (first and last
    included), built without expanding the grid: the cost estimate of a study refused for its
    size."""
    total = grid.n_cases
    flats = sorted({round(k * (total - 1) / max(n - 1, 1)) for k in range(min(n, total))})
    out: list[Point] = []
    for flat in flats:
        index = tuple(int(i) for i in np.unravel_index(flat, grid.shape)) if grid.axes else ()
        over: dict[str, Any] = {}
        point: dict[str, Any] = {}
        for a, i in zip(grid.axes, index, strict=True):
            if a.zipped:
                point[a.dim] = i
            for path, vals in a.members:
                over[path] = vals[i]
                point[schema.dim_name(path)] = vals[i]
        out.append((index, point, CaseParams(base, over)))
    return out


def _seed_axis(grid: Grid) -> int | None:
    """Position of a plain seed axis whose seeds are all >= 0, else None (see check_cases)."""
    for k, a in enumerate(grid.axes):
        if not a.zipped and a.paths == (SEED_PATH,):
            seeds = a.members[0][1]
            if all(isinstance(s, int) and s >= 0 for s in seeds):
                return k
    return None


def check_cases(
    file: str,
    grid: Grid,
    points: Iterable[Point],
    schema: Schema,
    errors: list[StudyError],
) -> list[Case]:
    """Build and check every case's CaseSpec; give each case its identity.

    A problem shared by many cases is reported once, with the number of cases and the first.
    The seed reaches nothing but ``CaseSpec.seed`` and the payloads' top-level "seed" (the
    checks of ``build_spec`` never read it), so the cases that differ only by their seed share
    one built and checked spec and one normalised payload, the seed swapped in: a grid of 10^5
    seeds validates in seconds (``tests/workflows/study/test_grid_size.py`` compares the ids
    with those built case by case).
    """
    found: dict[tuple[str, str, str], list[Any]] = {}
    out: list[Case] = []
    stage_cache: dict[str, str] = {}
    seed_k = _seed_axis(grid)
    shared: dict[tuple[int, ...], tuple[CaseSpec | None, Any, Any]] = {}  # see docstring
    n = 0
    for index, point, params in points:
        n += 1
        key = index[:seed_k] + index[seed_k + 1:] if seed_k is not None else None
        if key is not None and key in shared:
            spec0, stage_of, case_of = shared[key]
            if spec0 is None:  # refused: counted with the first case of this key
                found[case_of][0] += 1
                continue
            seed = params[SEED_PATH]
            out.append(Case(index, point, params, dataclasses.replace(spec0, seed=seed),
                            case_of(seed), stage_of(seed)))
            continue
        try:
            spec = build_spec(params, schema, check=True)
        except KeyRefused as e:
            k = (e.path, repr(params.get(e.path)), e.allowed)
            found.setdefault(k, [0, point, params.get(e.path, MISSING)])[0] += 1
            if key is not None and e.path != SEED_PATH:
                shared[key] = (None, None, k)
            continue
        except ParameterError as e:
            k = ("grid", "", allowed_of(e))
            found.setdefault(k, [0, point, MISSING])[0] += 1
            if key is not None:
                shared[key] = (None, None, k)
            continue
        stage_payload = spec.stage_payload()
        if key is not None:
            shared[key] = (spec, identity.seed_ids("stage", stage_payload),
                           identity.seed_ids("case", spec.payload()))
        skey = identity.canonical_json(stage_payload)
        if skey not in stage_cache:
            stage_cache[skey] = identity.stage_id(stage_payload)
        out.append(Case(index, point, params, spec, identity.case_id(spec.payload()),
                        stage_cache[skey]))
    varied = {p: a.key + (f".{schema.dim_name(p)}" if a.zipped else "")
              for a in grid.axes for p in a.paths}
    for (path, _v, allowed), (count, point, value) in found.items():
        where = ", ".join(f"{k} = {v!r}" for k, v in point.items())
        scope = f" (in {count} of {n} cases, e.g. {where})" if where else ""
        errors.append(StudyError(file, varied.get(path, path), value, allowed + scope))
    return out
