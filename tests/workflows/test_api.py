"""The Python API (``workflows``): its names and signatures, its errors, and a real run.

The run is the tiny study in this process (``workers=0``, a few seconds), then on a
``distributed.Client`` the caller owns (an in-process LocalCluster), which must be left open.
"""

from __future__ import annotations

import inspect
import io
import subprocess
import sys

import pytest
import xarray as xr
from study_helpers import BASE, REPO, TINY, cli_env

import workflows
from engine.errors import ParameterError
from workflows.api import CasePacking, StudyEstimate, override_items
from workflows.archive.query import QueryError
from workflows.cli import main
from workflows.execution.errors import RunError
from workflows.execution.progress import Progress
from workflows.study.errors import StudyError, StudyErrors


def test_the_public_names_and_their_signatures():
    assert sorted(workflows.__all__) == sorted(
        ["ParameterError", "StudyError", "StudyErrors", "compare", "estimate", "load_study",
         "open_archive", "plot_line", "plot_packing", "plot_phase", "query", "robustness",
         "run"])
    for name in workflows.__all__:
        assert getattr(workflows, name).__doc__, f"workflows.{name} has no docstring"
    # the errors are the command's own classes, not copies
    assert workflows.StudyErrors is StudyErrors and workflows.StudyError is StudyError
    assert workflows.ParameterError is ParameterError
    # figures: ax=None and keyword-only, as freud's and xarray's plotting take it
    for name in ("plot_phase", "plot_line", "plot_packing"):
        ax = inspect.signature(getattr(workflows, name)).parameters["ax"]
        assert ax.default is None and ax.kind is inspect.Parameter.KEYWORD_ONLY, name
    run = inspect.signature(workflows.run).parameters
    assert {"workers", "client", "cluster", "store", "overrides", "progress"} <= set(run)
    assert all(run[k].kind is inspect.Parameter.KEYWORD_ONLY for k in ("client", "cluster"))
    with pytest.raises(AttributeError, match="no attribute 'nothing'"):
        workflows.nothing  # noqa: B018


def test_import_workflows_stays_light():
    """``import workflows`` loads nothing heavy; the first API name loads the engine only."""
    code = ("import sys, workflows\nheavy = ('dask', 'distributed', 'matplotlib', 'xarray', "
            "'numba')\nprint([m for m in heavy if m in sys.modules])\nworkflows.load_study\n"
            "print([m for m in heavy if m in sys.modules and m != 'numba'])\n")
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, env=cli_env(),
                         capture_output=True, text=True, check=True).stdout.split("\n")
    assert out[:2] == ["[]", "[]"]


def test_a_bad_key_in_text_is_a_study_error_naming_key_and_allowed():
    with pytest.raises(StudyErrors) as e:
        workflows.load_study(BASE + "[model]\nk_gg = 20\n")
    (err,) = e.value.errors
    assert isinstance(err, StudyError)
    assert (err.file, err.key, err.value) == ("<string>", "model.k_gg", 20)
    assert err.allowed.startswith("the [model] keys k_g, gamma, gamma_s")
    assert "(did you mean 'k_g'?)" in err.allowed
    assert str(err).startswith("<string>: model.k_gg = 20 — allowed: the [model] keys")


def test_a_bad_override_of_a_file_names_the_file_and_every_problem():
    with pytest.raises(StudyErrors) as e:
        workflows.load_study(TINY, {"model.gama": 1.0, "protocol.mode": "fast"})
    errors = {x.key: x for x in e.value.errors}
    assert set(errors) == {"model.gama", "protocol.mode"}
    assert all(x.file == str(TINY) for x in errors.values())
    assert errors["protocol.mode"].allowed == 'one of "ramp", "steps", "aqs"'
    with pytest.raises(StudyErrors) as e:  # the engine's refusal, named by the study key
        workflows.load_study(TINY, {"model.dt": 1.0})
    (err,) = e.value.errors
    assert (err.file, err.key, err.value) == (str(TINY), "model.dt", 1.0)
    assert err.allowed.startswith("dt < 0.089")
    with pytest.raises(StudyErrors, match=r"\(file\) = \(missing\) — allowed: a readable"):
        workflows.load_study(REPO / "no-such-study.toml")


