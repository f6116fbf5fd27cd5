"""The protocol registry: one entry per protocol drives schema, worker, archive and cost."""

from __future__ import annotations

import argparse
import ast
import dataclasses
import pickle
from pathlib import Path

import pytest
from study_helpers import BASE, REPO

import engine
from workflows import protocols
from workflows.archive.query import QueryError
from workflows.cli.main import build_parser
from workflows.export import frames
from workflows.export.frames import Located, require_state
from workflows.plots import motion
from workflows.study.loader import loads_study
from workflows.study.schema import build_schema


@pytest.mark.parametrize("name", protocols.NAMES)
def test_each_protocol_gives_its_schema_and_result_names(name):
    p = protocols.get(name)
    schema = build_schema(name)
    assert schema.protocol is p
    keys = {k.split(".", 1)[1] for k in schema.params if k.startswith("protocol.")}
    if p.settings is None:
        assert not keys
    else:  # every settings field is a key (nested dataclasses as sub-tables)
        top = {k.split(".", 1)[0] for k in keys}
        assert top == {f.name for f in dataclasses.fields(p.settings)}
    own = [f.name for f in dataclasses.fields(p.result)] if p.result else []
    assert list(p.result_names()[:len(own)]) == own
    assert {"prep_n_grains", "p_d", "psi6", "run_time", "element_steps"} <= set(
        p.result_names())


def test_unknown_protocol_names_the_allowed_ones():
    with pytest.raises(KeyError, match="protocol = 'pour'; allowed: tilt, collapse, prepare"):
        protocols.get("pour")


def test_every_engine_parameter_declares_units_and_long_name():
    """The study schema and the archive read these; a new field without them is a bug."""
    classes = [engine.Box, engine.ContactParams, engine.RunParams, engine.PrepareSettings,
               *(p.settings for p in protocols.PROTOCOLS.values() if p.settings),
               engine.DetectorSettings, engine.MinimizeSettings]

    def nested(f: dataclasses.Field) -> bool:  # a sub-table: its own fields are checked
        return f.default_factory is not dataclasses.MISSING and dataclasses.is_dataclass(
            f.default_factory)

    missing = [f"{c.__name__}.{f.name}" for c in classes for f in dataclasses.fields(c)
               if not nested(f) and not ({"units", "long_name"} <= set(f.metadata))]
    assert missing == []


def test_a_case_spec_is_what_a_worker_receives():
    """Frozen engine objects, unchanged by pickling (what dask does), with the protocol."""
    c = loads_study(BASE).cases[0]
    back = pickle.loads(pickle.dumps(c.spec))
    assert back == c.spec and back.payload() == c.spec.payload()
    assert back.protocol.run is engine.tilt_failure
    with pytest.raises(dataclasses.FrozenInstanceError):
        c.spec.seed = 3  # type: ignore[misc]


def _what_choices(command: str) -> list[str]:
    """The --what choices of ``repose COMMAND``."""
    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    what = next(a for a in sub.choices[command]._actions if a.dest == "what")
    return list(what.choices)


def _located(name: str) -> Located:
    """A case of protocol ``name`` as export and animate see it (no packing needed to ask
    which states it has)."""
    text = BASE.replace('protocol = "tilt"', f'protocol = "{name}"')
    if name != "tilt":  # the [protocol] table of BASE is the tilt's
        text = text.split("[protocol]")[0]
    case = loads_study(text).cases[0]
    assert case.spec.protocol is protocols.get(name)
    return Located(case, case.case_id, None, None)  # type: ignore[arg-type]


@pytest.mark.parametrize("name", protocols.NAMES)
def test_each_protocols_headline_and_states_are_its_own_and_accepted(name):
    """What the registry declares of a protocol is what the archive, export and animate take:
    its headline variables are among its results, its export and animate states are --what
    choices of those commands, and a case of it has exactly those."""
    p = protocols.get(name)
    assert p.headline and set(p.headline) <= set(p.result_names())
    assert set(p.export) <= set(frames.WHAT) and set(p.animate) <= set(motion.WHAT)
    # the parser writes the choices out (no engine import for --help): they must agree
    assert sorted(_what_choices("export")) == sorted(frames.WHAT)
    assert sorted(_what_choices("animate")) == sorted(motion.WHAT)
    located = _located(name)
    for kind, states in (("export", protocols.EXPORT_STATES), ("animate", motion.WHAT)):
        for state in states:
            if state in p.states(kind):
                require_state(located, kind, state, "--what")
            else:
                having = ", ".join(protocols.with_state(kind, state))
                with pytest.raises(QueryError, match=(
                        f"^--what: the case's protocol is '{name}'; allowed: protocols with "
                        f"state '{state}': {having}$")):
                    require_state(located, kind, state, "--what")
    if p.animate:
        assert motion.animate_state(located, None) == p.animate[0]
    else:
        with pytest.raises(QueryError, match=f"protocol '{name}' has nothing to animate; "
                           "allowed: a case of a protocol with a clip"):
            motion.animate_state(located, None)


def test_an_archive_names_its_headline_and_older_ones_get_the_registrys():
    import xarray as xr

    from workflows.archive.query import headline
    from workflows.study.names import HEADLINE_ATTR

    dims = ("seed",)
    ds = xr.Dataset({v: (dims, [1.0, 2.0]) for v in ("theta_s", "p_d", "slope_deg", "psi6")})
    assert headline(ds.assign_attrs({HEADLINE_ATTR: "psi6 theta_s vx_std"})) == [
        "psi6", "theta_s"]  # as the archive lists them, those it holds
    assert headline(ds.assign_attrs(study_protocol="collapse")) == ["slope_deg", "p_d", "psi6"]
    assert headline(ds) == ["theta_s", "p_d", "psi6", "slope_deg"]  # every protocol's


