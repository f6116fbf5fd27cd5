"""Where the default step spends its time, and whether a rewrite of the half-list pair loop that
keeps every bit is faster (issue 21, item 4).

Each variant is a copy of ``engine/`` under another package name in a temporary folder with one
edit to ``kernels.py`` (the method of ``benchmarks/friction_cost/variants.py``). Every variant
and LAMMPS (``bench.engine.time_lammps``, the peer input on the same data file) run in one
process, interleaved repeat by repeat on the same scene, so ratios are paired on a shared
machine. Figures: CPU ns per mobile element-step of ``Simulation.run`` (the whole default step:
half list, semi-implicit Euler), medians over the repeats.

    PYTHONPATH=. python3 benchmarks/pair_loop/variants.py [--reps 5] [--scenes a,b] > out.json

Rewrites (the same operations per pair in the same order; checked: after the timed run every
position, velocity and force equals the unedited engine's bit for bit):
  blocked_simd   the pairs in blocks of 256: positions and velocities gathered into buffers,
                 the contact (square root, division) over the block in a loop LLVM vectorises
                 (vsqrtpd / vdivpd on zmm), then the forces scattered in list order
  gather_simd    gathers and contact in one vectorised loop (AVX-512 gathers), then the scatter
  row_registers  the row element's force and coordinates kept in registers while its row lasts
                 (no store-to-load chain through force[i] between consecutive pairs)
  flat_views     (2 n,) views of pos, vel, force and the pair arrays: no row-stride multiplies
  branch_free    every list entry computed, open ones masked by 0 (no branch on r2 < (2 r_g)^2)
  fused_euler    single-element grains: the Euler update and move checks done block by block
                 (64 grains) right after the pairs of their rows, not in a pass of their own
Other variants (not bit for bit; the pile's motion and so its work stay the same):
  own_sincos     fdlibm's sincos (``sincos.py``) in the rigid-body updates instead of glibc's:
                 the same physics, trajectories that differ at rounding level
  ablations (wrong physics, measurement only):
  no_sqrt_div    r and 1/r from first-order expansions about r = 2 r_g (multiplies only): what
                 the loop costs without its square root and division
  no_damping     the contact without its velocity terms (no v_j loads, no damping arithmetic)
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[2]

HALF_START = "@njit(**JIT_FLAGS)\ndef _forces_half("
HALF_END = "@njit(**JIT_FLAGS)\ndef _split_half("
SIG = ("@njit(**JIT_FLAGS)\n"
       "def _forces_half(pos, vel, mm, mw, n_mobile, planes, p, gx, gy, track, force, ovl):\n")


def _half_setup(src: str) -> str:
    """The set-up of ``_forces_half`` as kernels.py has it (its docstring dropped): the
    gravity, drag and flat-wall pass before the pair loops, which every rewrite keeps."""
    a = src.index(SIG) + len(SIG)
    a = src.index('"""', src.index('"""', a) + 3) + 4
    return src[a:src.index("    for k in range(mm.shape[0]):", a)]


INIT = _half_setup((REPO / "engine" / "kernels.py").read_text())
# the bench scenes have no flat walls and track is False in the Euler path: the rewrites keep
# the per-element maxima (track) as the original does
TRACK_MM = '''            if track:
                ovl[iu] = max(ovl[iu], ov)
                ovl[ju] = max(ovl[ju], ov)
'''
TRACK_MW = '''            if track:
                ovl[iu] = max(ovl[iu], ov)
'''
TRACK_MM4 = TRACK_MM.replace("            ", "                ")  # one block deeper
TRACK_MW4 = TRACK_MW.replace("            ", "                ")
TRACK_MM0 = TRACK_MM.replace("            ", "        ")  # no branch around it
TRACK_MW0 = TRACK_MW.replace("            ", "        ")

BLOCKED = '''@njit(**JIT_FLAGS)
def _gather_block(pos, vel, pairs, k0, m, bdx, bdy, br2, bvx, bvy):
    for t in range(m):
        iu = np.uint64(pairs[k0 + t, 0])
        ju = np.uint64(pairs[k0 + t, 1])
        dx = pos[ju, 0] - pos[iu, 0]
        dy = pos[ju, 1] - pos[iu, 1]
        bdx[t] = dx
        bdy[t] = dy
        br2[t] = dx * dx + dy * dy
        bvx[t] = vel[iu, 0] - vel[ju, 0]
        bvy[t] = vel[iu, 1] - vel[ju, 1]


@njit(**JIT_FLAGS)
def _contact_block(m, bdx, bdy, br2, bvx, bvy, dia, km, cn, gsm, bax, bay, bov):
    for t in range(m):
        ax, ay, ov = _contact(bdx[t], bdy[t], br2[t], bvx[t], bvy[t], dia, km, cn, gsm)
        bax[t] = ax
        bay[t] = ay
        bov[t] = ov


''' + SIG + INIT + '''    buf = np.empty((8, 256))
    bdx = buf[0]
    bdy = buf[1]
    br2 = buf[2]
    bvx = buf[3]
    bvy = buf[4]
    bax = buf[5]
    bay = buf[6]
    bov = buf[7]
    for k0 in range(0, mm.shape[0], 256):
        m = min(256, mm.shape[0] - k0)
        _gather_block(pos, vel, mm, k0, m, bdx, bdy, br2, bvx, bvy)
        _contact_block(m, bdx, bdy, br2, bvx, bvy, dia, km, cn_m, gs_m, bax, bay, bov)
        for t in range(m):
            if br2[t] < dia2:
                iu = np.uint64(mm[k0 + t, 0])
                ju = np.uint64(mm[k0 + t, 1])
                ax = bax[t]
                ay = bay[t]
                ov = bov[t]
                force[iu, 0] += ax
                force[iu, 1] += ay
                force[ju, 0] -= ax
                force[ju, 1] -= ay
                if ov > om_all:
                    om_all = ov
''' + TRACK_MM4 + '''    for k0 in range(0, mw.shape[0], 256):
        m = min(256, mw.shape[0] - k0)
        _gather_block(pos, vel, mw, k0, m, bdx, bdy, br2, bvx, bvy)
        _contact_block(m, bdx, bdy, br2, bvx, bvy, dia, km, cn_w, gs_w, bax, bay, bov)
        for t in range(m):
            if br2[t] < dia2:
                iu = np.uint64(mw[k0 + t, 0])
                ov = bov[t]
                force[iu, 0] += bax[t]
                force[iu, 1] += bay[t]
                if ov > om_all:
                    om_all = ov
''' + TRACK_MW4 + '''    return om_all


'''

GATHER = '''@njit(**JIT_FLAGS)
def _gather_contacts(pos, vel, pairs, k0, m, dia, km, cn, gsm, br2, bax, bay, bov):
    for t in range(m):
        iu = np.uint64(pairs[k0 + t, 0])
        ju = np.uint64(pairs[k0 + t, 1])
        dx = pos[ju, 0] - pos[iu, 0]
        dy = pos[ju, 1] - pos[iu, 1]
        r2 = dx * dx + dy * dy
        ax, ay, ov = _contact(dx, dy, r2, vel[iu, 0] - vel[ju, 0], vel[iu, 1] - vel[ju, 1],
                              dia, km, cn, gsm)
        br2[t] = r2
        bax[t] = ax
        bay[t] = ay
        bov[t] = ov


''' + SIG + INIT + '''    buf = np.empty((4, 256))
    br2 = buf[0]
    bax = buf[1]
    bay = buf[2]
    bov = buf[3]
    for k0 in range(0, mm.shape[0], 256):
        m = min(256, mm.shape[0] - k0)
        _gather_contacts(pos, vel, mm, k0, m, dia, km, cn_m, gs_m, br2, bax, bay, bov)
        for t in range(m):
            if br2[t] < dia2:
                iu = np.uint64(mm[k0 + t, 0])
                ju = np.uint64(mm[k0 + t, 1])
                ax = bax[t]
                ay = bay[t]
                ov = bov[t]
                force[iu, 0] += ax
                force[iu, 1] += ay
                force[ju, 0] -= ax
                force[ju, 1] -= ay
                if ov > om_all:
                    om_all = ov
''' + TRACK_MM4 + '''    for k0 in range(0, mw.shape[0], 256):
        m = min(256, mw.shape[0] - k0)
        _gather_contacts(pos, vel, mw, k0, m, dia, km, cn_w, gs_w, br2, bax, bay, bov)
        for t in range(m):
            if br2[t] < dia2:
                iu = np.uint64(mw[k0 + t, 0])
                ov = bov[t]
                force[iu, 0] += bax[t]
                force[iu, 1] += bay[t]
                if ov > om_all:
                    om_all = ov
''' + TRACK_MW4 + '''    return om_all


'''

ROWS = SIG + INIT + '''    n = mm.shape[0]
    if n > 0:
        cur = np.uint64(mm[0, 0])
        fx = force[cur, 0]
        fy = force[cur, 1]
        oc = ovl[cur]
        xi = pos[cur, 0]
        yi = pos[cur, 1]
        vxi = vel[cur, 0]
        vyi = vel[cur, 1]
        for k in range(n):
            iu = np.uint64(mm[k, 0])
            ju = np.uint64(mm[k, 1])
            if iu != cur:
                force[cur, 0] = fx
                force[cur, 1] = fy
                ovl[cur] = oc
                cur = iu
                fx = force[cur, 0]
                fy = force[cur, 1]
                oc = ovl[cur]
                xi = pos[cur, 0]
                yi = pos[cur, 1]
                vxi = vel[cur, 0]
                vyi = vel[cur, 1]
            dx = pos[ju, 0] - xi
            dy = pos[ju, 1] - yi
            r2 = dx * dx + dy * dy
            if r2 < dia2:
                ax, ay, ov = _contact(dx, dy, r2, vxi - vel[ju, 0], vyi - vel[ju, 1], dia, km,
                                      cn_m, gs_m)
                fx += ax
                fy += ay
                force[ju, 0] -= ax
                force[ju, 1] -= ay
                if ov > om_all:
                    om_all = ov
                if track:
                    oc = max(oc, ov)
                    ovl[ju] = max(ovl[ju], ov)
        force[cur, 0] = fx
        force[cur, 1] = fy
        ovl[cur] = oc
    for k in range(mw.shape[0]):
        iu = np.uint64(mw[k, 0])
        ju = np.uint64(mw[k, 1])
        dx = pos[ju, 0] - pos[iu, 0]
        dy = pos[ju, 1] - pos[iu, 1]
        r2 = dx * dx + dy * dy
        if r2 < dia2:
            ax, ay, ov = _contact(dx, dy, r2, vel[iu, 0] - vel[ju, 0], vel[iu, 1] - vel[ju, 1],
                                  dia, km, cn_w, gs_w)
            force[iu, 0] += ax
            force[iu, 1] += ay
            if ov > om_all:
                om_all = ov
''' + TRACK_MW + '''    return om_all


'''

FLAT = SIG + INIT + '''    P = pos.reshape(-1)
    V = vel.reshape(-1)
    F = force.reshape(-1)
    M = mm.reshape(-1)
    W = mw.reshape(-1)
    for k in range(mm.shape[0]):
        iu = np.uint64(M[2 * k])
        ju = np.uint64(M[2 * k + 1])
        i2 = np.uint64(2) * iu
        j2 = np.uint64(2) * ju
        dx = P[j2] - P[i2]
        dy = P[j2 + np.uint64(1)] - P[i2 + np.uint64(1)]
        r2 = dx * dx + dy * dy
        if r2 < dia2:
            ax, ay, ov = _contact(dx, dy, r2, V[i2] - V[j2],
                                  V[i2 + np.uint64(1)] - V[j2 + np.uint64(1)], dia, km, cn_m, gs_m)
            F[i2] += ax
            F[i2 + np.uint64(1)] += ay
            F[j2] -= ax
            F[j2 + np.uint64(1)] -= ay
            if ov > om_all:
                om_all = ov
''' + TRACK_MM + '''    for k in range(mw.shape[0]):
        iu = np.uint64(W[2 * k])
        ju = np.uint64(W[2 * k + 1])
        i2 = np.uint64(2) * iu
        j2 = np.uint64(2) * ju
        dx = P[j2] - P[i2]
        dy = P[j2 + np.uint64(1)] - P[i2 + np.uint64(1)]
        r2 = dx * dx + dy * dy
        if r2 < dia2:
            ax, ay, ov = _contact(dx, dy, r2, V[i2] - V[j2],
                                  V[i2 + np.uint64(1)] - V[j2 + np.uint64(1)], dia, km, cn_w, gs_w)
            F[i2] += ax
            F[i2 + np.uint64(1)] += ay
            if ov > om_all:
                om_all = ov
''' + TRACK_MW + '''    return om_all


'''

BRANCH_FREE = SIG + INIT + '''    for k in range(mm.shape[0]):
        iu = np.uint64(mm[k, 0])
        ju = np.uint64(mm[k, 1])
        dx = pos[ju, 0] - pos[iu, 0]
        dy = pos[ju, 1] - pos[iu, 1]
        r2 = dx * dx + dy * dy
        c = 1.0 if r2 < dia2 else 0.0
        ax, ay, ov = _contact(dx, dy, r2, vel[iu, 0] - vel[ju, 0], vel[iu, 1] - vel[ju, 1],
                              dia, km, cn_m, gs_m)
        ax *= c
        ay *= c
        ov *= c
        force[iu, 0] += ax
        force[iu, 1] += ay
        force[ju, 0] -= ax
        force[ju, 1] -= ay
        om_all = max(om_all, ov)
''' + TRACK_MM0 + '''    for k in range(mw.shape[0]):
        iu = np.uint64(mw[k, 0])
        ju = np.uint64(mw[k, 1])
        dx = pos[ju, 0] - pos[iu, 0]
        dy = pos[ju, 1] - pos[iu, 1]
        r2 = dx * dx + dy * dy
        c = 1.0 if r2 < dia2 else 0.0
        ax, ay, ov = _contact(dx, dy, r2, vel[iu, 0] - vel[ju, 0], vel[iu, 1] - vel[ju, 1],
                              dia, km, cn_w, gs_w)
        ax *= c
        ay *= c
        ov *= c
        force[iu, 0] += ax
        force[iu, 1] += ay
        om_all = max(om_all, ov)
''' + TRACK_MW0 + '''    return om_all


'''

FUSED_FN = '''@njit(**JIT_FLAGS)
def _block_ends(pairs, n_mobile, block):
    nb = (n_mobile + block - 1) // block
    out = np.empty(nb, dtype=np.int64)
    k = 0
    for b in range(nb):
        hi = min((b + 1) * block, n_mobile)
        while k < pairs.shape[0] and pairs[k, 0] < hi:
            k += 1
        out[b] = k
    return out


@njit(**JIT_FLAGS)
def _step_points_fused(pos, vel, mm, mw, em, ew, n_mobile, p, gx, gy, dt, inv_mass, force, ovl,
                       com, com_vel, acc, pos_ref, limit2):
    """_forces_half (no flat walls, no Coulomb drag, track False) + _euler_points, the Euler
    update of a block of 64 grains right after the pairs of their rows: an element's force is
    complete once the rows up to its own are done (the half list has j > i), and its sum runs
    in the same order as before (gravity and drag, mobile pairs in list order, immobile pairs)."""
    dia, dia2, km, cn_m, cn_w, gs_m, gs_w = _coefs(p)
    om_all = 0.0
    fgx = p.mass * gx
    fgy = p.mass * gy
    em_ = p.eta * p.mass
    for i in range(n_mobile):
        force[i, 0] = fgx - em_ * vel[i, 0]
        force[i, 1] = fgy - em_ * vel[i, 1]
        ovl[i] = 0.0
    n_bad = 0
    n_far = 0
    ka = 0
    kw = 0
    for b in range(em.shape[0]):
        ke = em[b]
        for k in range(ka, ke):
            iu = np.uint64(mm[k, 0])
            ju = np.uint64(mm[k, 1])
            dx = pos[ju, 0] - pos[iu, 0]
            dy = pos[ju, 1] - pos[iu, 1]
            r2 = dx * dx + dy * dy
            if r2 < dia2:
                ax, ay, ov = _contact(dx, dy, r2, vel[iu, 0] - vel[ju, 0],
                                      vel[iu, 1] - vel[ju, 1], dia, km, cn_m, gs_m)
                force[iu, 0] += ax
                force[iu, 1] += ay
                force[ju, 0] -= ax
                force[ju, 1] -= ay
                if ov > om_all:
                    om_all = ov
        ka = ke
        ke = ew[b]
        for k in range(kw, ke):
            iu = np.uint64(mw[k, 0])
            ju = np.uint64(mw[k, 1])
            dx = pos[ju, 0] - pos[iu, 0]
            dy = pos[ju, 1] - pos[iu, 1]
            r2 = dx * dx + dy * dy
            if r2 < dia2:
                ax, ay, ov = _contact(dx, dy, r2, vel[iu, 0] - vel[ju, 0],
                                      vel[iu, 1] - vel[ju, 1], dia, km, cn_w, gs_w)
                force[iu, 0] += ax
                force[iu, 1] += ay
                if ov > om_all:
                    om_all = ov
        kw = ke
        for g in range(b * 64, min((b + 1) * 64, n_mobile)):
            x, y, vx, vy, ax, ay = _euler_point(com[g, 0], com[g, 1], com_vel[g, 0],
                                                com_vel[g, 1], force[g, 0], force[g, 1],
                                                inv_mass[g], dt)
            com[g, 0] = x
            com[g, 1] = y
            com_vel[g, 0] = vx
            com_vel[g, 1] = vy
            acc[g, 0] = ax
            acc[g, 1] = ay
            pos[g, 0] = x
            pos[g, 1] = y
            vel[g, 0] = vx
            vel[g, 1] = vy
            bb, ff = _check_move(x, y, pos_ref[g, 0], pos_ref[g, 1], limit2)
            n_bad += bb
            n_far += ff
    return om_all, n_bad, n_far


'''
FUSED_SPLIT = '''        mm, mw = _split_half(nbr_start, nbr_idx, n_mobile)
        pairs = np.zeros((0, 2), dtype=np.int32)'''
FUSED_SPLIT_NEW = '''        mm, mw = _split_half(nbr_start, nbr_idx, n_mobile)
        em_b = _block_ends(mm, n_mobile, 64)
        ew_b = _block_ends(mw, n_mobile, 64)
        pairs = np.zeros((0, 2), dtype=np.int32)'''
FUSED_CALL = '''            if half and points:
                om_step = _forces_half(pos, vel, mm, mw, n_mobile, planes, p, gx, gy,
                                       False, force, ovl)
                n_bad, n_far = _euler_points(dt, inv_mass, force, pos, vel, com, com_vel, acc,
                                             pos_ref, limit2)'''
FUSED_CALL_NEW = '''            if half and points and planes.shape[0] == 0 and not p.coulomb > 0.0:
                om_step, n_bad, n_far = _step_points_fused(
                    pos, vel, mm, mw, em_b, ew_b, n_mobile, p, gx, gy, dt, inv_mass, force, ovl,
                    com, com_vel, acc, pos_ref, limit2)
            elif half and points:
                om_step = _forces_half(pos, vel, mm, mw, n_mobile, planes, p, gx, gy,
                                       False, force, ovl)
                n_bad, n_far = _euler_points(dt, inv_mass, force, pos, vel, com, com_vel, acc,
                                             pos_ref, limit2)'''
FUSED_ELSE = '''        mm = np.zeros((0, 2), dtype=np.int32)
        mw = mm
        pairs, pair_of, sign = _split_full(nbr_start, nbr_idx, n_mobile)'''
FUSED_ELSE_NEW = '''        mm = np.zeros((0, 2), dtype=np.int32)
        mw = mm
        em_b = np.zeros(0, dtype=np.int64)
        ew_b = em_b
        pairs, pair_of, sign = _split_full(nbr_start, nbr_idx, n_mobile)'''

CONTACT_MATH = '''    r = math.sqrt(r2)
    inv = 1.0 / r
    ov = dia - r'''
NO_SQRT_DIV = '''    idia = 1.0 / dia  # loop-invariant: hoisted
    r = 0.5 * (r2 * idia + dia)
    inv = idia * (1.5 - 0.5 * r2 * idia * idia)
    ov = dia - r'''
CONTACT_DAMP = '''    vn = (dvx * dx + dvy * dy) * inv
    s = (km * ov - cn * vn) * inv
    return s * dx + gsm * dvx, s * dy + gsm * dvy, ov'''
NO_DAMP = '''    s = (km * ov) * inv
    return s * dx, s * dy, ov'''


def _swap_half(new: str):
    def edit(src: str) -> str:
        a = src.index(HALF_START)
        b = src.index(HALF_END)
        return src[:a] + new + src[b:]
    return edit


def _replace(*pairs: tuple[str, str]):
    def edit(src: str) -> str:
        for old, new in pairs:
            if src.count(old) != 1:
                raise ValueError(f"variant: text found {src.count(old)} times: {old[:60]!r}")
            src = src.replace(old, new)
        return src
    return edit


def _in_contact(*pairs: tuple[str, str]):
    """Edits inside ``_contact`` only (its text recurs in other contact laws)."""
    def edit(src: str) -> str:
        a = src.index("def _contact(")
        b = src.index("@njit", a)
        return src[:a] + _replace(*pairs)(src[a:b]) + src[b:]
    return edit


def _fused(src: str) -> str:
    src = _replace((FUSED_SPLIT, FUSED_SPLIT_NEW), (FUSED_CALL, FUSED_CALL_NEW),
                   (FUSED_ELSE, FUSED_ELSE_NEW))(src)
    a = src.index(HALF_END)
    return src[:a] + FUSED_FN + src[a:]


SINCOS = (Path(__file__).parent / "sincos.py").read_text()
TRIG = """            c = math.cos(a)
            sn = math.sin(a)
