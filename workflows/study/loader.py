"""Reading a study file: TOML → validated, expanded ``Study``.

Contract: ``load_study(path, overrides)`` reads a study file, applies ``--set`` overrides, checks
every key, type and range against the protocol's schema (``workflows.study.schema``), expands
the grid (``workflows.study.grid``) into cases, each with its ``CaseSpec`` and identity, and
checks every case (step against the stability limit, grain against the box) before any work
starts. It raises ``StudyErrors`` listing every problem, each formatted
``file: key = value — allowed: …``; on success it returns a ``Study`` whose ``cases`` are fully
resolved. Defaults are the engine's defaults (SPEC §1). Integers are accepted for float keys and
stored as floats, so ``k_g = 20`` and ``k_g = 20.0`` are the same case.
"""

from __future__ import annotations

import copy
import difflib
import math
import os
import re
import stat
import tomllib
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from engine.errors import ParameterError

from .. import protocols
from ..protocols import Protocol
from .case import KeyRefused, allowed_of, build_spec
from .errors import StudyError, StudyErrors, format_value
from .grid import RANGE_KEYS, Case, Grid, check_cases, expand, parse_grid
from .schema import MISSING, TABLES, Schema, TypeRefused, build_schema, flatten_table


# -------------------------------------------------------------------------------- study
@dataclass(frozen=True)
class Study:
    """A validated study.

    Attributes:
        file: path of the study file.
        text: the file's text (provenance).
        overrides: the ``--set`` overrides applied, as given.
        name, description: from [study].
        protocol: the protocol (``workflows.protocols``) named by study.protocol.
        schema: the key schema of this protocol.
        base: dotted path → value of every scene/model/protocol/outputs key, defaults filled.
        grid: the axes.
        cases: the expanded cases, grid order, each with its CaseSpec and identity.
        raw: the parsed TOML after overrides.
        notes: what the user should know but is not an error, one line each (a file value a
            grid axis replaces); ``repose validate`` and ``run`` print them.
    """

    file: str
    text: str
    overrides: tuple[str, ...]
    name: str
    description: str
    protocol: Protocol
    schema: Schema
    base: Mapping[str, Any]
    grid: Grid
    cases: tuple[Case, ...]
    raw: Mapping[str, Any] = field(repr=False)
    notes: tuple[str, ...] = ()

    @property
    def n_cases(self) -> int:
        return len(self.cases)

    @property
    def stage_ids(self) -> list[str]:
        """Distinct preparation stages, in first-use order."""
        return list(dict.fromkeys(c.stage_id for c in self.cases))


def parse_override(item: str) -> tuple[list[str], Any]:
    """Split 'a.b.c=VALUE' into a key path and a TOML-parsed value.

    The value is TOML (``[0,1]``, ``1e-3``, ``"drop"``, ``true``); a bare word that is not TOML
    (``drop``) is taken as a string. Grid keys keep their own dots: ``grid.model.k_g=[1,2]``
    sets the axis 'model.k_g'; ``grid.zip.size.radius=[…]`` a member of the zip group 'size'.

    Raises:
        ValueError: no '=' or an empty key.
    """
    if "=" not in item:
        raise ValueError(f"--set {item!r}: expected KEY=VALUE")
    key, text = item.split("=", 1)
    key = key.strip()
    if not key:
        raise ValueError(f"--set {item!r}: empty key")
    try:
        value = tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        value = text.strip()
    parts = key.split(".")
    if parts[0] == "grid" and len(parts) > 2:
        if parts[1] == "zip" and len(parts) > 3:
            parts = ["grid", "zip", parts[2], ".".join(parts[3:])]
        elif parts[1] != "zip":
            parts = ["grid", ".".join(parts[1:])]
    return parts, value


def apply_overrides(raw: dict[str, Any], overrides: Iterable[str],
                    errors: list[StudyError] | None = None, file: str = "<string>"
                    ) -> dict[str, Any]:
    """Return a copy of the parsed TOML with each 'KEY=VALUE' override set.

    A table value where the file has a table (``--set 'scene={width = 20}'``) would replace the
    whole table, its other keys falling back to their defaults: refused (appended to ``errors``)
    and not applied; without ``errors`` it replaces the table (what runs before issue 24 did,
    for ``loads_study(as_archived=True)``). A range table of a grid axis is a value, and
    replaces the axis.
    """
    out = copy.deepcopy(raw)
    for item in overrides:
        parts, value = parse_override(item)
        node = out
        for p in parts[:-1]:
            nxt = node.get(p)
            if not isinstance(nxt, dict):
                nxt = {}
                node[p] = nxt
            node = nxt
        old = node.get(parts[-1])
        if (errors is not None and isinstance(value, dict) and isinstance(old, dict)
                and not (old and set(old) <= RANGE_KEYS)):
            key = ".".join(parts)
            errors.append(StudyError(
                file, key, value, f"one key at a time (--set {key}.KEY=VALUE): a table "
                f"value would replace the whole [{key}] table, its other keys falling back "
                "to their defaults"))
            continue
        if parts[0] == "grid" and len(parts) == 2:
            # a grid axis may be written as a nested table (grid.model.k_g); replace it
            node.pop(parts[1].split(".", 1)[0], None) if "." in parts[1] else None
        node[parts[-1]] = value
    return out


