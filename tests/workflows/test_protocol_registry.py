"""The protocol registry: one entry per protocol drives schema, worker, archive and cost."""

from __future__ import annotations

import dataclasses
import pickle

import pytest
from study_helpers import BASE

import engine
from workflows import protocols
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
