"""Refused parameters: one ParameterError naming class, field, value and allowed values."""

from __future__ import annotations

import dataclasses
import typing

import numpy as np
import pytest

import engine
from engine.params import DYNAMICS, INTEGRATORS, choices
from engine.surface import delaunay_neighbors


def _one_grain() -> engine.State:
    return engine.build_state([engine.linear_nmer(1, 0.8)], np.array([[1.0, 1.0]]), np.zeros(1),
                              np.zeros((0, 2)), np.zeros(0, np.int64), 1.0, 0.4)


@pytest.mark.parametrize(("cls", "kwargs", "name", "allowed"), [
    (engine.ContactParams, {"k_g": 0.0}, "k_g", "[1e-12, 1e+12]"),
    (engine.ContactParams, {"damping_mass": "heavy"}, "damping_mass", ("element", "reduced")),
    (engine.RunParams, {"integrator": "rk4"}, "integrator", ("euler", "verlet")),
    (engine.Box, {"floor": "wavy"}, "floor", ("rough", "smooth")),
    (engine.PrepareSettings, {"feed": "pour"}, "feed", ("stream", "slow")),
    (engine.TiltSettings, {"mode": "jump"}, "mode", ("ramp", "steps", "aqs")),
    (engine.CollapseSettings, {"duration": -1.0}, "duration", "[1e-12, 1e+12]"),
])
def test_refusal_carries_owner_name_value_and_allowed(cls, kwargs, name, allowed):
    with pytest.raises(engine.ParameterError) as info:
        cls(**kwargs)
    e = info.value
    assert isinstance(e, ValueError)  # callers that catch ValueError keep working
    assert (e.owner, e.name, e.value, e.allowed) == (cls.__name__, name, kwargs[name], allowed)
    assert str(e) == f"{cls.__name__}.{name} = {kwargs[name]!r}; allowed: {e.allowed_text}"


def test_choices_come_from_the_literal_types():
    assert choices(engine.RunParams, "integrator") == INTEGRATORS == typing.get_args(
        typing.get_type_hints(engine.RunParams)["integrator"])
    assert choices(engine.RunParams, "dynamics") == DYNAMICS
    assert choices(engine.RunParams, "dt") == ()


def test_lattice_refuses_a_grain_off_the_lattice_spacing():
    """Elements of a grain go on neighbouring lattice sites (2 r_g apart): a dimer at 0.4 has no
    lattice placement, and is refused rather than placed off the sites, by the one scene check
    (``check_scene``) that ``prepare`` and the study's check both call."""
    from engine import Box, ContactParams, PrepareSettings, check_scene, linear_nmer, prepare

    settings = PrepareSettings(method="lattice", n_elements=40)
    with pytest.raises(engine.ParameterError) as err:
        check_scene(Box(width=10.0, height=6.0), linear_nmer(2, 0.4), ContactParams(), settings)
    assert (err.value.owner, err.value.name, err.value.value) == ("Shape", "spacing", 0.4)
    assert "2 r_g = 0.8" in err.value.allowed_text
    with pytest.raises(engine.ParameterError) as again:
        prepare(Box(width=10.0, height=6.0), linear_nmer(2, 0.4), settings=settings)
    assert str(again.value) == str(err.value)
    check_scene(Box(width=10.0, height=6.0), linear_nmer(2, 0.4), ContactParams(),
                PrepareSettings(method="drop", n_elements=40))  # a drop takes any spacing


@pytest.mark.parametrize(("call", "owner", "name"), [
    (lambda: engine.MinimizeSettings(f_inc=1.0), "MinimizeSettings", "f_inc"),
    (lambda: engine.critical_dt(engine.ContactParams(), "rk4"), "RunParams", "integrator"),
    (lambda: engine.linear_nmer(0, 0.8), "Shape", "n"),
    (lambda: engine.linear_nmer(2, -0.8), "Shape", "spacing"),
    (lambda: engine.check_scene(engine.Box(width=2.0, height=5.0), engine.linear_nmer(3, 0.8),
                                engine.ContactParams(), engine.PrepareSettings()),
     "Shape", "n"),
    (lambda: engine.check_preparation(
        engine.Box(floor="smooth"), engine.ContactParams(), engine.RunParams(),
        engine.PrepareSettings(shake_cycles=2)), "PrepareSettings", "shake_cycles"),
    # the data shapes: State, Shape, the surface's triangulation (plain ValueErrors before)
    (lambda: engine.Shape("bad", np.zeros((2, 3))), "Shape", "offsets"),
    (lambda: dataclasses.replace(_one_grain(), vel=np.zeros((5, 2))), "State", "vel"),
    (lambda: engine.State.from_arrays({}), "State", "from_arrays"),
    (lambda: engine.build_state([engine.linear_nmer(1, 0.8)], np.zeros((2, 2)), np.zeros(2),
                                np.zeros((0, 2)), np.zeros(0, np.int64), 1.0, 0.4),
     "build_state", "coms"),
    (lambda: delaunay_neighbors(np.zeros((2, 2)), 0.4), "delaunay_neighbors", "pos"),
    (lambda: delaunay_neighbors(np.random.default_rng(0).random((5, 2)), 0.0),
     "delaunay_neighbors", "r_g"),
])
def test_every_engine_validation_is_a_parameter_error(call, owner, name):
    """Functions and settings outside the parameter dataclasses refuse as those do (they were
    plain ValueErrors; the smooth floor's shaking was refused only after the whole drop)."""
    with pytest.raises(engine.ParameterError) as info:
        call()
    assert (info.value.owner, info.value.name) == (owner, name)