"""


def _own_sincos(src: str) -> str:
    """fdlibm's sincos (``sincos.py``, inlined) for glibc's in every rigid-body update that
    has the two-line form: not a rewrite (3 % of the angles round the other way)."""
    a = SINCOS.index("INV_PIO2 = ")
    b = SINCOS.index('@njit(error_model="numpy")\ndef many(')
    helper = SINCOS[a:b].replace('@njit(inline="always", error_model="numpy")',
                                 "@njit(**INLINE_FLAGS)").replace("def sincos(a):",
                                                                  "def _sincos(a):")
    if TRIG not in src:
        raise ValueError("variant: the rigid-body sincos not found")
    src = src.replace(TRIG, "            c, sn = _sincos(a)\n")
    at = src.index("@njit(**INLINE_FLAGS)\ndef _coefs(")
    return src[:at] + helper + src[at:]


REWRITES = {
    "blocked_simd": _swap_half(BLOCKED),
    "gather_simd": _swap_half(GATHER),
    "row_registers": _swap_half(ROWS),
    "flat_views": _swap_half(FLAT),
    "branch_free": _swap_half(BRANCH_FREE),
    "fused_euler": _fused,
}
ABLATIONS = {
    "own_sincos": _own_sincos,
    "no_sqrt_div": _in_contact((CONTACT_MATH, NO_SQRT_DIV)),
    "no_damping": _in_contact((CONTACT_DAMP, NO_DAMP)),
}
SCENE_KEYS = ("mono_700_settled", "dimer_700_settled", "mono_700_hex", "mono_10000_hex",
              "mono_100000_hex")


def _load_avg() -> float:
    return os.getloadavg()[0]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--scenes", default=",".join(SCENE_KEYS))
    ap.add_argument("--el-steps", type=float, default=1.4e7,
                    help="element-steps per timed run (steps = this / N, at least 200)")
    ap.add_argument("--no-lammps", action="store_true")
    ap.add_argument("--variants", default=None,
                    help="comma-separated variant names to run (default: all)")
    args = ap.parse_args()
    sys.path.insert(0, str(REPO))
    import engine
    from bench.engine import DT, SCENES, find_lammps, load_scene, prepare_scene, time_lammps

    lmp, inp, lammps_note = (None, None, "skipped") if args.no_lammps else find_lammps()
    tmp = Path(tempfile.mkdtemp(prefix="repose-pairloop-"))
    sys.path.insert(0, str(tmp))
    mods = {"as_is": engine}
    chosen = {**REWRITES, **ABLATIONS}
    if args.variants:
        unknown = set(args.variants.split(",")) - set(chosen)
        if unknown:
            ap.error(f"--variants: unknown {sorted(unknown)}; allowed: {sorted(chosen)}")
        chosen = {k: v for k, v in chosen.items() if k in args.variants.split(",")}
    for name, edit in chosen.items():
        dst = tmp / f"engine_{name}"
        shutil.copytree(REPO / "engine", dst, ignore=shutil.ignore_patterns("__pycache__"))
        (dst / "kernels.py").write_text(edit((dst / "kernels.py").read_text()))
        mods[name] = importlib.import_module(f"engine_{name}")
    cmd = "PYTHONPATH=. python3 benchmarks/pair_loop/variants.py " + " ".join(sys.argv[1:])
    out = {"command": cmd,
           "lammps": lammps_note, "started": time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime()),
           "load_1min": [_load_avg()], "scenes": {}}
    for key in args.scenes.split(","):
        path, _ = prepare_scene(key, None, log=lambda m: print(m, file=sys.stderr))
        shape = SCENES[key][0]
        st0 = load_scene(path, shape)
        n = st0.n_mobile
        steps = max(200, int(args.el_steps / n))

        def sim(mod, st0=st0):
            st = mod.State(**{f: getattr(st0, f) for f in st0.__dataclass_fields__}).copy()
            return mod.Simulation(st, mod.ContactParams(), mod.RunParams(dt=DT))

        finals = {}
        for name, mod in mods.items():  # compile (or load), then the bit-for-bit check
            s = sim(mod)
            s.run(steps)
            finals[name] = (s.state.pos.copy(), s.state.vel.copy(), s.state.com_vel.copy())
        ref = finals["as_is"]
        same = {k: all(np.array_equal(a, b) for a, b in zip(v, ref, strict=True))
                for k, v in finals.items()}
        ns: dict[str, list[float]] = {k: [] for k in mods}
        if lmp:
            ns["lammps"] = []
        for r in range(args.reps):
            for name, mod in mods.items():
                s = sim(mod)
                c0 = time.process_time()
                s.run(steps)
                ns[name].append((time.process_time() - c0) / (steps * n) * 1e9)
            if lmp:
                with tempfile.TemporaryDirectory() as wd:
                    lr = time_lammps(lmp, inp, path, shape, steps, n, Path(wd))
                ns["lammps"].append(1e9 / lr["cpu_element_steps_per_s"])
            print(f"{key} rep {r + 1}/{args.reps}: " + ", ".join(
                f"{k} {v[-1]:.1f}" for k, v in ns.items()), file=sys.stderr)
        base = np.array(ns["as_is"])
        med = {k: float(np.median(v)) for k, v in ns.items()}
        low = {k: float(np.min(v)) for k, v in ns.items()}  # noise only adds: the least-loaded
        out["scenes"][key] = {
            "n_mobile": n, "steps": steps, "ns_cpu_per_element_step": ns, "median": med,
            "min": low,
            "paired_speedup_vs_as_is": {k: float(np.median(base / np.array(v)))
                                        for k, v in ns.items()},
            "bit_identical_to_as_is": {k: same[k] for k in mods if k in REWRITES or k == "as_is"},
            "lammps_ratio": ({k: med["lammps"] / med[k] for k in mods} if lmp else None),
            "lammps_ratio_min": ({k: low["lammps"] / low[k] for k in mods} if lmp else None)}
        out["load_1min"].append(_load_avg())
    out["finished"] = time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime())
    print(json.dumps(out, indent=1))
    shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
