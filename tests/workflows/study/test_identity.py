"""Case and stage identities: stable, canonical, complete."""

from __future__ import annotations

import copy
import hashlib
import shutil
import subprocess
import sys

import pytest
from study_helpers import BASE, REPO, cli_env

from workflows.study import identity
from workflows.study.errors import StudyErrors
from workflows.study.loader import load_study, loads_study


def ids(text: str, overrides=()) -> list[str]:
    return [c.case_id for c in loads_study(text, overrides=overrides).cases]


def test_canonical_json_is_order_and_type_stable():
    import numpy as np

    a = identity.canonical_json({"b": 1, "a": [0.1, np.float64(2.5), (1, 2)], "c": None})
    b = identity.canonical_json({"c": None, "a": [0.1, 2.5, [1, 2]], "b": np.int64(1)})
    assert a == b == '{"a":[0.1,2.5,[1,2]],"b":1,"c":null}'
    with pytest.raises(ValueError, match="non-finite"):
        identity.canonical_json({"x": float("nan")})


def test_int_and_float_spellings_are_the_same_case():
    assert ids(BASE + "[model]\nk_g = 20\n") == ids(BASE + "[model]\nk_g = 20.0\n")


def test_explicit_default_is_the_same_case():
    # every default is resolved into the identity, so spelling it out changes nothing
    assert ids(BASE) == ids(BASE + "[model]\ngamma = 2.4\ndt = 0.01\n")
    assert ids(BASE) == ids(BASE, ("scene.spacing=0.8",))  # spacing default = 2 r_g


def test_any_parameter_changes_the_id():
    base = ids(BASE)[0]
    for o in ("model.k_g=21.0", "scene.seed=1", "protocol.rate=0.3",
              "protocol.detector.window=60.0", "model.integrator=verlet", "scene.floor=smooth",
              "outputs.structure=true"):
        assert ids(BASE, (o,))[0] != base, o


def test_name_description_and_archive_only_outputs_do_not_change_the_id():
    base = ids(BASE)[0]
    assert ids(BASE.replace('name = "t"', 'name = "other"\ndescription = "x"'))[0] == base
    assert ids(BASE, ('outputs.variables=["theta_s"]',))[0] == base


def test_stage_id_depends_on_preparation_only():
    s = loads_study(BASE + "[grid]\nrate = [0.1, 0.2]\nk_g = [20.0, 30.0]\n")
    by_k = {}
    for c in s.cases:
        by_k.setdefault(c.point["k_g"], set()).add(c.stage_id)
    assert all(len(v) == 1 for v in by_k.values())
    assert by_k[20.0] != by_k[30.0]
    assert len({c.case_id for c in s.cases}) == 4


def test_code_version_enters_the_id(monkeypatch):
    before = ids(BASE)[0]
    identity.code_version.cache_clear()
    monkeypatch.setattr(identity, "code_version", lambda: "repose 0+other")
    assert ids(BASE)[0] != before


def test_code_version_names_package_and_source_digest():
    v = identity.code_version()
    assert v.startswith("repose ") and "+" in v and len(v.split("+")[-1]) == 12


