"""repose bench stability: every case ends refused, stable or Unstable; nothing non-finite is
archived; the measured limit sits at or above the computed one (tiny workloads)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from engine import ContactParams, critical_dt
from workflows import bench_stability as bs
from workflows.cli import build_parser


@pytest.fixture(scope="module")
def quick() -> dict:
    """One --quick run with a 2000-step long run (about 10 s on one core)."""
    return bs.bench_stability(quick=True, long_steps=2000, log=lambda _msg: None)


def test_json_keys_and_no_nonfinite_archived(quick):
    assert quick["nonfinite_values_archived"] == 0
    assert quick["archive"]["cases"] == quick["sweep"]["cases"] > 0
    for integ in ("euler", "verlet"):
        lim = quick["limits"][integ]
        assert lim["measured_limit"] > 0 and lim["computed_limit"] > 0
    assert "linear_limit" in quick["limits"]["verlet"]
    from engine.stability import VERLET_SAFETY

    assert quick["limits"]["verlet"]["computed_limit"] == pytest.approx(
        VERLET_SAFETY * quick["limits"]["verlet"]["linear_limit"])


def test_every_case_has_a_stated_outcome(quick):
    """No silent non-finite values, no other exception; refused exactly at and beyond 1x."""
    final = quick["sweep"]["final_outcomes"]
    assert final["silent_nonfinite"] == 0 and final["error"] == 0
    assert sum(final.values()) == quick["sweep"]["cases"]
    for integ, by_m in quick["sweep"]["by_integrator_multiple"].items():
        for m, counts in by_m.items():
            refused = sum(v for k, v in counts.items() if k.startswith("refused/"))
            assert (refused == sum(counts.values())) == (float(m) >= 1.0), (integ, m, counts)
    # below the computed limit nothing blows up in the quick set of contacts
    assert quick["sweep"]["unstable_below_limit"] == []


def test_measured_limit_not_below_computed(quick):
    """The computed limit is safe: the loaded scenes run stably up to (at least) it; coming to
    rest is the stricter property (its limit is never above the blow-up one)."""
    for integ in ("euler", "verlet"):
        lim = quick["limits"][integ]
        assert lim["measured_multiple"] >= 1.0
        for scene in lim["per_scene"].values():
            assert scene["rest_multiple"] <= scene["first_unstable_multiple"]


def test_long_run_bounded(quick):
    for key, lr in quick["long_run"].items():
        assert lr["outcome"] == "stable", key
        assert lr["steps"] == 2000
        assert lr["max_displacement"] < 0.1 * bs.scene_state("mono_lattice")[0].pos[0, 0] + 0.04
        assert lr["max_ke_per_element"] < 1e-6
        assert lr["energy_change"] <= 1e-9  # damped, fixed walls: energy does not grow


def test_run_one_outcomes():
    state, _ = bs.scene_state("pressed_patch")
    c = ContactParams()
    lim = critical_dt(c, "euler")
    assert bs.run_one(state, c, "euler", 1.5 * lim, 100, check_step=True)["outcome"] == "refused"
    r = bs.run_one(state, c, "euler", 3.0 * lim, 5000, check_step=False)
    assert r["outcome"].startswith("unstable_") and r["reason"] and "dt = " in r["diagnosis"]
    ok = bs.run_one(state, c, "euler", 0.5 * lim, 500, check_step=True)
    assert ok["outcome"] == "stable" and ok["steps_run"] == 500
    assert math.isfinite(ok["ke_max"]) and ok["unstable_step"] == -1


def test_nonfinite_counter_counts(tmp_path):
    """The archive check would see a NaN or inf if one were written."""
    import xarray as xr

    ds = xr.Dataset({"a": ("case", np.array([1.0, np.nan, np.inf])),
                     "b": ("case", np.array([1, 2, 3]))})
    n, names, _ = bs.archive_roundtrip(ds, tmp_path / "x.nc")
    assert n == 2 and names == ["a", "b"]


def test_cli_wiring():
    args = build_parser().parse_args(["bench", "stability", "--quick", "--json"])
    assert args.func is bs.main_stability and args.quick and args.json