def test_overrides_as_a_dict_are_the_set_strings():
    items = override_items({"grid.seed": [0, 1, 2], "model.dt": 0.005, "scene.preparation":
                            "drop", "outputs.structure": False, "protocol.max_angle": 45})
    assert items == ("grid.seed=[0, 1, 2]", "model.dt=0.005", 'scene.preparation="drop"',
                     "outputs.structure=false", "protocol.max_angle=45")
    assert override_items(['grid.seed=[0,1]']) == ("grid.seed=[0,1]",)
    with pytest.raises(TypeError, match=r"override model\.dt = None: allowed: a TOML value"):
        override_items({"model.dt": None})
    from_dict = workflows.load_study(TINY, {"grid.seed": [0, 1, 2], "model.dt": 0.005})
    from_cli = workflows.load_study(str(TINY), ["grid.seed=[0,1,2]", "model.dt=0.005"])
    assert from_dict.n_cases == 6
    assert [c.case_id for c in from_dict.cases] == [c.case_id for c in from_cli.cases]
    # a loaded study takes further overrides on top of its own
    again = workflows.load_study(from_dict, {"grid.aspect": [1]})
    assert again.n_cases == 3 and again.overrides[-1] == "grid.aspect=[1]"
    assert workflows.load_study(from_dict) is from_dict


def test_estimate_is_what_validate_prints(tmp_path, capsys):
    est = workflows.estimate(TINY, tmp_path / "tiny.nc", workers=2)
    assert isinstance(est, StudyEstimate)
    assert (est.n_distinct, est.expected.n_cases, est.done, est.workers) == (4, 4, 0, 2)
    assert est.store == (tmp_path / "store").resolve() and not est.rate_measured
    assert est.bound_seconds >= est.longest_steps / est.rate > 0
    assert main(["validate", str(TINY), "-o", str(tmp_path / "tiny.nc"), "--workers", "2"]) == 0
    assert capsys.readouterr().out == str(est) + "\n"
    assert str(est).splitlines()[2] == "4 cases"


def test_progress_for_a_notebook_draws_a_bar_on_any_stream():
    """A kernel's stderr is no terminal: the bar is drawn anyway (tqdm.auto), not log lines."""
    from workflows.execution.records import Record

    stream = io.StringIO()
    p = Progress(2, stream, notebook=True)
    assert p.bar is not None
    p.update(Record("a", "case", "ok"))
    p.update(Record("b", "case", "ok"))  # the last: the bar is closed, drawn at 2/2
    assert "2/2 cases" in stream.getvalue() and "\r" in stream.getvalue()
    plain = io.StringIO()
    assert Progress(2, plain).bar is None  # a log, as before


@pytest.fixture(scope="module")
def archive(tmp_path_factory):
    """The tiny study with a tilt-rate axis, run through the API in this process (cases share
    their packings); the Dataset it returns."""
    root = tmp_path_factory.mktemp("api")
    ds = workflows.run(TINY, root / "tiny.nc", workers=0, progress=False, overrides=RATES)
    return root, ds


RATES = {"grid.rate": [0.2, 0.3]}


