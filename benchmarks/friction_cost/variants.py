"""Where the frictional force pass spends its time: paired CPU time per element-step of the
frictional path (mu = 0.3) against the frictionless one, and of throwaway variants of the
frictional kernel that each drop one part of the work (wrong physics: measurement only).

Each variant is a copy of ``engine/`` under another package name in a temporary folder, with one
edit to ``kernels.py``; all of them run in one process, interleaved repeat by repeat on the same
settled pile (``bench.engine`` scene), so a ratio is paired on a shared machine.

    PYTHONPATH=. python3 benchmarks/friction_cost/variants.py [SCENE] [STEPS] [REPS] > out.json

Variants:
  no_cap        the Coulomb cap test and the rescaling removed (f_t = -(k_t m xi + c v_t))
  pair_math     the frictionless pair force (``_contact``) in the mobile-mobile loop, the history
                loaded and stored as before: the cost of the Cundall-Strack arithmetic
  no_history    the history neither loaded nor stored (xi0 = 0): its memory traffic
  moving_only   the general loops replaced by loops specialised to the dynamics (no slip
                velocities, no branches on them): the cost of the loop-invariant branches
  fused_math    the contact written with unnormalised projections (one fewer multiply pair)
"""

from __future__ import annotations

import importlib
import json
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[2]
CS_CALL = '''                ax, ay, ov, xi, ft = _contact_cs(
                    dx, dy, r2, dvx, dvy, wsum, sdx, sdy, ssum, h, moving, hist_in[k], dia, kgm,
                    gm_m, cn_m, gs_m, ktm, ct_m, mu, radius)'''


def _friction_body(src: str, edit) -> str:
    a = src.index("def _friction_forces(")
    b = src.index("def _euler_friction(")
    return src[:a] + edit(src[a:b]) + src[b:]


def _contact_math(src: str) -> str:
    """The body of ``_contact_cs`` after its overlap, as kernels.py has it."""
    a = src.index("    nx = dx * inv", src.index("def _contact_cs("))
    return src[a:src.index("ov, xi, ft\n", a) + len("ov, xi, ft")]


def _replace(old: str, new: str):
    def edit(s: str) -> str:
        if old not in s:
            raise ValueError(f"variant: text not found: {old[:60]!r}")
        return s.replace(old, new)
    return edit


PAIR_MATH = '''\
                ax, ay, ov = _contact(dx, dy, r2, dvx, dvy, dia, km, cn_m, gs_m)
                xi = hist_in[k]
                ft = 0.0'''
CONTACT_TAIL = '''    xi, ft = _cs_spring(xi0 + slip, vt, ktm, ct, mu * abs(kgm * ov + gm * vn))
    return s * nx'''
VARIANTS = {
    "no_cap": lambda s: _replace(CONTACT_TAIL, '''    xi = xi0 + slip
    ft = -(ktm * xi + ct * vt)
    return s * nx''')(s),
    "pair_math": lambda s: _friction_body(s, _replace(CS_CALL, PAIR_MATH)),
    "no_history": lambda s: _friction_body(s, lambda b: b.replace("hist_in[k]", "0.0").replace(
        "hist_out[k] = xi", "pass").replace("hist_out[k] = 0.0", "pass")),
    "moving_only": lambda s: _friction_body(s, _replace(
        "                sdx = 0.0 if moving else sv[iu, 0] - sv[ju, 0]\n"
        "                sdy = 0.0 if moving else sv[iu, 1] - sv[ju, 1]\n"
        "                ax, ay, ov, xi, ft = _contact_cs(\n"
        "                    dx, dy, r2, dvx, dvy, wsum, sdx, sdy, ssum, h, moving,",
        "                ax, ay, ov, xi, ft = _contact_cs(\n"
        "                    dx, dy, r2, dvx, dvy, wsum, 0.0, 0.0, 0.0, h, True,")),
    "fused_math": lambda s: _replace(_contact_math(s), FUSED_MATH)(s),
}
FUSED_MATH = '''\
    vn = (dvx * dx + dvy * dy) * inv
    vt = (dvy * dx - dvx * dy) * inv + radius * wsum
    slip = h * vt if moving else h * ((sdy * dx - sdx * dy) * inv + radius * ssum)
    kov = kgm * ov
    xi, ft = _cs_spring(xi0 + slip, vt, ktm, ct, mu * abs(kov + gm * vn))
    sn = (-kov - cn * vn) * inv
    fi = ft * inv
    return sn * dx - fi * dy + gsm * dvx, sn * dy + fi * dx + gsm * dvy, ov, xi, ft'''


def main() -> None:
    key = sys.argv[1] if len(sys.argv) > 1 else "mono_700_settled"
    steps = int(sys.argv[2]) if len(sys.argv) > 2 else 10_000
    reps = int(sys.argv[3]) if len(sys.argv) > 3 else 7
    sys.path.insert(0, str(REPO))
    import engine
    from bench.engine import DT, SCENES, load_scene, prepare_scene

    tmp = Path(tempfile.mkdtemp(prefix="repose-variants-"))
    sys.path.insert(0, str(tmp))
    mods = {}
    for name, edit in VARIANTS.items():
        dst = tmp / f"engine_{name}"
        shutil.copytree(REPO / "engine", dst, ignore=shutil.ignore_patterns("__pycache__"))
        (dst / "kernels.py").write_text(edit((dst / "kernels.py").read_text()))
        mods[name] = importlib.import_module(f"engine_{name}")
    path, _ = prepare_scene(key)
    st0 = load_scene(path, SCENES[key][0])

    def sim(mod, mu):
        st = mod.State(**{f: getattr(st0, f) for f in st0.__dataclass_fields__}).copy()
        return mod.Simulation(st, mod.ContactParams(mu=mu), mod.RunParams(dt=DT))

    cfg = {"frictionless": (engine, 0.0), "friction": (engine, 0.3),
           **{n: (m, 0.3) for n, m in mods.items()}}
    for mod, mu in cfg.values():
        sim(mod, mu).run(2100)  # compile or load, and the energy check's kernel
    ns: dict[str, list[float]] = {k: [] for k in cfg}
    for _ in range(reps):
        for k, (mod, mu) in cfg.items():
            s = sim(mod, mu)
            c0 = time.process_time()
            s.run(steps)
            ns[k].append((time.process_time() - c0) / (steps * st0.n_mobile) * 1e9)
    base = np.array(ns["frictionless"])
    print(json.dumps({"scene": key, "steps": steps, "reps": reps, "ns_cpu_per_element_step": ns,
                      "paired_ratio_to_frictionless": {
                          k: float(np.median(np.array(v) / base)) for k, v in ns.items()}},
                     indent=1))
    shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
