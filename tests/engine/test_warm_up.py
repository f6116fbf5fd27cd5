"""engine.warm_up compiles what a run reaches and nothing else (issue 21: a cold Table I
compiled the sleeping, L-BFGS, overdamped and frictional kernels it never runs).

The compile test runs in a subprocess with a private NUMBA_CACHE_DIR (the project's cache is not
touched) and reads which entry points Numba wrote an index for; it costs one cold compile of the
list and FIRE kernels (~10 s).
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import engine
from engine import ContactParams, KernelUse, MinimizeSettings, RunParams

_SCRIPT = textwrap.dedent(
    """
    from engine import KernelUse, warm_up
    warm_up(KernelUse(modes=frozenset({"half"}), minimizers=frozenset({"fire"}),
                      frictionless=True))
    print("ok")
    """
)


def test_frictionless_fire_compiles_no_frictional_kernel(tmp_path: Path) -> None:
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path),
               PYTHONPATH=str(Path(engine.__file__).parent.parent))
    proc = subprocess.run([sys.executable, "-c", _SCRIPT], env=env, capture_output=True,
                          text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    written = {p.name.split(".")[1].split("-")[0] for p in tmp_path.rglob("*.nbi")}
    assert "minimize_fire" in written and "build_neighbors" in written, written
    # the frictional loads (before: compiled inside every FIRE), the dynamics and the other
    # minimiser
    for name in ("_fire_loads_friction", "_friction_forces", "upper_pairs", "advance",
                 "advance_sleep", "advance_friction", "advance_overdamped", "minimize_lbfgs"):
        assert name not in written, (name, sorted(written))


def test_kernel_use_of_the_protocols() -> None:
    contact, run = ContactParams(), RunParams()
    aqs = engine.tilt_use(contact, run, engine.TiltSettings(mode="aqs"), 705)
    assert aqs == KernelUse(modes=frozenset({"half"}), minimizers=frozenset({"fire"}),
                            frictionless=True)
    steps = engine.tilt_use(contact, RunParams(integrator="verlet", newton3=False),
                            engine.TiltSettings(mode="steps"), 705)
    assert steps.integrators == {"verlet"} and steps.modes == {"full"} and not steps.minimizers
    drop = engine.preparation_use(contact, run, engine.PrepareSettings())
    assert drop.integrators == {"euler"} and not drop.sleep and not drop.minimizers
    assert engine.preparation_use(contact, run, engine.PrepareSettings(prep_sleep=True)).sleep
    lattice = engine.preparation_use(contact, run, engine.PrepareSettings(method="lattice"))
    assert lattice.minimizers == {"fire"} and not lattice.integrators
    big = engine.preparation_use(contact, run, engine.PrepareSettings(n_elements=20_000))
    assert big.spatial_sort
    collapse = engine.collapse_use(ContactParams(mu=0.3), run,
                                   engine.CollapseSettings(minimize=MinimizeSettings()))
    assert collapse.friction and not collapse.frictionless and collapse.minimizers == {"fire"}
    od = engine.run_use(contact, RunParams(dynamics="overdamped"), 705)
    assert od.overdamped and not od.integrators
    assert (aqs | od).minimizers == {"fire"} and (aqs | od).overdamped