def _check_vanished(file: str, raw: Mapping[str, Any], values: Mapping[str, Any], grid: Grid,
                    schema: Schema, set_paths: set[str], errors: list[StudyError]
                    ) -> list[str]:
    """Values given for keys a grid axis varies, which the axis replaces in every case: a
    ``--set`` of one is refused (what it asked for would not happen), a value in the file is
    reported. Returns the notes, one line each, in the errors' format."""
    varied = {p: a.key + (f".{schema.dim_name(p)}" if a.zipped else "")
              for a in grid.axes for p in a.paths}
    notes = []
    for path in schema.params:
        if path not in varied or not _is_given(raw, path, schema):
            continue
        axis, value = varied[path], values.get(path, MISSING)
        if path in set_paths:
            errors.append(StudyError(file, path, value, f"no value here: {axis} varies it (set "
                                     f"the axis: --set {axis}=[…])"))
        else:
            notes.append(f"{file}: {path} = {format_value(value)} — not used: {axis} varies "
                         "it (every case takes the axis' value)")
    return notes


def _check_tables(file: str, raw: Mapping[str, Any], errors: list[StudyError]) -> None:
    for k, v in raw.items():
        if k not in TABLES:
            hint = difflib.get_close_matches(k, TABLES, n=1)
            more = f" (did you mean [{hint[0]}]?)" if hint else ""
            errors.append(StudyError(file, k, v, "the tables " + ", ".join(
                f"[{t}]" for t in TABLES) + more))
        elif not isinstance(v, dict):
            errors.append(StudyError(file, k, v, f"a table [{k}]"))


# a study name names its default archive runs/<name>.nc, written through the temporary file
# .<name>.nc.<pid>.tmp (archive.dataset.write_archive): 16 bytes besides the name with a pid of
# up to 7 digits (Linux pid_max <= 2^22), and a file name holds 255 bytes
STUDY_NAME_MAX = 255 - len("..nc..tmp") - 7


def check_values(
    file: str, raw: Mapping[str, Any], schema: Schema, errors: list[StudyError]
) -> dict[str, Any]:
    """Type-check [study], [scene], [model], [protocol], [outputs]; fill the defaults.

    Returns:
        dotted path → value for every schema key (defaults where not given).
    """
    given: dict[str, Any] = {}
    for table in ("study", "scene", "model", "protocol", "outputs"):
        content = raw.get(table, {})
        if not isinstance(content, dict):
            continue
        for path, value in flatten_table(content, table, schema):
            p = schema.params.get(path)
            if p is None:
                keys = schema.table_keys(table)
                hint = difflib.get_close_matches(path.split(".", 1)[1], keys, n=1)
                more = f" (did you mean {hint[0]!r}?)" if hint else ""
                allowed = ("no keys for protocol '" + schema.protocol.name + "'") if not keys else (
                    f"the [{table}] keys " + ", ".join(keys) + more)
                errors.append(StudyError(file, path, value, allowed))
                continue
            try:
                given[path] = p.coerce(value)
            except TypeRefused as e:
                errors.append(StudyError(file, path, value, e.allowed))
    values: dict[str, Any] = {}
    for path, p in schema.params.items():
        if path in given:
            values[path] = given[path]
        elif p.default is MISSING:
            if p.table == "study":
                errors.append(StudyError(file, path, MISSING, p.describe_type()))
            values[path] = MISSING
        else:
            values[path] = p.default
    name = values.get("study.name")
    if isinstance(name, str) and not re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9_.-]*", name):
        errors.append(StudyError(file, "study.name", name,
                                 "letters, digits, '_', '-', '.' (it names files)"))
    elif isinstance(name, str) and len(name) > STUDY_NAME_MAX:
        errors.append(StudyError(file, "study.name", name,
                                 f"at most {STUDY_NAME_MAX} characters (it names the archive "
                                 "runs/<name>.nc, whose temporary file .<name>.nc.<pid>.tmp "
                                 "must fit a file name of 255 bytes)"))
    return values