# -- no protocol name tested outside the registry -----------------------------------------

# the engine classes that stand for a protocol (an isinstance test of them is a name test)
PROTOCOL_CLASSES = {c.__name__ for p in protocols.PROTOCOLS.values()
                    for c in (p.settings, p.result) if c is not None}
# where a protocol's name is read: X.protocol.name, an archive's study_protocol attribute, a
# record's study.protocol parameter
NAME_KEYS = {"study_protocol", "study.protocol"}


def _is_name_source(node: ast.AST) -> bool:
    if isinstance(node, ast.Attribute) and node.attr == "name":
        v = node.value
        return (isinstance(v, ast.Attribute) and v.attr in ("protocol", "proto")) or (
            isinstance(v, ast.Name) and v.id in ("protocol", "proto"))
    if isinstance(node, ast.Subscript):
        return isinstance(node.slice, ast.Constant) and node.slice.value in NAME_KEYS
    if isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute):
        return (node.func.attr == "get" and bool(node.args)
                and isinstance(node.args[0], ast.Constant) and node.args[0].value in NAME_KEYS)
    return False


def _names_in(node: ast.AST) -> list[str]:
    """The protocol names a literal (a string, or a tuple/list/set/dict keys of them) holds."""
    if isinstance(node, ast.Constant):
        return [node.value] if node.value in protocols.NAMES else []
    if isinstance(node, ast.Tuple | ast.List | ast.Set):
        return [n for e in node.elts for n in _names_in(e)]
    if isinstance(node, ast.Dict):
        return [n for k in node.keys if k is not None for n in _names_in(k)]
    return []


def protocol_name_tests(source: str) -> list[tuple[int, str]]:
    """(line, what) of each test of a protocol's name in a module: a protocol name literal
    compared with (==, !=, in, match) or looked up by a protocol's name (``X.protocol.name``,
    a variable assigned from one, ``attrs["study_protocol"]``), and ``isinstance`` against a
    protocol's engine settings or result class."""
    tree = ast.parse(source)
    aliases = {t.id for node in ast.walk(tree) if isinstance(node, ast.Assign)
               and _is_name_source(node.value) for t in node.targets if isinstance(t, ast.Name)}

    def is_name(node: ast.AST) -> bool:
        return _is_name_source(node) or (isinstance(node, ast.Name) and node.id in aliases)

    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Compare):
            sides = [node.left, *node.comparators]
            if any(map(is_name, sides)) and any(_names_in(x) for x in sides):
                found.append((node.lineno, "compared: " + ast.unparse(node)))
        elif isinstance(node, ast.Match) and is_name(node.subject):
            if any(_names_in(c.pattern.value) for c in node.cases
                   if isinstance(c.pattern, ast.MatchValue)):
                found.append((node.lineno, "match: " + ast.unparse(node.subject)))
        elif isinstance(node, ast.Subscript) and is_name(node.slice) and _names_in(node.value):
            found.append((node.lineno, "looked up: " + ast.unparse(node)))
        elif (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute)
              and node.func.attr == "get" and node.args and is_name(node.args[0])
              and _names_in(node.func.value)):
            found.append((node.lineno, "looked up: " + ast.unparse(node)))
        elif (isinstance(node, ast.Call) and isinstance(node.func, ast.Name)
              and node.func.id == "isinstance" and len(node.args) == 2):
            kinds = node.args[1].elts if isinstance(node.args[1], ast.Tuple) else [node.args[1]]
            if any((k.attr if isinstance(k, ast.Attribute) else getattr(k, "id", None))
                   in PROTOCOL_CLASSES for k in kinds):
                found.append((node.lineno, "isinstance: " + ast.unparse(node)))
    return found


def name_tests_under(root: Path) -> list[str]:
    """Every protocol-name test in the modules of ``root`` (a workflows/ folder) but the
    registry's own."""
    return [f"{path.relative_to(root)}:{line}: {what}"
            for path in sorted(root.rglob("*.py")) if path.name != "protocols.py"
            or path.parent != root for line, what in protocol_name_tests(path.read_text())]


def test_no_module_tests_a_protocol_name_outside_the_registry():
    """What differs between protocols is the registry's (``Protocol``: its check, headline,
    states): a module that tests ``spec.protocol.name == "tilt"`` instead misses the next
    protocol silently. Study files and tests may name protocols; workflows/ may not."""
    assert name_tests_under(REPO / "workflows") == []


def test_a_planted_protocol_name_test_is_caught(tmp_path: Path):
    (tmp_path / "protocols.py").write_text('ok = spec.protocol.name == "tilt"\n')
    planted = {
        "a.py": 'if spec.protocol.name != "collapse":\n    pass\n',
        "b.py": 'name = located.case.spec.protocol.name\nx = name in ("tilt", "prepare")\n',
        "c.py": 'x = isinstance(o.settings, engine.TiltSettings)\n',
        "d.py": 'x = {"tilt": 1}.get(ds.attrs.get("study_protocol"))\n',
        "e.py": 'match spec.protocol.name:\n    case "collapse":\n        pass\n',
        # a state or a plot called like a protocol is no name test
        "f.py": 'x = what == "collapse"\ny = args.plot in ("collapse", "creep")\n',
    }
    for f, text in planted.items():
        (tmp_path / f).write_text(text)
    found = name_tests_under(tmp_path)
    assert [x.split(":")[0] for x in found] == ["a.py", "b.py", "c.py", "d.py", "e.py"]