def test_ids_are_stable_across_processes():
    code = ("from workflows.study.loader import load_study, loads_study\n"
            f"print(loads_study({BASE!r}).cases[0].case_id)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         cwd=REPO, env=cli_env(), check=True).stdout.strip()
    assert out == ids(BASE)[0]


# payload digests computed by the code before the CaseSpec redesign (main at 441300c): the
# payload a case id hashes is the same, so ids change only where the code version does — and
# where a parameter was added since (ADDED_SINCE: its key is left out before the digest)
PAYLOADS_BEFORE = [
    ("quick.toml", 0, "3dd5fb43c3b4ba7d", "e5a8d7f65d8b4245"),
    ("quick.toml", 7, "39d299a84d32ba32", "af6fe92dc0c9a126"),
    ("quick.toml", 23, "4cd45c0780131cff", "f2e7b05b6cd53b1d"),
    ("collapse_3000.toml", 0, "bee3988ee46095a7", "75e5adca6ffd0461"),  # tests/workflows/data
    ("collapse_3000.toml", 17, "6292a832f0cc453a", "1e0b73ecaeb61308"),
    ("packing.toml", 3, "db7a31dafbd31e79", "19040ac3f42da3a4"),
]
ADDED_SINCE = (  # parameters added after 441300c, as payload paths
    "prepare.lattice_relax", "settings.rest.lattice_relax", "settings.coarse_step",
    "settings.bisection_tolerance", "settings.minimize", "model_run",
    "prepare.prep_integrator", "prepare.prep_dt_fraction", "settings.rest.prep_integrator",
    "settings.rest.prep_dt_fraction", "settings.detector.kind",
    "settings.detector.surface_displacement", "settings.detector.surface_length",
    "settings.detector.wall_margin", "settings.detector.record_all",
    "contact.mu", "contact.k_t_ratio", "contact.gamma_t", "contact.rolling",
    # issue 21: sleeping grains (off by default) and the collapse's switch
    *(f"{where}.{key}" for where in ("run", "model_run") for key in (
        "sleep", "sleep_speed", "sleep_force", "sleep_hold", "wake_speed", "wake_force")),
    "prepare.prep_sleep", "settings.rest.prep_sleep", "settings.sleep",
    # the collapse's end of motion and flow measures (issue 20)
    "settings.stop_at_creep", "settings.creep_after", "settings.creep_slope",
    "settings.creep_height", "settings.creep_shift", "settings.log_start",
    "settings.log_per_doubling", "settings.pulse_prominence", "settings.moving_speed",
    "settings.flow_every", "settings.turn_threshold", "settings.quasi_static",
)


def _without_added(payload: dict) -> dict:
    out = copy.deepcopy(payload)
    for path in ADDED_SINCE:
        *parents, last = path.split(".")
        node = out
        for key in parents:
            node = node.get(key) if isinstance(node, dict) else None
        if isinstance(node, dict):
            node.pop(last, None)
    return out


@pytest.mark.parametrize(("study", "index", "case", "stage"), PAYLOADS_BEFORE)
def test_case_spec_payload_is_the_payload_of_before(study, index, case, stage):
    # the old drop scheme ('model': the drop integrates as the protocols do, as before), and
    # the tilt the quick study had then (it tilts by 'aqs' since)
    before = ("scene.prep_integrator=model",) + (
        ("protocol.mode=steps",) if study == "quick.toml" else ())
    # (and the detector then: 'fraction', the only one; its added keys are left out above)
    folder = REPO / "tests" / "workflows" / "data" if study == "collapse_3000.toml" else (
        REPO / "studies")
    c = load_study(folder / study, before).cases[index]

    def short(payload):
        return hashlib.sha256(identity.canonical_json(_without_added(payload)).encode()
                              ).hexdigest()[:16]

    assert (short(c.spec.payload()), short(c.spec.stage_payload())) == (case, stage)


# ---------------------------------------------------------------- the code-version rule
@pytest.fixture
def source_copy(tmp_path):
    """A copy of the repository's result modules (the tree ``code_digest`` reads)."""
    for f in identity.result_files(REPO):
        dest = tmp_path / f.relative_to(REPO)
        dest.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(f, dest)
    assert identity.code_digest(tmp_path) == identity.code_digest(REPO)
    return tmp_path


def _edit(path, old, new):
    text = path.read_text(encoding="utf-8")
    assert text.count(old) >= 1, old
    path.write_text(text.replace(old, new, 1), encoding="utf-8")


def test_comment_docstring_and_layout_edits_keep_the_code_version(source_copy):
    params = source_copy / "engine" / "params.py"
    _edit(params, '"""Model and run parameters', '"""Model and run parameters, reworded')
    _edit(params, "    def __post_init__(self) -> None:\n",
          "    def __post_init__(self) -> None:\n        # a new comment\n\n")
    _edit(params, '    """The force law of SPEC §1.', '    """The force law of SPEC §1 (edited).')
    _edit(source_copy / "workflows" / "protocols.py", "import math\n", "import math  # why\n")
    assert identity.code_digest(source_copy) == identity.code_digest(REPO)


def test_force_law_edit_changes_the_code_version(source_copy):
    # the elastic force's default stiffness, then (separately) the kernel's force law itself
    params = source_copy / "engine" / "params.py"
    _edit(params, 'k_g: float = param(20.0,', 'k_g: float = param(20.5,')
    assert identity.code_digest(source_copy) != identity.code_digest(REPO)
    shutil.copyfile(REPO / "engine" / "params.py", params)
    assert identity.code_digest(source_copy) == identity.code_digest(REPO)
    kernels = source_copy / "engine" / "kernels.py"
    _edit(kernels, "-p.k_g * p.mass,", "-2.0 * p.k_g * p.mass,")
    assert identity.code_digest(source_copy) != identity.code_digest(REPO)


def test_protocol_logic_edit_changes_the_code_version(source_copy):
    _edit(source_copy / "engine" / "tilting.py", "theta_max = math.radians(settings.max_angle)",
          "theta_max = math.radians(settings.max_angle + settings.step)")
    assert identity.code_digest(source_copy) != identity.code_digest(REPO)
    shutil.copyfile(REPO / "engine" / "tilting.py", source_copy / "engine" / "tilting.py")
    _edit(source_copy / "workflows" / "execution" / "tasks.py", "_limit_threads()\n",
          "_limit_threads()\n    _limit_threads()\n")
    assert identity.code_digest(source_copy) != identity.code_digest(REPO)


def test_modules_outside_the_rule_do_not_count(source_copy):
    (source_copy / "workflows" / "cli").mkdir(parents=True, exist_ok=True)
    (source_copy / "workflows" / "cli" / "main.py").write_text("x = 1\n", encoding="utf-8")
    assert identity.code_digest(source_copy) == identity.code_digest(REPO)
    assert all(not f.is_relative_to(REPO / "workflows" / "cli")
               for f in identity.result_files(REPO))


DROP = BASE.replace('preparation = "lattice"', 'preparation = "drop"')


def stage_ids(text: str, overrides=()) -> list[str]:
    return [c.stage_id for c in loads_study(text, overrides=overrides).cases]


def test_prep_scheme_changes_the_stage_id_and_frees_it_from_the_model_step():
    model = ("scene.prep_integrator=model",)
    base = stage_ids(DROP, model)[0]
    euler = ("scene.prep_integrator=euler",)
    assert stage_ids(DROP, euler)[0] != base
    assert stage_ids(DROP, (*euler, "scene.prep_dt_fraction=0.3"))[0] != stage_ids(DROP, euler)[0]
    assert stage_ids(DROP, ("scene.prep_integrator=verlet",))[0] != stage_ids(DROP, euler)[0]
    # 'model': the drop integrates with the model's step, so the step is part of the packing
    assert stage_ids(DROP, (*model, "model.dt=0.005"))[0] != base
    # an own scheme: the model's step and integrator only change the case, not the packing
    for o in ("model.dt=0.005", "model.integrator=verlet"):
        assert stage_ids(DROP, (*euler, o))[0] == stage_ids(DROP, euler)[0], o
        assert ids(DROP, (*euler, o))[0] != ids(DROP, euler)[0], o


def test_prep_scheme_bad_values_name_the_study_key():
    for o, key in (("scene.prep_integrator=rk4", "scene.prep_integrator"),
                   ("scene.prep_dt_fraction=1.5", "scene.prep_dt_fraction")):
        with pytest.raises(StudyErrors, match=key):
            loads_study(DROP, overrides=(o,))