def check_objects(
    file: str, values: Mapping[str, Any], schema: Schema, given: Iterable[str],
    errors: list[StudyError], context: str = "", combined: bool = True,
) -> bool:
    """Build the engine objects for these values; one StudyError per offending key.

    The given values are tried together first. If the engine refuses them, each given key is
    tried alone (defaults elsewhere) so that every key bad on its own is named; the remaining
    keys are then tried together again, and a refusal that only a combination causes (e.g.
    trajectory windows beyond a shortened duration) is reported on the key the engine names.
    With ``combined`` False (other problems already found) only the single-key tries run.

    Returns:
        True when the engine accepts the full set of values.
    """
    given = [p for p in given if schema.params[p].table not in ("study", "outputs")]
    defaults = {p: (v.default if v.default is not MISSING else values[p])
                for p, v in schema.params.items()}
    if combined and not given:
        return _try_all(file, values, schema, errors, context)
    if combined:
        try:
            build_spec(values, schema, check=True)
            return True
        except (KeyRefused, ParameterError):
            pass
    bad = []
    for path in given:
        trial = dict(defaults)
        trial[path] = values[path]
        try:
            build_spec(trial, schema, check=False)
        except KeyRefused as e:
            if e.path == path:  # refused on its own (a refusal naming another key is a
                errors.append(StudyError(file, path, values[path], e.allowed + context))
                bad.append(path)  # combination, reported by the combined try below)
        except ParameterError as e:
            errors.append(StudyError(file, path, values[path], allowed_of(e) + context))
            bad.append(path)
    if not combined or bad:
        return not bad  # combinations are judged once every key is acceptable on its own
    return _try_all(file, values, schema, errors, context)


def _try_all(file: str, values: Mapping[str, Any], schema: Schema, errors: list[StudyError],
             context: str) -> bool:
    try:
        build_spec(values, schema, check=True)
    except KeyRefused as e:
        errors.append(StudyError(file, e.path, values.get(e.path, MISSING), e.allowed + context))
        return False
    except ParameterError as e:
        errors.append(StudyError(file, "study", MISSING, allowed_of(e) + context))
        return False
    return True


DEFAULT_MAX_CASES = 100_000
"""Largest grid expanded without ``max_cases`` (``--max-cases``): 10^5 cases validate in
seconds and about 0.3 GB; the count comes from the axis lengths before anything is built."""
SAMPLED_CASES = 64  # cases whose cost is computed for the estimate of a refused grid


class TooManyCases(StudyErrors):
    """A grid larger than ``max_cases``; ``n_cases`` and ``element_steps`` (an estimate from
    ``SAMPLED_CASES`` cases spread over the grid) say how large."""

    def __init__(self, error: StudyError, n_cases: int, element_steps: float) -> None:
        super().__init__([error])
        self.n_cases = n_cases
        self.element_steps = element_steps


def load_study(
    path: str | Path, overrides: Sequence[str] = (), max_cases: int = DEFAULT_MAX_CASES
) -> Study:
    """Read, check and expand a study file.

    Args:
        path: the TOML study file.
        overrides: 'KEY=VALUE' strings (``--set``), applied before validation.
        max_cases: refuse a grid of more cases than this (``TooManyCases``), counted from the
            axes before any case is built.

    Raises:
        StudyErrors: every problem found, each naming file, key, value and what is allowed.
    """
    file = str(path)
    try:
        text = _read_bounded(Path(path)).decode("utf-8")
    except OSError as e:
        raise StudyErrors([StudyError(file, "(file)", MISSING, f"a readable file ({e})")]) from e
    except UnicodeDecodeError as e:
        raise StudyErrors([StudyError(
            file, "(file)", MISSING,
            f"a UTF-8 text file (byte {e.object[e.start:e.start + 1]!r} at offset {e.start} "
            "is not UTF-8)")]) from e
    return loads_study(text, file=file, overrides=overrides, max_cases=max_cases)


STUDY_FILE_MAX = 1 << 20
"""Largest study file read, in bytes (1 MiB; the repository's largest is about 3 kB): a path
to a device (a symlink to /dev/zero) or a huge file is refused, not read until memory is gone."""
_KINDS = ((stat.S_ISDIR, "a directory"), (stat.S_ISCHR, "a character device"),
          (stat.S_ISBLK, "a block device"), (stat.S_ISFIFO, "a named pipe"),
          (stat.S_ISSOCK, "a socket"))


def _read_bounded(path: Path) -> bytes:
    """The bytes of a regular file of at most ``STUDY_FILE_MAX`` bytes, checked before it is
    opened (a named pipe would block the open) and while it is read (a file that grows).

    Raises:
        StudyErrors: not a regular file, or too large.
        OSError: unreadable.
    """
    allowed = f"a regular file of at most {STUDY_FILE_MAX >> 20} MiB"
    st = os.stat(path)  # follows symlinks: the file a link names is what would be read
    if not stat.S_ISREG(st.st_mode):
        kind = next((k for test, k in _KINDS if test(st.st_mode)), "not a regular file")
        raise StudyErrors([StudyError(str(path), "(file)", MISSING,
                                      f"{allowed} (this one is {kind})")])
    with open(path, "rb") as fh:
        data = fh.read(STUDY_FILE_MAX + 1)
    if len(data) > STUDY_FILE_MAX:
        size = max(st.st_size, len(data))
        raise StudyErrors([StudyError(str(path), "(file)", MISSING,
                                      f"{allowed} (this one: {size} bytes)")])
    return data