def test_run_returns_the_archive_as_a_dataset(archive):
    root, ds = archive
    assert isinstance(ds, xr.Dataset)
    assert dict(ds.status.sizes) == {"aspect": 2, "seed": 2, "rate": 2}
    assert (ds.status == "ok").all() and ds.attrs["study_overrides"] == "grid.rate=[0.2, 0.3]"
    assert workflows.compare(ds, root / "tiny.nc") == []
    assert workflows.compare(ds, workflows.open_archive(root / "tiny.nc")) == []
    df = workflows.query(ds, where={"aspect": 2}, mean_over=["seed"], variables=["p_d"])
    assert list(df.columns) == ["rate", "aspect", "p_d_mean", "p_d_std", "p_d_count"]
    assert df.p_d_count.tolist() == [2, 2]
    with pytest.raises(QueryError, match="--where k_g: not an axis of this archive"):
        workflows.query(ds, where={"k_g": 20})
    report = workflows.robustness(ds, "p_d")
    assert [e.axis for e in report.effects] == ["aspect", "rate"]
    assert report.effects[1].verdict == "not sensitive"  # the packing is the same
    assert str(report).startswith("p_d [1]:") and "rule: sensitive if" in str(report)
    # a second run reuses every case and returns the same results
    again = workflows.run(TINY, root / "tiny.nc", workers=0, progress=False, overrides=RATES)
    assert workflows.compare(again, ds) == []


def test_figures_draw_into_the_given_axes(archive):
    from matplotlib.figure import Figure

    root, ds = archive
    fig = Figure()
    left, right, third = fig.subplots(1, 3)
    assert workflows.plot_line(ds, x="aspect", var="p_d", hue="rate", ax=left) is left
    assert workflows.plot_phase(ds, x="aspect", y="rate", ax=right) is right
    assert workflows.plot_packing(ds, {"aspect": 2, "seed": 1, "rate": 0.2}, ax=third) is third
    labels = {c.get_label() for c in third.collections}
    assert {"elements", "walls", "grain bonds"} <= labels
    assert third.get_title() == "aspect ratio = 2, seed = 1, rate = 0.2"
    line = workflows.plot_line(root / "tiny.nc", "aspect", where={"rate": 0.3})
    assert line.figure is not fig
    case = workflows.api.case_packing(ds, {"aspect": 2, "seed": 1, "rate": 0.3})
    assert isinstance(case, CasePacking) and case.radius == 0.4
    assert case.structure.p_d == pytest.approx(float(ds.p_d.sel(aspect=2, seed=1, rate=0.3)))
    with pytest.raises(QueryError, match="selects 2 packings; allowed: exactly one"):
        workflows.plot_packing(ds, {"aspect": 2})
    bare = xr.Dataset(ds.data_vars, ds.coords, ds.attrs)  # no file behind it
    with pytest.raises(QueryError, match="store: needed for a Dataset"):
        workflows.plot_packing(bare, {"aspect": 2, "seed": 1, "rate": 0.2})
    assert workflows.plot_packing(bare, {"aspect": 2, "seed": 1, "rate": 0.2},
                                  store=root / "store")


def test_run_refuses_before_any_work(tmp_path):
    with pytest.raises(RunError, match="--cluster torque: allowed: local, slurm, pbs"):
        workflows.run(TINY, tmp_path / "a.nc", cluster="torque")
    with pytest.raises(RunError, match="a client brings its own workers"):
        workflows.run(TINY, tmp_path / "a.nc", client=object(), workers=1)
    with pytest.raises(StudyErrors):
        workflows.run(TINY, tmp_path / "a.nc", overrides={"model.k_gg": 1})
    assert not list(tmp_path.iterdir())


@pytest.mark.cluster
def test_run_on_a_given_client_leaves_it_open(tmp_path):
    from distributed import Client, LocalCluster

    with LocalCluster(n_workers=1, threads_per_worker=1, processes=False,
                      dashboard_address=None) as cluster, Client(cluster) as client:
        ds = workflows.run(TINY, tmp_path / "tiny.nc", client=client, progress=False,
                           overrides={"grid.seed": [0]})
        assert (ds.status == "ok").all() and dict(ds.status.sizes) == {"aspect": 2, "seed": 1}
        assert client.status == "running"
        assert client.submit(sum, [1, 2]).result() == 3
        # the cases ran on this client's worker: its scheduler saw their tasks
        keys = {str(k) for k in client.run_on_scheduler(
            lambda dask_scheduler: list(dask_scheduler.task_prefixes))}
        assert "case" in keys and "stage" in keys  # key_split of case-<id>-<run>
