"""repose animate, plot avalanche, plot history: frames that are the engine's, files with the
frame count asked, colours that are the displacements, histories with every archived row."""

from __future__ import annotations

import math
import shutil
import subprocess

import matplotlib
import numpy as np
import pytest
from PIL import Image
from study_helpers import COLLAPSE, TINY, write_study

import engine
from workflows.archive.dataset import open_archive
from workflows.archive.query import QueryError
from workflows.cli.main import main
from workflows.execution import execute
from workflows.export.frames import locate
from workflows.plots import animation, history, motion
from workflows.plots.figures import PlotError
from workflows.study.loader import load_study

matplotlib.use("Agg")

# one case of the tiny tilt study that fails (ramp, found = 1 at 54°)
TILT = TINY.read_text(encoding="utf-8").replace("aspect = [1, 2]\nseed = 2",
                                                 "aspect = [2]\nseed = [1]")


@pytest.fixture(scope="module")
def tilt_archive(tmp_path_factory):
    root = tmp_path_factory.mktemp("tilt")
    path = write_study(root, TILT, "tilt.toml")
    execute.run_study(load_study(path), root / "tilt.nc", workers=0, stream=None)
    return root / "tilt.nc"


@pytest.fixture(scope="module")
def collapse_archive(tmp_path_factory):
    root = tmp_path_factory.mktemp("collapse")
    path = write_study(root, COLLAPSE, "c.toml")
    execute.run_study(load_study(path), root / "c.nc", workers=0, stream=None)
    return root / "c.nc"


@pytest.fixture(scope="module")
def located(tilt_archive):
    return locate(tilt_archive, {}, None)


def _colors(ax):
    return next(c for c in ax.collections if c.get_label() == "elements")


def test_avalanche_clip_is_the_failing_step_run_on_at_theta_fail(located):
    clip = motion.avalanche_clip(located, frames=6, every=2.0)
    spec = located.case.spec
    result, states = engine.tilt_run(located.packing, spec.contact, spec.run, spec.settings)
    assert result.found == 1
    nm = located.packing.state.n_mobile
    assert clip.pos.shape == (6, nm, 2)
    assert np.array_equal(clip.pos[0], states.before.pos[:nm])  # starts where the step did
    # the same dynamics run in one go from the same pile at theta_fail end where the clip does
    state = states.before.copy()
    state.gravity_angle = math.radians(result.theta_fail)
    engine.Simulation(state, spec.contact, spec.run).run(5 * 200)  # 5 intervals of 2 / 0.01
    np.testing.assert_allclose(clip.pos[-1], state.pos[:nm], rtol=0, atol=1e-9)
    d = clip.displacement()
    assert d[0].max() == 0 and d[-1].max() > 0  # it moves
    assert clip.gravity_angle == pytest.approx(math.radians(result.theta_fail))
    assert clip.stamps[-1] == f"θ = {result.theta_fail:.4g}°, t = 10"
    assert np.array_equal(clip.walls, states.before.pos[nm:])


def test_by_default_the_avalanche_clip_spans_the_time_the_dynamics_take_to_move(located):
    fail = motion.failing_step(located)
    span, moved, end = motion.avalanche_time(located, fail, 0.3, 500.0)
    assert end == "moved" and moved >= 0.3 and 0 < span < 500
    clip = motion.avalanche_clip(located, frames=5, until_moved=0.3, max_time=500.0)
    d = clip.displacement().max(axis=1)
    step = float(clip.stamps[1].split("t = ")[1])
    assert 4 * step >= span - 1e-9 and 3 * step < span  # the last frame is the first past it
    assert d[-1] >= 0.3 and d[0] == 0
    assert "until some element moved 0.3 r_g" in clip.title


def test_gif_has_the_frames_asked_and_the_colour_range_is_the_largest_displacement(
        tilt_archive, tmp_path, located):
    out = tmp_path / "a.gif"
    assert main(["animate", str(tilt_archive), "--frames", "7", "--every", "1.5", "--fps", "5",
                 "-o", str(out)]) == 0
    with Image.open(out) as im:
        assert im.n_frames == 7
    clip = motion.avalanche_clip(located, frames=7, every=1.5)
    fig, elements, bonds, stamp = animation.clip_figure(clip)
    assert elements.get_clim() == (0.0, clip.displacement().max())
    assert np.array_equal(elements.get_array(), clip.displacement()[0])
    n_grain = clip.grain_start.size - 1
    assert len(bonds.get_segments()) == clip.pos.shape[1] - n_grain  # one bond per dimer
    assert stamp.get_text() == clip.stamps[0]
    assert "aspect = 2" in fig.get_suptitle()