def _too_many(file: str, grid: Grid, values: Mapping[str, Any], schema: Schema,
              max_cases: int) -> TooManyCases:
    """The refusal of a grid above ``max_cases``, with its size and estimated cost."""
    from .grid import sample_points

    n = grid.n_cases
    costs = []
    for _index, _point, params in sample_points(grid, values, schema, SAMPLED_CASES):
        try:
            costs.append(sum(build_spec(params, schema, check=False).element_steps()))
        except (ValueError, TypeError):
            continue
    steps = sum(costs) / len(costs) * n if costs else math.nan
    shape = " × ".join(f"{a.dim} ({a.size})" for a in grid.axes)
    cost = (f"about {steps:.3g} element-steps (upper bound, the mean of {len(costs)} cases "
            "spread over the grid times the count)") if costs else "unknown"
    err = StudyError(file, "grid", shape,
                     f"at most {max_cases} cases (this grid has {n}; estimated cost {cost}); "
                     "give --max-cases N to expand a larger grid")
    return TooManyCases(err, n, steps)


def loads_study(text: str, file: str = "<string>", overrides: Sequence[str] = (),
                max_cases: int = DEFAULT_MAX_CASES, as_archived: bool = False) -> Study:
    """``load_study`` on the text of a study file (a leading UTF-8 byte-order mark, as some
    editors write, is dropped).

    Args:
        as_archived: the study text and overrides an archive keeps (``repose export``): a
            value its grid replaces and a ``--set`` of a whole table are taken as the run took
            them (archives written before issue 24 may hold them), not refused.
    """
    text = text.removeprefix("\ufeff")
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise StudyErrors([StudyError(file, "(syntax)", MISSING, f"valid TOML ({e})")]) from e
    errors: list[StudyError] = []
    try:
        raw = apply_overrides(raw, overrides, None if as_archived else errors, file)
    except ValueError as e:
        raise StudyErrors([StudyError(file, "--set", MISSING, f"KEY=VALUE ({e})")]) from e
    _check_tables(file, raw, errors)
    study_t = raw.get("study", {}) if isinstance(raw.get("study"), dict) else {}
    protocol = study_t.get("protocol", MISSING)
    if protocol is MISSING or protocol not in protocols.PROTOCOLS:
        errors.append(StudyError(file, "study.protocol", protocol,
                                 "one of " + ", ".join(f'"{p}"' for p in protocols.NAMES)))
        raise StudyErrors(errors)
    schema = build_schema(protocol)
    values = check_values(file, raw, schema, errors)
    wanted = values.get("outputs.variables") or ()
    unknown = [v for v in wanted if v not in schema.result_names]
    if unknown and isinstance(wanted, tuple):
        errors.append(StudyError(file, "outputs.variables", list(wanted),
                                 "result variables of protocol '" + protocol + "': "
                                 + ", ".join(schema.result_names)))
    given = [p for p in schema.params if _is_given(raw, p, schema)]
    check_objects(file, values, schema, given, errors, combined=not errors)
    grid_raw = raw.get("grid", {})
    grid = parse_grid(file, grid_raw if isinstance(grid_raw, dict) else {}, schema, errors)
    notes: list[str] = []
    if not as_archived:
        set_paths = {".".join(parse_override(o)[0]) for o in overrides}
        notes = _check_vanished(file, raw, values, grid, schema, set_paths, errors)
    if errors:
        raise StudyErrors(errors)
    if grid.n_cases > max_cases:
        raise _too_many(file, grid, values, schema, max_cases)
    points = expand(grid, values, schema)
    cases = check_cases(file, grid, points, schema, errors)
    if errors:
        raise StudyErrors(errors)
    return Study(
        file=file, text=text, overrides=tuple(overrides), name=values["study.name"],
        description=values["study.description"], protocol=schema.protocol, schema=schema,
        base={k: v for k, v in values.items() if not k.startswith("study.")}, grid=grid,
        cases=tuple(cases), raw=raw, notes=tuple(notes),
    )


def _is_given(raw: Mapping[str, Any], path: str, schema: Schema) -> bool:
    table, rest = path.split(".", 1)
    content = raw.get(table)
    if not isinstance(content, dict):
        return False
    return any(p == path for p, _ in flatten_table(content, table, schema)) or rest in content