def test_mp4_has_the_frames_asked(tilt_archive, tmp_path):
    if shutil.which("ffmpeg") is None or shutil.which("ffprobe") is None:
        pytest.skip("ffmpeg/ffprobe not on PATH: install Debian's ffmpeg (.ci/run does) to "
                    "test mp4 output")
    out = tmp_path / "a.mp4"
    assert main(["animate", str(tilt_archive), "--frames", "9", "--every", "1", "-o",
                 str(out)]) == 0
    probe = subprocess.run(["ffprobe", "-v", "error", "-count_frames", "-select_streams", "v:0",
                            "-show_entries", "stream=nb_read_frames,codec_name", "-of",
                            "csv=p=0", str(out)], capture_output=True, text=True, check=True)
    codec, frames = probe.stdout.strip().split(",")
    assert (codec, int(frames)) == ("h264", 9)


def test_collapse_frames_are_the_archived_windows_and_a_rerun_agrees(collapse_archive):
    located = locate(collapse_archive, {}, None)
    archived = motion.collapse_clip(located, str(collapse_archive))
    # two windows of 2 time units sampled every 0.5, both ends: 5 samples each
    assert archived.stamps == tuple(f"t = {t:g}" for t in (4, 4.5, 5, 5.5, 6, 10, 10.5, 11,
                                                           11.5, 12))
    ds = open_archive(collapse_archive)
    assert np.array_equal(archived.pos[6], ds["windows"].values[0, 1, 1])
    # a re-run with frames every 0.5 from t = 0 passes through the same piles at the same times
    rerun = motion.collapse_clip(located, None, frames=25, every=0.5)
    assert rerun.stamps[8] == "t = 4" and rerun.stamps[21] == "t = 10.5"
    np.testing.assert_allclose(rerun.pos[8], archived.pos[0], rtol=0, atol=1e-9)
    np.testing.assert_allclose(rerun.pos[21], archived.pos[6], rtol=0, atol=1e-9)
    assert np.array_equal(rerun.pos[0], located.packing.state.pos[:rerun.pos.shape[1]])
    # the right wall stands at the box's far side once the collapse started
    assert rerun.walls[:, 0].max() == pytest.approx(located.packing.box.width)
    # --frames picks evenly among the 10 samples: indices 0, 4 (4.5 rounded to even), 9
    assert motion.collapse_clip(located, str(collapse_archive), frames=3).stamps == (
        "t = 4", "t = 6", "t = 12")


def test_bad_requests_name_the_value_and_what_is_allowed(collapse_archive, located, tmp_path):
    with pytest.raises(PlotError, match=r"allowed extensions: \.mp4, \.gif"):
        animation.write_animation(motion.avalanche_clip(located, 2, 1.0), tmp_path / "a.avi")
    with pytest.raises(QueryError, match="--frames 1; allowed"):
        motion.avalanche_clip(located, frames=1)
    c = locate(collapse_archive, {}, None)
    with pytest.raises(QueryError, match=r"--frames 11: .* has 10 frames"):
        motion.collapse_clip(c, str(collapse_archive), frames=11)
    with pytest.raises(QueryError, match="protocol is 'collapse'; allowed: protocols with "
                       "state 'avalanche': tilt"):
        motion.failing_step(c)
    with pytest.raises(QueryError, match=r"plot collapse: the case's protocol is 'tilt'; "
                       r"allowed: protocols with state 'collapse': collapse$"):
        motion.collapse_window(located, 0.0, 1.0)
    # --what by default: the protocol's first clip
    assert (motion.animate_state(c, None), motion.animate_state(located, None)) == (
        "collapse", "avalanche")


def test_avalanche_picture_colours_are_the_failing_steps_displacements(
        located, tilt_archive, tmp_path):
    fail = motion.failing_step(located)
    fig = animation.avalanche_figure(fail, 0.4, located.case.label())
    ax = fig.axes[0]
    nm = fail.after.n_mobile
    disp = np.linalg.norm(fail.after.pos[:nm] - fail.before.pos[:nm], axis=1) / 0.4
    coll = _colors(ax)
    assert np.array_equal(coll.get_array(), disp)
    assert coll.get_clim() == (0.0, disp.max()) and disp.max() > 0
    assert np.array_equal(coll.get_offsets(), fail.after.pos[:nm])  # drawn where it ended
    assert f"Θs = {fail.result.theta_s:.4g}°" in fig.get_suptitle()
    assert "aspect = 2" in fig.get_suptitle()
    assert fig.axes[1].get_ylabel().startswith("displacement |Δr| [r_g]")
    out = tmp_path / "av.png"
    assert main(["plot", "avalanche", str(tilt_archive), "-o", str(out)]) == 0
    assert out.read_bytes()[:4] == b"\x89PNG"


def test_history_draws_every_archived_row_with_theta_s_marked(tilt_archive, tmp_path):
    ds = open_archive(tilt_archive)
    case = history.one_case(ds, {})
    rows = int(np.isfinite(case["history_theta"].values).sum())
    fig = history.history_figure(case)
    top, bottom = fig.axes[0], fig.axes[-1]
    curves = [ln for ln in top.lines if ln.get_label() != "theta_s"]
    assert [ln.get_label() for ln in curves] == ["displaced > d*", "displaced > d*/4",
                                                 "faster than rest_vmax"]
    assert all(len(ln.get_xdata()) == rows for ln in curves) and rows > 10
    np.testing.assert_array_equal(curves[0].get_ydata(),
                                  100 * case["history_fraction"].values[:rows])
    theta_s = float(case["theta_s"].values)
    for ax in fig.axes:
        (mark,) = [ln for ln in ax.lines if ln.get_label() == "theta_s"]
        assert list(mark.get_xdata()) == [theta_s, theta_s]
    assert bottom.get_xlabel() == "θ [°]"
    assert top.get_ylabel() == "fraction of elements [%]"
    # ramp: the kinetic energy is drawn (not all zero), the aqs residual (all NaN) is not
    assert len(fig.axes) == 2 and "E_k per element" in bottom.get_ylabel()
    assert "mass length^2/time^2" in bottom.get_ylabel()
    out = tmp_path / "h.png"
    assert main(["plot", "history", str(tilt_archive), "-o", str(out)]) == 0
    assert out.read_bytes()[:4] == b"\x89PNG"


@pytest.fixture(scope="module")
def two_archive(tmp_path_factory):
    root = tmp_path_factory.mktemp("two")
    path = write_study(root, TINY.read_text(encoding="utf-8").replace(
        "aspect = [1, 2]\nseed = 2", "aspect = [2]\nseed = [0, 1]"), "two.toml")
    execute.run_study(load_study(path), root / "two.nc", workers=0, stream=None)
    return root / "two.nc"


def test_a_history_from_a_partial_archive_says_so(two_archive, tmp_path):
    ds = open_archive(two_archive).load()
    status = ds["status"].astype("<U7")
    status[{"seed": 0}] = "missing"  # as an archive written before seed 0 ran
    partial = ds.assign(status=status)
    fig = history.history_figure(history.one_case(ds, {"seed": "1"}))
    history.save_figure(fig, tmp_path / "h.png", ds)
    assert "partial" not in fig.get_suptitle()
    fig = history.history_figure(history.one_case(partial, {"seed": "1"}))
    history.save_figure(fig, tmp_path / "h.png", partial)
    assert "partial archive: 1 of 2 cases missing" in fig.get_suptitle()


def test_history_of_several_cases_is_refused_with_the_axis_named(two_archive):
    with pytest.raises(QueryError, match=r"selects 2 values of 'seed'.*values: 0, 1"):
        history.one_case(open_archive(two_archive), {})
    assert float(history.one_case(open_archive(two_archive), {"seed": "0"})["seed"]) == 0


def test_history_draws_the_moved_surface_length_against_its_threshold(tilt_archive):
    """The surface detector's panel: the moved surface length of every row [r_g] and the
    length it needed, min(L*, the watched length), as a dotted line (drawn only when some row
    moved surface grains)."""
    case = history.one_case(open_archive(tilt_archive), {})
    case = case.assign(history_surface_length=case["history_surface_length"] + 3.0)  # nonzero
    fig = history.history_figure(case)
    (ax,) = [a for a in fig.axes if "surface length" in a.get_ylabel()]
    rows = int(np.isfinite(case["history_theta"].values).sum())
    (curve,) = [ln for ln in ax.lines if ln.get_label() not in ("theta_s", "L*")]
    np.testing.assert_array_equal(curve.get_ydata(), case["history_surface_length"][:rows])
    (need,) = [ln for ln in ax.lines if ln.get_label() == "L*"]
    expect = min(10.0, float(case["surface_length_total"]))
    assert list(need.get_ydata()) == [expect, expect]


def test_collapse_window_is_the_engine_collapse_from_its_start(collapse_archive, tmp_path):
    located = locate(collapse_archive, {}, None)
    clip = motion.collapse_window(located, 10.0, 2.0, 0.5)
    # the archive's window at t = 10 (2 long, every 0.5) is the same trajectory
    ds = open_archive(collapse_archive)
    archived = np.asarray(ds["windows"].values, dtype=float).reshape(2, -1, clip.pos.shape[1], 2)
    assert clip.n_frames == 5 and clip.stamps[0] == "t = 10"
    assert np.allclose(clip.pos, archived[1, :5], atol=1e-12)
    assert np.array_equal(clip.reference, clip.pos[0])
    fig = animation.trajectories_figure([clip, motion.collapse_window(located, 12.0, 2.0, 0.5)])
    assert len([a for a in fig.axes if a.get_title(loc="left")]) == 2
    out = tmp_path / "fig3.png"
    assert main(["plot", "collapse", str(collapse_archive), "--at", "10", "--at", "12",
                 "--span", "2", "--every", "0.5", "-o", str(out)]) == 0
    assert out.stat().st_size > 0
    with pytest.raises(QueryError, match=r"--span -1\.0; allowed"):
        motion.collapse_window(located, 10.0, -1.0)
