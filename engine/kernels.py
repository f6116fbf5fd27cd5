"""[njit unit 2] Forces, grain reduction, integrators and the ``advance`` loop.

Plain functions over plain arrays; see the kernel contract of style §4.2: arrays and float64 /
int64 scalars in, results written into preallocated arrays, a status code out. Every jitted
function that ``advance`` calls lives in this file (style §3.4). Physics is SPEC §1:

    pair (i, j of different grains), n = r_ij/|r_ij|, r_ij = r_j - r_i, t = (-n_y, n_x),
    v_ij = v_i - v_j (element-centre velocities):
        F_i = k_g m (|r_ij| - 2 r_g) n - gamma m_d (v_ij.n) n - gamma_s m_d (v_ij.t) t
    each mobile element: gravity m g (sin th, -cos th); plate drag -eta m v_i
        (or Coulomb -mu_p m g v_i / max(|v_i|, v_reg))
    flat wall (n.x >= c): F_i = k_g m (r_g - d) n - gamma m (v_i.n) n - gamma_s m (v_i.t) t,
        d = n.x_i - c, while d < r_g (the disk's penetration into the wall is the spring).

m_d is the element mass m, or the pair's reduced mass (m/2 for two mobile elements, m against an
immobile one) when ``p.reduced_mass`` is 1. Rigid grains get F = sum F_i and torque
sum d_i x F_i at element centres; single elements carry no rotation at all.

Two force paths with the same physics. Full list (SERIAL_FULL, PARALLEL_FULL): ``_forces_full``
gathers row by row with one writer per row; in ``advance`` the same sums are formed by computing
each pair once (``_pair_forces``) and gathering the results row by row (``_gather``), bit for bit
the per-row loop, and the prange versions of both are bit-identical for any thread count. Half
list (SERIAL_HALF, the default): ``_forces_half`` applies Newton's third law (serial only; it
differs from the gather by rounding, because the summation order differs). The pair force is
written with one square root and one division per contact (see ``_contact``); that and the
summation orders are the only differences, all at rounding level, from the first version of
this file.

Performance notes (measured on the benchmark piles, ``repose bench engine``): the per-call NRT
reference counting of array arguments is kept out of the hot loops (see "Loop structure"); the
half list is visited as flat pair sequences, not rows; single-element grains take a branch-free
Euler loop; the grain step and the move/overlap checks share one pass over the grains.

Contents (each part opens with a banner comment ``# ---- N. title``):
  1. Flags and codes: JIT_FLAGS, status codes, force-loop modes, integrators.
  2. Scalar physics (inlined helpers that take and return scalars): _coefs, _contact,
     _body_force, _plane_force, _check_move, _euler_point, _euler_body, _drift, _place_one.
  3. Force loops: _forces_full (per-row gather), _forces_half (Newton 3), the pair splits
     _split_half / _split_full, _pair_forces + _gather and their prange twins, _forces_serial.
  4. Grain reduction and integrator steps: _grain_load, _euler_points, _euler_all (+ prange
     twin), _drift_all, _kick_all, _move_walls.
  5. Entry points of the dynamics: advance, compute_forces, grain_loads, energies.
  6. Overdamped dynamics: the conjugate-gradient velocity solve and advance_overdamped.
  7. Energy minimisation (FIRE): FireParams, _fire_loads, _fire_place, minimize_fire.
  8. Static friction (Cundall-Strack springs): upper_pairs, the history's list alignment,
     _friction_forces, advance_friction, compute_forces_friction.
  9. Energy minimisation (L-BFGS, frictionless): LbfgsParams, _lb_loads, minimize_lbfgs.
  10. Sleeping grains: SleepParams, _grain_sleeps / _grain_wakes (frozen loads), _sleep_forces,
     _sleep_update, advance_sleep.
Serial/prange twins (_pair_forces, _gather, _euler_all and their ``_parallel`` versions) have the
same body up to ``range``/``prange`` (tests/engine/test_kernel_twins.py keeps them so).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit, prange

# ---- 1. flags and codes --------------------------------------------------------------------------
JIT_FLAGS = {"cache": True, "error_model": "numpy", "fastmath": False}
# Helpers are inlined at the Numba IR level (see "Loop structure" below).
INLINE_FLAGS = {"inline": "always", **JIT_FLAGS}

# status codes returned by advance (mirrored by simulation.Status)
OK = 0
REBUILD = 1
NONFINITE = 2
OVERLAP = 3
NOCONVERGE = 4  # overdamped dynamics: the velocity solve did not converge

# force-loop modes
SERIAL_FULL = 0
SERIAL_HALF = 1
PARALLEL_FULL = 2

# integrators (index into params.INTEGRATORS)
EULER = 0
VERLET = 1


# ---- 2. scalar physics (inlined helpers) ---------------------------------------------------------
# Loop structure. Numba increfs and decrefs the arrays passed to a helper, inlined or not, and
# LLVM's reference-count pruning removes those pairs only when the control flow around them is
# simple; where it is not, every call costs atomic updates (measured: 150 ns per grain in the
# first Euler loop, ~10 ns per element for one surviving pair). So the hot loops index arrays only
# in the top-level functions below, and the helpers they call take and return scalars: the
# physics of a pair, a wall, a grain step, an element placement is written once, in a helper, and
# the loads and stores around it are written out in each loop. Neighbour indices are used as
# unsigned integers, so that Numba emits no negative-index wraparound for the gathers.


@njit(**INLINE_FLAGS)
def _coefs(p):
    """Loop-invariant pair coefficients (see _contact), mobile-mobile and mobile-immobile:
    (dia, dia^2, -k_g m, (gamma - gamma_s) m_d, same against an immobile element,
    -gamma_s m_d, same against an immobile element)."""
    dia = 2.0 * p.radius
    md_m = 0.5 * p.mass if p.reduced_mass > 0.0 else p.mass
    md_w = p.mass
    return (dia, dia * dia, -p.k_g * p.mass, p.gamma * md_m - p.gamma_s * md_m,
            p.gamma * md_w - p.gamma_s * md_w, -p.gamma_s * md_m, -p.gamma_s * md_w)


@njit(**INLINE_FLAGS)
def _contact(dx, dy, r2, dvx, dvy, dia, km, cn, gsm):
    """Contact force on i and overlap of a touching pair (r2 < dia^2) [force], [length].

    dx, dy = r_j - r_i; dvx, dvy = v_i - v_j; km = -k_g m; cn = (gamma - gamma_s) m_d;
    gsm = -gamma_s m_d. SPEC §1's  F = (k_g m (r - 2 r_g) - gamma m_d v_n) n - gamma_s m_d v_t t
    with v_t t = v_ij - v_n n, i.e. F = (-k_g m ov - cn v_n) n + gsm v_ij: one square root and
    one division per contact (the divider is the bottleneck of this loop).
    """
    r = math.sqrt(r2)
    inv = 1.0 / r
    ov = dia - r
    vn = (dvx * dx + dvy * dy) * inv
    s = (km * ov - cn * vn) * inv
    return s * dx + gsm * dvx, s * dy + gsm * dvy, ov


@njit(**INLINE_FLAGS)
def _body_force(vx, vy, p, gx, gy):
    """Gravity and plate friction on a mobile element moving at (vx, vy) [force]."""
    m = p.mass
    fx = m * gx
    fy = m * gy
    if p.coulomb > 0.0:
        speed = math.sqrt(vx * vx + vy * vy)
        c = p.mu_p * m * p.gravity / max(speed, p.v_reg)
        fx -= c * vx
        fy -= c * vy
    else:
        em = p.eta * m
        fx -= em * vx
        fy -= em * vy
    return fx, fy


@njit(**INLINE_FLAGS)
def _plane_force(ov, vx, vy, nx, ny, p):
    """Force of a flat wall with inward normal (nx, ny) on an element overlapping it by ov."""
    m = p.mass
    vn = vx * nx + vy * ny
    vt = -vx * ny + vy * nx
    fn = p.k_g * m * ov - p.gamma * m * vn
    ft = -p.gamma_s * m * vt
    return fn * nx - ft * ny, fn * ny + ft * nx


@njit(**INLINE_FLAGS)
def _check_move(x, y, x_ref, y_ref, limit2):
    """(1 if the move since the last rebuild is non-finite, 1 if it reached the limit)."""
    dx = x - x_ref
    dy = y - y_ref
    d2 = dx * dx + dy * dy
    finite = math.isfinite(d2)
    return int(not finite), int(finite) * int(not d2 < limit2)


@njit(**INLINE_FLAGS)
def _euler_point(x, y, vx, vy, fx, fy, inv_m, dt):
    """Semi-implicit Euler of a single element: v += dt F/m, x += dt v.

    Returns (x, y, vx, vy, ax, ay)."""
    ax = fx * inv_m
    ay = fy * inv_m
    vx = vx + dt * ax
    vy = vy + dt * ay
    return x + dt * vx, y + dt * vy, vx, vy, ax, ay


@njit(**INLINE_FLAGS)
def _euler_body(x, y, a, vx, vy, w, fx, fy, tq, inv_m, inertia, dt):
    """Semi-implicit Euler of a rigid grain: V += dt F/M, w += dt T/I, then x, angle.

    Returns (x, y, angle, vx, vy, w, ax, ay, alpha)."""
    ax = fx * inv_m
    ay = fy * inv_m
    al = tq / inertia
    vx = vx + dt * ax
    vy = vy + dt * ay
    w = w + dt * al
    return x + dt * vx, y + dt * vy, a + dt * w, vx, vy, w, ax, ay, al


@njit(**INLINE_FLAGS)
def _drift(x, y, vx, vy, w, ax, ay, al, dt):
    """Velocity Verlet first half: V_half = V + dt/2 a, x += dt V_half.

    Returns (x, y, V_half x, V_half y, w_half)."""
    h = 0.5 * dt
    vx = vx + h * ax
    vy = vy + h * ay
    return x + dt * vx, y + dt * vy, vx, vy, w + h * al


@njit(**INLINE_FLAGS)
def _place_one(c, s, bx, by, x, y, vx, vy, w):
    """Element of body offset (bx, by) of a grain at (x, y), angle (cos c, sin s), moving at
    (vx, vy, w): returns its centre and velocity V + w x d."""
    dx = c * bx - s * by
    dy = s * bx + c * by
    return x + dx, y + dy, vx - w * dy, vy + w * dx


# ---- 3. force loops ------------------------------------------------------------------------------


@njit(**JIT_FLAGS)
def _forces_full(pos, vel, nbr_start, nbr_idx, n_mobile, planes, p, gx, gy, force, ovl):
    # gather, not scatter: one writer per row keeps results independent of thread count
    dia, dia2, km, cn_m, cn_w, gs_m, gs_w = _coefs(p)
    radius = p.radius
    for i in range(n_mobile):
        xi = pos[i, 0]
        yi = pos[i, 1]
        vxi = vel[i, 0]
        vyi = vel[i, 1]
        fx, fy = _body_force(vxi, vyi, p, gx, gy)
        om = 0.0
        for q in range(planes.shape[0]):
            d = planes[q, 0] * xi + planes[q, 1] * yi - planes[q, 2]
            if d < radius:
                ov = radius - d
                ax, ay = _plane_force(ov, vxi, vyi, planes[q, 0], planes[q, 1], p)
                fx += ax
                fy += ay
                if ov > om:
                    om = ov
        for k in range(nbr_start[i], nbr_start[i + 1]):
            j = nbr_idx[k]
            ju = np.uint64(j)
            dx = pos[ju, 0] - xi
            dy = pos[ju, 1] - yi
            r2 = dx * dx + dy * dy
            if r2 < dia2:
                mobile = j < n_mobile
                cn = cn_m if mobile else cn_w
                gsm = gs_m if mobile else gs_w
                ax, ay, ov = _contact(dx, dy, r2, vxi - vel[ju, 0], vyi - vel[ju, 1], dia, km,
                                      cn, gsm)
                fx += ax
                fy += ay
                if ov > om:
                    om = ov
        force[i, 0] = fx
        force[i, 1] = fy
        ovl[i] = om


@njit(**JIT_FLAGS)
def _forces_half(pos, vel, mm, mw, n_mobile, planes, p, gx, gy, track, force, ovl):
    """Forces over a half list with Newton's third law (serial only).

    The list comes as two flat sequences of pairs (see _split_half): mobile-mobile pairs mm
    (i < j) and mobile-immobile pairs mw, each visited in list order, with the forces of both
    elements accumulated in memory. No per-row loop, whose exit the branch predictor misses once
    per element (measured: 20 % of the step of a settled pile), and no test of the kind of
    partner in the pair loop. Summation order per element: gravity and drag, mobile partners,
    immobile partners. With ``track`` False, ovl keeps only the flat walls' overlaps (the
    per-element maxima cost 8 % of the loop); the largest overlap, returned, is always exact.
    """
    dia, dia2, km, cn_m, cn_w, gs_m, gs_w = _coefs(p)
    radius = p.radius
    om_all = 0.0
    if planes.shape[0] == 0 and not p.coulomb > 0.0:
        # the common case as a loop LLVM can vectorise (same operations as _body_force)
        fgx = p.mass * gx
        fgy = p.mass * gy
        em = p.eta * p.mass
        for i in range(n_mobile):
            force[i, 0] = fgx - em * vel[i, 0]
            force[i, 1] = fgy - em * vel[i, 1]
            ovl[i] = 0.0
    else:
        for i in range(n_mobile):
            xi = pos[i, 0]
            yi = pos[i, 1]
            vxi = vel[i, 0]
            vyi = vel[i, 1]
            fx, fy = _body_force(vxi, vyi, p, gx, gy)
            om = 0.0
            for q in range(planes.shape[0]):
                d = planes[q, 0] * xi + planes[q, 1] * yi - planes[q, 2]
                if d < radius:
                    ov = radius - d
                    ax, ay = _plane_force(ov, vxi, vyi, planes[q, 0], planes[q, 1], p)
                    fx += ax
                    fy += ay
                    if ov > om:
                        om = ov
            force[i, 0] = fx
            force[i, 1] = fy
            ovl[i] = om
            if om > om_all:
                om_all = om
    for k in range(mm.shape[0]):
        iu = np.uint64(mm[k, 0])
        ju = np.uint64(mm[k, 1])
        dx = pos[ju, 0] - pos[iu, 0]
        dy = pos[ju, 1] - pos[iu, 1]
        r2 = dx * dx + dy * dy
        if r2 < dia2:
            ax, ay, ov = _contact(dx, dy, r2, vel[iu, 0] - vel[ju, 0], vel[iu, 1] - vel[ju, 1],
                                  dia, km, cn_m, gs_m)
            force[iu, 0] += ax
            force[iu, 1] += ay
            force[ju, 0] -= ax
            force[ju, 1] -= ay
            if ov > om_all:
                om_all = ov
            if track:
                ovl[iu] = max(ovl[iu], ov)
                ovl[ju] = max(ovl[ju], ov)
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
            if track:
                ovl[iu] = max(ovl[iu], ov)
    return om_all


@njit(**JIT_FLAGS)
def _split_half(nbr_start, nbr_idx, n_mobile):
    """A half list as two flat int32 pair arrays, in list order: (mobile-mobile (n_mm, 2),
    mobile-immobile (n_mw, 2)). Built once per advance call (the list changes only between
    calls)."""
    nnz = nbr_start[n_mobile]
    n_w = 0
    for k in range(nnz):
        if nbr_idx[k] >= n_mobile:
            n_w += 1
    mm = np.empty((nnz - n_w, 2), dtype=np.int32)
    mw = np.empty((n_w, 2), dtype=np.int32)
    a = 0
    b = 0
    for i in range(n_mobile):
        for k in range(nbr_start[i], nbr_start[i + 1]):
            j = nbr_idx[k]
            if j < n_mobile:
                mm[a, 0] = i
                mm[a, 1] = j
                a += 1
            else:
                mw[b, 0] = i
                mw[b, 1] = j
                b += 1
    return mm, mw


@njit(**JIT_FLAGS)
def _split_full(nbr_start, nbr_idx, n_mobile):
    """The pairs of a full list, each once, for the gather of _pair_forces results.

    Returns (pairs, pair_of, sign): pairs (n_pair, 2) int32 with i < j (j mobile or immobile),
    in list order of row i; for every entry k of the list, pair_of[k] is its pair and sign[k]
    is +1.0 in the row of the pair's first element and -1.0 in the row of the second (the force
    on j is exactly minus the force on i, so the gather reproduces the per-row computation bit
    for bit). Built once per advance call (the list changes only between calls).
    """
    nnz = nbr_start[n_mobile]
    n_pair = 0
    for i in range(n_mobile):
        for k in range(nbr_start[i], nbr_start[i + 1]):
            if nbr_idx[k] > i:
                n_pair += 1
    pairs = np.empty((n_pair, 2), dtype=np.int32)
    pair_of = np.empty(nnz, dtype=np.int32)
    sign = np.empty(nnz)
    q = 0
    for i in range(n_mobile):
        for k in range(nbr_start[i], nbr_start[i + 1]):
            j = nbr_idx[k]
            if j > i:
                pairs[q, 0] = i
                pairs[q, 1] = j
                pair_of[k] = q
                sign[k] = 1.0
                q += 1
            else:
                # the pair was numbered in row j < i, which lists i (the list is symmetric)
                for kk in range(nbr_start[j], nbr_start[j + 1]):
                    if nbr_idx[kk] == i:
                        pair_of[k] = pair_of[kk]
                sign[k] = -1.0
    return pairs, pair_of, sign


@njit(**JIT_FLAGS)
def _pair_forces(pos, vel, pairs, n_mobile, p, out):
    """Contact force on the first element of every pair and the overlap: out (n_pair, 3);
    zeros for pairs not in contact."""
    dia, dia2, km, cn_m, cn_w, gs_m, gs_w = _coefs(p)
    for q in range(pairs.shape[0]):
        iu = np.uint64(pairs[q, 0])
        j = pairs[q, 1]
        ju = np.uint64(j)
        dx = pos[ju, 0] - pos[iu, 0]
        dy = pos[ju, 1] - pos[iu, 1]
        r2 = dx * dx + dy * dy
        ax = 0.0
        ay = 0.0
        ov = 0.0
        if r2 < dia2:
            mobile = j < n_mobile
            cn = cn_m if mobile else cn_w
            gsm = gs_m if mobile else gs_w
            ax, ay, ov = _contact(dx, dy, r2, vel[iu, 0] - vel[ju, 0], vel[iu, 1] - vel[ju, 1],
                                  dia, km, cn, gsm)
        out[q, 0] = ax
        out[q, 1] = ay
        out[q, 2] = ov


@njit(parallel=True, **JIT_FLAGS)
def _pair_forces_parallel(pos, vel, pairs, n_mobile, p, out):
    # the body of _pair_forces under prange: one writer per pair
    dia, dia2, km, cn_m, cn_w, gs_m, gs_w = _coefs(p)
    for q in prange(pairs.shape[0]):
        iu = np.uint64(pairs[q, 0])
        j = pairs[q, 1]
        ju = np.uint64(j)
        dx = pos[ju, 0] - pos[iu, 0]
        dy = pos[ju, 1] - pos[iu, 1]
        r2 = dx * dx + dy * dy
        ax = 0.0
        ay = 0.0
        ov = 0.0
        if r2 < dia2:
            mobile = j < n_mobile
            cn = cn_m if mobile else cn_w
            gsm = gs_m if mobile else gs_w
            ax, ay, ov = _contact(dx, dy, r2, vel[iu, 0] - vel[ju, 0], vel[iu, 1] - vel[ju, 1],
                                  dia, km, cn, gsm)
        out[q, 0] = ax
        out[q, 1] = ay
        out[q, 2] = ov


@njit(**JIT_FLAGS)
def _gather(pos, vel, nbr_start, pair_of, sign, fp, n_mobile, planes, p, gx, gy, force, ovl):
    """Element forces from the pair forces fp, summed row by row in list order after gravity,
    drag and flat walls: the sums of _forces_full, bit for bit (one writer per row)."""
    radius = p.radius
    for i in range(n_mobile):
        vxi = vel[i, 0]
        vyi = vel[i, 1]
        fx, fy = _body_force(vxi, vyi, p, gx, gy)
        om = 0.0
        for q in range(planes.shape[0]):
            d = planes[q, 0] * pos[i, 0] + planes[q, 1] * pos[i, 1] - planes[q, 2]
            if d < radius:
                ov = radius - d
                ax, ay = _plane_force(ov, vxi, vyi, planes[q, 0], planes[q, 1], p)
                fx += ax
                fy += ay
                if ov > om:
                    om = ov
        for k in range(nbr_start[i], nbr_start[i + 1]):
            qu = np.uint64(pair_of[k])
            sg = sign[k]
            fx += sg * fp[qu, 0]
            fy += sg * fp[qu, 1]
            om = max(om, fp[qu, 2])
        force[i, 0] = fx
        force[i, 1] = fy
        ovl[i] = om


@njit(parallel=True, **JIT_FLAGS)
def _gather_parallel(pos, vel, nbr_start, pair_of, sign, fp, n_mobile, planes, p, gx, gy, force,
                     ovl):
    # the body of _gather under prange: one writer per row, fixed order
    radius = p.radius
    for i in prange(n_mobile):
        vxi = vel[i, 0]
        vyi = vel[i, 1]
        fx, fy = _body_force(vxi, vyi, p, gx, gy)
        om = 0.0
        for q in range(planes.shape[0]):
            d = planes[q, 0] * pos[i, 0] + planes[q, 1] * pos[i, 1] - planes[q, 2]
            if d < radius:
                ov = radius - d
                ax, ay = _plane_force(ov, vxi, vyi, planes[q, 0], planes[q, 1], p)
                fx += ax
                fy += ay
                if ov > om:
                    om = ov
        for k in range(nbr_start[i], nbr_start[i + 1]):
            qu = np.uint64(pair_of[k])
            sg = sign[k]
            fx += sg * fp[qu, 0]
            fy += sg * fp[qu, 1]
            om = max(om, fp[qu, 2])
        force[i, 0] = fx
        force[i, 1] = fy
        ovl[i] = om


@njit(**JIT_FLAGS)
def _forces_serial(mode, pos, vel, nbr_start, nbr_idx, n_mobile, planes, p, gx, gy, force, ovl):
    """Element forces and overlaps only, serial loops (half list or full-list gather)."""
    if mode == SERIAL_HALF:
        mm, mw = _split_half(nbr_start, nbr_idx, n_mobile)
        _forces_half(pos, vel, mm, mw, n_mobile, planes, p, gx, gy, True, force, ovl)
    else:
        _forces_full(pos, vel, nbr_start, nbr_idx, n_mobile, planes, p, gx, gy, force, ovl)


# ---- 4. grain reduction and integrator steps -----------------------------------------------------


@njit(**INLINE_FLAGS)
def _grain_load(g, grain_start, pos, com, force):
    """Net force and torque about the centre of mass on grain g."""
    fx = 0.0
    fy = 0.0
    tq = 0.0
    for i in range(grain_start[g], grain_start[g + 1]):
        fx += force[i, 0]
        fy += force[i, 1]
        tq += (pos[i, 0] - com[g, 0]) * force[i, 1] - (pos[i, 1] - com[g, 1]) * force[i, 0]
    return fx, fy, tq


@njit(**JIT_FLAGS)
def _euler_points(dt, inv_mass, force, pos, vel, com, com_vel, acc, pos_ref, limit2):
    """Euler step when every grain is a single element (grain g is element g), with the move
    checks: (number of non-finite moves, number of moves beyond the limit). No branch: LLVM can
    vectorise it."""
    n_bad = 0
    n_far = 0
    for g in range(inv_mass.shape[0]):
        x, y, vx, vy, ax, ay = _euler_point(com[g, 0], com[g, 1], com_vel[g, 0], com_vel[g, 1],
                                            force[g, 0], force[g, 1], inv_mass[g], dt)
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
        b, f = _check_move(x, y, pos_ref[g, 0], pos_ref[g, 1], limit2)
        n_bad += b
        n_far += f
    return n_bad, n_far


@njit(**JIT_FLAGS)
def _euler_all(dt, grain_start, body_offset, inv_mass, inertia, force, pos, vel, com, angle,
               com_vel, omega, acc, alpha, pos_ref, ovl, limit2):
    """Euler step of every grain + checks: (n non-finite, n beyond the limit, max overlap).

    Per-grain counts and overlap are combined after each grain (integer sums and a max: exact
    in any order), so the prange twin _euler_all_parallel has the same body."""
    n_bad = 0
    n_far = 0
    om = 0.0
    for g in range(inv_mass.shape[0]):
        s = grain_start[g]
        e = grain_start[g + 1]
        gb = 0
        gf = 0
        go = 0.0
        if e - s == 1:
            x, y, vx, vy, ax, ay = _euler_point(com[g, 0], com[g, 1], com_vel[g, 0],
                                                com_vel[g, 1], force[s, 0], force[s, 1],
                                                inv_mass[g], dt)
            com[g, 0] = x
            com[g, 1] = y
            com_vel[g, 0] = vx
            com_vel[g, 1] = vy
            acc[g, 0] = ax
            acc[g, 1] = ay
            pos[s, 0] = x
            pos[s, 1] = y
            vel[s, 0] = vx
            vel[s, 1] = vy
            gb, gf = _check_move(x, y, pos_ref[s, 0], pos_ref[s, 1], limit2)
            go = ovl[s]
        else:
            x = com[g, 0]
            y = com[g, 1]
            fx = 0.0
            fy = 0.0
            tq = 0.0
            for i in range(s, e):
                fx += force[i, 0]
                fy += force[i, 1]
                tq += (pos[i, 0] - x) * force[i, 1] - (pos[i, 1] - y) * force[i, 0]
            x, y, a, vx, vy, w, ax, ay, al = _euler_body(
                x, y, angle[g], com_vel[g, 0], com_vel[g, 1], omega[g], fx, fy, tq,
                inv_mass[g], inertia[g], dt)
            com[g, 0] = x
            com[g, 1] = y
            angle[g] = a
            com_vel[g, 0] = vx
            com_vel[g, 1] = vy
            omega[g] = w
            acc[g, 0] = ax
            acc[g, 1] = ay
            alpha[g] = al
            c = math.cos(a)
            sn = math.sin(a)
            for i in range(s, e):
                xe, ye, vxe, vye = _place_one(c, sn, body_offset[i, 0], body_offset[i, 1], x, y,
                                              vx, vy, w)
                pos[i, 0] = xe
                pos[i, 1] = ye
                vel[i, 0] = vxe
                vel[i, 1] = vye
                b, f = _check_move(xe, ye, pos_ref[i, 0], pos_ref[i, 1], limit2)
                gb += b
                gf += f
                go = max(go, ovl[i])
        n_bad += gb
        n_far += gf
        om = max(om, go)
    return n_bad, n_far, om


@njit(parallel=True, **JIT_FLAGS)
def _euler_all_parallel(dt, grain_start, body_offset, inv_mass, inertia, force, pos, vel, com,
                        angle, com_vel, omega, acc, alpha, pos_ref, ovl, limit2):
    # the body of _euler_all under prange; integer sums and a max are reductions whose result
    # does not depend on the thread count
    n_bad = 0
    n_far = 0
    om = 0.0
    for g in prange(inv_mass.shape[0]):
        s = grain_start[g]
        e = grain_start[g + 1]
        gb = 0
        gf = 0
        go = 0.0
        if e - s == 1:
            x, y, vx, vy, ax, ay = _euler_point(com[g, 0], com[g, 1], com_vel[g, 0],
                                                com_vel[g, 1], force[s, 0], force[s, 1],
                                                inv_mass[g], dt)
            com[g, 0] = x
            com[g, 1] = y
            com_vel[g, 0] = vx
            com_vel[g, 1] = vy
            acc[g, 0] = ax
            acc[g, 1] = ay
            pos[s, 0] = x
            pos[s, 1] = y
            vel[s, 0] = vx
            vel[s, 1] = vy
            gb, gf = _check_move(x, y, pos_ref[s, 0], pos_ref[s, 1], limit2)
            go = ovl[s]
        else:
            x = com[g, 0]
            y = com[g, 1]
            fx = 0.0
            fy = 0.0
            tq = 0.0
            for i in range(s, e):
                fx += force[i, 0]
                fy += force[i, 1]
                tq += (pos[i, 0] - x) * force[i, 1] - (pos[i, 1] - y) * force[i, 0]
            x, y, a, vx, vy, w, ax, ay, al = _euler_body(
                x, y, angle[g], com_vel[g, 0], com_vel[g, 1], omega[g], fx, fy, tq,
                inv_mass[g], inertia[g], dt)
            com[g, 0] = x
            com[g, 1] = y
            angle[g] = a
            com_vel[g, 0] = vx
            com_vel[g, 1] = vy
            omega[g] = w
            acc[g, 0] = ax
            acc[g, 1] = ay
            alpha[g] = al
            c = math.cos(a)
            sn = math.sin(a)
            for i in range(s, e):
                xe, ye, vxe, vye = _place_one(c, sn, body_offset[i, 0], body_offset[i, 1], x, y,
                                              vx, vy, w)
                pos[i, 0] = xe
                pos[i, 1] = ye
                vel[i, 0] = vxe
                vel[i, 1] = vye
                b, f = _check_move(xe, ye, pos_ref[i, 0], pos_ref[i, 1], limit2)
                gb += b
                gf += f
                go = max(go, ovl[i])
        n_bad += gb
        n_far += gf
        om = max(om, go)
    return n_bad, n_far, om


@njit(**JIT_FLAGS)
def _drift_all(dt, grain_start, body_offset, pos, vel, com, angle, com_vel, omega, acc, alpha,
               pos_ref, limit2):
    """Velocity Verlet first half of every grain, with the move checks.

    V_half = V + dt/2 a is stored in com_vel/omega, x += dt V_half, and the predicted velocity
    V_half + dt/2 a goes into the element velocities, which the velocity-dependent forces use.
    Returns (number of non-finite moves, number of moves beyond the limit).
    """
    h = 0.5 * dt
    n_bad = 0
    n_far = 0
    for g in range(com.shape[0]):
        s = grain_start[g]
        e = grain_start[g + 1]
        x, y, vx, vy, w = _drift(com[g, 0], com[g, 1], com_vel[g, 0], com_vel[g, 1], omega[g],
                                 acc[g, 0], acc[g, 1], alpha[g], dt)
        com[g, 0] = x
        com[g, 1] = y
        com_vel[g, 0] = vx
        com_vel[g, 1] = vy
        omega[g] = w
        pvx = vx + h * acc[g, 0]
        pvy = vy + h * acc[g, 1]
        if e - s == 1:
            pos[s, 0] = x
            pos[s, 1] = y
            vel[s, 0] = pvx
            vel[s, 1] = pvy
            b, f = _check_move(x, y, pos_ref[s, 0], pos_ref[s, 1], limit2)
            n_bad += b
            n_far += f
        else:
            a = angle[g] + dt * w
            angle[g] = a
            pw = w + h * alpha[g]
            c = math.cos(a)
            sn = math.sin(a)
            for i in range(s, e):
                xe, ye, vxe, vye = _place_one(c, sn, body_offset[i, 0], body_offset[i, 1], x, y,
                                              pvx, pvy, pw)
                pos[i, 0] = xe
                pos[i, 1] = ye
                vel[i, 0] = vxe
                vel[i, 1] = vye
                b, f = _check_move(xe, ye, pos_ref[i, 0], pos_ref[i, 1], limit2)
                n_bad += b
                n_far += f
    return n_bad, n_far


@njit(**JIT_FLAGS)
def _kick_all(dt, grain_start, body_offset, inv_mass, inertia, force, pos, vel, com, angle,
              com_vel, omega, acc, alpha, ovl):
    """Velocity Verlet second half of every grain, a = F/M, V = V_half + dt/2 a; returns the
    largest overlap."""
    h = 0.5 * dt
    for g in range(inv_mass.shape[0]):
        s = grain_start[g]
        e = grain_start[g + 1]
        inv_m = inv_mass[g]
        if e - s == 1:
            ax = force[s, 0] * inv_m
            ay = force[s, 1] * inv_m
            vx = com_vel[g, 0] + h * ax
            vy = com_vel[g, 1] + h * ay
            acc[g, 0] = ax
            acc[g, 1] = ay
            com_vel[g, 0] = vx
            com_vel[g, 1] = vy
            vel[s, 0] = vx
            vel[s, 1] = vy
        else:
            x = com[g, 0]
            y = com[g, 1]
            fx = 0.0
            fy = 0.0
            tq = 0.0
            for i in range(s, e):
                fx += force[i, 0]
                fy += force[i, 1]
                tq += (pos[i, 0] - x) * force[i, 1] - (pos[i, 1] - y) * force[i, 0]
            ax = fx * inv_m
            ay = fy * inv_m
            al = tq / inertia[g]
            vx = com_vel[g, 0] + h * ax
            vy = com_vel[g, 1] + h * ay
            w = omega[g] + h * al
            acc[g, 0] = ax
            acc[g, 1] = ay
            alpha[g] = al
            com_vel[g, 0] = vx
            com_vel[g, 1] = vy
            omega[g] = w
            c = math.cos(angle[g])
            sn = math.sin(angle[g])
            for i in range(s, e):
                xe, ye, vxe, vye = _place_one(c, sn, body_offset[i, 0], body_offset[i, 1], x, y,
                                              vx, vy, w)
                pos[i, 0] = xe
                pos[i, 1] = ye
                vel[i, 0] = vxe
                vel[i, 1] = vye
    om = 0.0
    for i in range(ovl.shape[0]):
        if ovl[i] > om:
            om = ovl[i]
    return om


@njit(**JIT_FLAGS)
def _move_walls(pos, vel, pos_ref, n_mobile, dt, limit2):
    """Advance immobile elements by their velocity + move checks (protocols that move walls)."""
    n_bad = 0
    n_far = 0
    for i in range(n_mobile, pos.shape[0]):
        pos[i, 0] += dt * vel[i, 0]
        pos[i, 1] += dt * vel[i, 1]
        b, f = _check_move(pos[i, 0], pos[i, 1], pos_ref[i, 0], pos_ref[i, 1], limit2)
        n_bad += b
        n_far += f
    return n_bad, n_far


# ---- 5. entry points of the dynamics -------------------------------------------------------------


@njit(**JIT_FLAGS)
def advance(pos, vel, force, ovl, com, angle, com_vel, omega, acc, alpha,
            grain_start, body_offset, mass, inertia, nbr_start, nbr_idx, pos_ref, planes,
            p, gravity_angle, gravity_rate, move_walls, n_steps, integrator, mode, skin,
            start_phase, threaded):
    """Advance the system up to n_steps steps, stopping early when Python must act.

    Args:
        pos, vel: (n_elem, 2) element centres [length] and velocities [length/time].
        force: (n_mobile, 2) work array, the last element forces [force].
        ovl: (n_mobile,) work array: largest overlap of each element at the last force call
            (full-list modes; the half-list Euler step tracks only the overall maximum).
        com, angle, com_vel, omega, acc, alpha, mass, inertia: grain arrays (see State).
        grain_start: (n_grain + 1,) CSR offsets; body_offset: (n_mobile, 2) [length].
        nbr_start, nbr_idx: neighbour list built at pos_ref (neighbors.build_neighbors).
        pos_ref: (n_elem, 2) positions when the list was built [length].
        planes: (n_plane, 3) flat walls.
        p: params.KernelParams.
        gravity_angle: theta at the start [rad]; gravity_rate: d theta/dt [rad/time].
        move_walls: advance immobile elements by their velocity (only protocols that move walls).
        n_steps: most steps to take.
        integrator: EULER or VERLET; mode: SERIAL_FULL, SERIAL_HALF or PARALLEL_FULL.
        skin: neighbour skin [length]; a rebuild is asked for when an element moved skin/2.
        start_phase: 1 to resume a Verlet step whose drift was done before a rebuild, else 0.
        threaded: True with mode PARALLEL_FULL, else None: the specialisation Numba compiles
            for None has no prange loop (``threaded is not None`` is decided at compile time),
            so a serial run never compiles the prange twins (a third of this function's
            compile).

    Returns:
        (status, steps_done, gravity_angle, max_overlap, phase): status OK, REBUILD (list
        stale; rebuild and call again with start_phase = phase), NONFINITE or OVERLAP
        (max_overlap beyond p.overlap_max).
    """
    n_mobile = body_offset.shape[0]
    limit2 = 0.25 * skin * skin
    dt = p.dt
    g = p.gravity
    theta = gravity_angle
    half = mode == SERIAL_HALF
    parallel = mode == PARALLEL_FULL
    inv_mass = 1.0 / mass
    if half:
        mm, mw = _split_half(nbr_start, nbr_idx, n_mobile)
        pairs = np.zeros((0, 2), dtype=np.int32)
        pair_of = np.zeros(0, dtype=np.int32)
        sign = np.zeros(0)
    else:
        mm = np.zeros((0, 2), dtype=np.int32)
        mw = mm
        pairs, pair_of, sign = _split_full(nbr_start, nbr_idx, n_mobile)
    fp = np.empty((pairs.shape[0], 3))
    points = mass.shape[0] == n_mobile  # every grain a single element
    om = 0.0
    phase = start_phase
    for step in range(n_steps):
        gx = g * math.sin(theta)
        gy = -g * math.cos(theta)
        if integrator == EULER:
            if half and points:
                om_step = _forces_half(pos, vel, mm, mw, n_mobile, planes, p, gx, gy,
                                       False, force, ovl)
                n_bad, n_far = _euler_points(dt, inv_mass, force, pos, vel, com, com_vel, acc,
                                             pos_ref, limit2)
            elif half:
                om_step = _forces_half(pos, vel, mm, mw, n_mobile, planes, p, gx, gy,
                                       False, force, ovl)
                n_bad, n_far, _ = _euler_all(
                    dt, grain_start, body_offset, inv_mass, inertia, force, pos, vel, com, angle,
                    com_vel, omega, acc, alpha, pos_ref, ovl, limit2)
            elif parallel and threaded is not None:
                _pair_forces_parallel(pos, vel, pairs, n_mobile, p, fp)
                _gather_parallel(pos, vel, nbr_start, pair_of, sign, fp, n_mobile, planes, p, gx,
                                 gy, force, ovl)
                n_bad, n_far, om_step = _euler_all_parallel(
                    dt, grain_start, body_offset, inv_mass, inertia, force, pos, vel, com, angle,
                    com_vel, omega, acc, alpha, pos_ref, ovl, limit2)
            else:
                _pair_forces(pos, vel, pairs, n_mobile, p, fp)
                _gather(pos, vel, nbr_start, pair_of, sign, fp, n_mobile, planes, p, gx, gy,
                        force, ovl)
                n_bad, n_far, om_step = _euler_all(
                    dt, grain_start, body_offset, inv_mass, inertia, force, pos, vel, com, angle,
                    com_vel, omega, acc, alpha, pos_ref, ovl, limit2)
            if move_walls:
                w_bad, w_far = _move_walls(pos, vel, pos_ref, n_mobile, dt, limit2)
                n_bad += w_bad
                n_far += w_far
            theta += gravity_rate * dt
            om = max(om, om_step)
            if n_bad > 0:
                return NONFINITE, step + 1, theta, om, 0
            if om_step > p.overlap_max:
                return OVERLAP, step + 1, theta, om, 0
            if n_far > 0:
                return REBUILD, step + 1, theta, om, 0
        else:
            if phase == 0:
                n_bad, n_far = _drift_all(dt, grain_start, body_offset, pos, vel, com, angle,
                                          com_vel, omega, acc, alpha, pos_ref, limit2)
                if move_walls:
                    w_bad, w_far = _move_walls(pos, vel, pos_ref, n_mobile, dt, limit2)
                    n_bad += w_bad
                    n_far += w_far
                if n_bad > 0:
                    return NONFINITE, step, theta, om, 0
                if n_far > 0:
                    # the drift is done; the caller rebuilds and resumes at the force stage
                    return REBUILD, step, theta, om, 1
            phase = 0
            if half:
                _forces_half(pos, vel, mm, mw, n_mobile, planes, p, gx, gy, True, force,
                             ovl)
            elif parallel and threaded is not None:
                _pair_forces_parallel(pos, vel, pairs, n_mobile, p, fp)
                _gather_parallel(pos, vel, nbr_start, pair_of, sign, fp, n_mobile, planes, p, gx,
                                 gy, force, ovl)
            else:
                _pair_forces(pos, vel, pairs, n_mobile, p, fp)
                _gather(pos, vel, nbr_start, pair_of, sign, fp, n_mobile, planes, p, gx, gy,
                        force, ovl)
            om_step = _kick_all(dt, grain_start, body_offset, inv_mass, inertia, force, pos,
                                vel, com, angle, com_vel, omega, acc, alpha, ovl)
            theta += gravity_rate * dt
            om = max(om, om_step)
            if om_step > p.overlap_max:
                return OVERLAP, step + 1, theta, om, 0
    return OK, n_steps, theta, om, 0


@njit(**JIT_FLAGS)
def compute_forces(pos, vel, nbr_start, nbr_idx, n_mobile, planes, p, gravity_angle, mode,
                   out_force, out_ovl):
    """Element forces at the given positions and velocities (tests, Verlet start-up).

    Args: as for ``advance``; out_force: (n_mobile, 2), out_ovl: (n_mobile,).

    The parallel mode is served by the serial gather, which gives the same bits (one writer per
    row, same order). Only ``advance`` reaches the prange loop: a second cached entry point
    calling the parallel function segfaulted when loaded from the cache first (numba #8578
    pattern; tests/engine/test_cache_bug.py).
    """
    gx = p.gravity * math.sin(gravity_angle)
    gy = -p.gravity * math.cos(gravity_angle)
    _forces_serial(mode, pos, vel, nbr_start, nbr_idx, n_mobile, planes, p, gx, gy, out_force,
                   out_ovl)


@njit(**JIT_FLAGS)
def grain_loads(grain_start, pos, com, force, out_load):
    """Net force and torque per grain: out_load (n_grain, 3) = (F_x, F_y, torque)."""
    for g in range(grain_start.shape[0] - 1):
        fx, fy, tq = _grain_load(g, grain_start, pos, com, force)
        out_load[g, 0] = fx
        out_load[g, 1] = fy
        out_load[g, 2] = tq


@njit(**JIT_FLAGS)
def energies(pos, com, com_vel, omega, mass, inertia, nbr_start, nbr_idx, n_mobile, planes, p,
             gravity_angle, half):
    """(kinetic, elastic, gravitational) energy [mass length^2/time^2].

    The gravitational energy is -m g (g_hat . x) summed over grains, in the current gravity
    direction. ``half`` says whether the list holds each mobile pair once.
    """
    ke = 0.0
    for g in range(mass.shape[0]):
        ke += 0.5 * mass[g] * (com_vel[g, 0] ** 2 + com_vel[g, 1] ** 2)
        ke += 0.5 * inertia[g] * omega[g] ** 2
    gx = math.sin(gravity_angle)
    gy = -math.cos(gravity_angle)
    ug = 0.0
    for g in range(mass.shape[0]):
        ug -= mass[g] * p.gravity * (gx * com[g, 0] + gy * com[g, 1])
    ue = 0.0
    dia = 2.0 * p.radius
    kk = p.k_g * p.mass
    for i in range(n_mobile):
        for k in range(nbr_start[i], nbr_start[i + 1]):
            j = nbr_idx[k]
            dx = pos[j, 0] - pos[i, 0]
            dy = pos[j, 1] - pos[i, 1]
            r2 = dx * dx + dy * dy
            if r2 < dia * dia:
                ov = dia - math.sqrt(r2)
                w = 1.0 if (half or j >= n_mobile) else 0.5
                ue += w * 0.5 * kk * ov * ov
        for q in range(planes.shape[0]):
            d = planes[q, 0] * pos[i, 0] + planes[q, 1] * pos[i, 1] - planes[q, 2]
            if d < p.radius:
                ue += 0.5 * kk * (p.radius - d) ** 2
    return ke, ue, ug


# ---- 6. overdamped dynamics ----------------------------------------------------------------------
# RunParams.dynamics = 'overdamped' drops inertia. Every force of SPEC §1 is affine in the mobile
# velocities, F(x, v) = F(x, 0) + D(x) v, D the (negative) damping of contacts, flat walls and the
# plate drag; without m dv/dt each grain is in force balance, F(x, v) = 0, i.e. a linear system
# for the grain velocities u = (V, omega):
#     A u = b,   A = -J^T D J (symmetric; positive definite when eta > 0),   b = J^T F(x, 0),
# J the rigid-body map of grain velocities to element velocities (walls keep their own velocity
# in F(x, 0)). It is solved every step by conjugate gradients with a Jacobi preconditioner, A
# applied matrix-free (a force pass with k_g = g = 0, reduced onto the grains), warm-started from
# the last velocities; positions then advance by explicit Euler, x += dt u. Two free elements
# pressed to overlap delta relax as d delta/dt = -2 k_g delta / (eta + 2 gamma) (m_d = m).
# Serial only (a parallel run uses the full-list gather on one thread).

OD_TOL = 1e-10  # CG stops when |b - A u| <= OD_TOL |b|
OD_MAX_ITER = 1000


@njit(**INLINE_FLAGS)
def _od_diag_terms(dx, dy, nx, ny, a, b):
    """Diagonal of d^T (a n n^T + b t t^T) d for the (V_x, V_y, omega) of one element's grain,
    d = (dx, dy) the element's offset from the grain centre, t = (-n_y, n_x)."""
    dn = dx * ny - dy * nx  # d x n
    dtt = dx * nx + dy * ny  # d x t
    return a * nx * nx + b * ny * ny, a * ny * ny + b * nx * nx, a * dn * dn + b * dtt * dtt


@njit(**JIT_FLAGS)
def _od_diagonal(pos, com, grain_start, grain_of, nbr_start, nbr_idx, half, n_mobile, planes, p,
                 diag, inv_diag):
    """Inverse of A's diagonal per grain into inv_diag, (n_grain, 3) (0 for the rotation of
    one-element grains, which carry none); diag is a work array of the same shape."""
    dia2 = 4.0 * p.radius * p.radius
    md_m = 0.5 * p.mass if p.reduced_mass > 0.0 else p.mass
    md_w = p.mass
    n_grain = grain_start.shape[0] - 1
    diag[:, :] = 0.0
    for g in range(n_grain):
        for i in range(grain_start[g], grain_start[g + 1]):
            dx = pos[i, 0] - com[g, 0]
            dy = pos[i, 1] - com[g, 1]
            diag[g, 0] += p.eta * p.mass
            diag[g, 1] += p.eta * p.mass
            diag[g, 2] += p.eta * p.mass * (dx * dx + dy * dy)
    for i in range(n_mobile):
        gi = grain_of[i]
        xi = pos[i, 0]
        yi = pos[i, 1]
        for k in range(nbr_start[i], nbr_start[i + 1]):
            j = nbr_idx[k]
            rx = pos[j, 0] - xi
            ry = pos[j, 1] - yi
            r2 = rx * rx + ry * ry
            if r2 < dia2:
                inv = 1.0 / math.sqrt(r2)
                nx = rx * inv
                ny = ry * inv
                mobile = j < n_mobile
                md = md_m if mobile else md_w
                tx, ty, tw = _od_diag_terms(xi - com[gi, 0], yi - com[gi, 1], nx, ny,
                                            p.gamma * md, p.gamma_s * md)
                diag[gi, 0] += tx
                diag[gi, 1] += ty
                diag[gi, 2] += tw
                if half and mobile:  # the half list holds the pair once: j's share here
                    gj = grain_of[j]
                    tx, ty, tw = _od_diag_terms(pos[j, 0] - com[gj, 0], pos[j, 1] - com[gj, 1],
                                                nx, ny, p.gamma * md, p.gamma_s * md)
                    diag[gj, 0] += tx
                    diag[gj, 1] += ty
                    diag[gj, 2] += tw
        for q in range(planes.shape[0]):
            d = planes[q, 0] * xi + planes[q, 1] * yi - planes[q, 2]
            if d < p.radius:
                tx, ty, tw = _od_diag_terms(xi - com[gi, 0], yi - com[gi, 1], planes[q, 0],
                                            planes[q, 1], p.gamma * p.mass, p.gamma_s * p.mass)
                diag[gi, 0] += tx
                diag[gi, 1] += ty
                diag[gi, 2] += tw
    for g in range(n_grain):
        for c in range(3):
            inv_diag[g, c] = 1.0 / diag[g, c] if diag[g, c] > 0.0 else 0.0


@njit(**JIT_FLAGS)
def _od_forces(pos, vel, mm, mw, nbr_start, nbr_idx, half, n_mobile, planes, p, gx, gy, force,
               ovl):
    """Element forces (half list or full-list gather); returns the largest overlap."""
    if half:
        return _forces_half(pos, vel, mm, mw, n_mobile, planes, p, gx, gy, False, force, ovl)
    _forces_full(pos, vel, nbr_start, nbr_idx, n_mobile, planes, p, gx, gy, force, ovl)
    om = 0.0
    for i in range(n_mobile):
        if ovl[i] > om:
            om = ovl[i]
    return om


@njit(**JIT_FLAGS)
def _od_apply(u, pos, com, grain_start, wv, mm, mw, nbr_start, nbr_idx, half, n_mobile, planes,
              pd, force, ovl, out):
    """out = A u: element velocities J u into wv (walls stay 0), the damping-only force pass
    with pd (k_g = g = 0), reduced onto the grains with the sign flipped."""
    for g in range(grain_start.shape[0] - 1):
        for i in range(grain_start[g], grain_start[g + 1]):
            dx = pos[i, 0] - com[g, 0]
            dy = pos[i, 1] - com[g, 1]
            wv[i, 0] = u[g, 0] - u[g, 2] * dy
            wv[i, 1] = u[g, 1] + u[g, 2] * dx
    _od_forces(pos, wv, mm, mw, nbr_start, nbr_idx, half, n_mobile, planes, pd, 0.0, 0.0, force,
               ovl)
    for g in range(grain_start.shape[0] - 1):
        fx, fy, tq = _grain_load(g, grain_start, pos, com, force)
        out[g, 0] = -fx
        out[g, 1] = -fy
        out[g, 2] = -tq


@njit(**INLINE_FLAGS)
def _od_dot(a, b):
    s = 0.0
    for g in range(a.shape[0]):
        s += a[g, 0] * b[g, 0] + a[g, 1] * b[g, 1] + a[g, 2] * b[g, 2]
    return s


@njit(**JIT_FLAGS)
def _od_solve(u, b, inv_diag, pos, com, grain_start, wv, mm, mw, nbr_start, nbr_idx, half,
              n_mobile, planes, pd, force, ovl, r, z, s, a_s):
    """Preconditioned conjugate gradients for A u = b, u the start on entry and the solution on
    exit. Returns the iterations taken, or -1 without convergence in OD_MAX_ITER."""
    b_norm = math.sqrt(_od_dot(b, b))
    if b_norm == 0.0:
        u[:, :] = 0.0
        return 0
    _od_apply(u, pos, com, grain_start, wv, mm, mw, nbr_start, nbr_idx, half, n_mobile, planes,
              pd, force, ovl, a_s)
    for g in range(u.shape[0]):
        for c in range(3):
            r[g, c] = b[g, c] - a_s[g, c]
            z[g, c] = inv_diag[g, c] * r[g, c]
            s[g, c] = z[g, c]
    rz = _od_dot(r, z)
    for it in range(OD_MAX_ITER):
        if not math.sqrt(_od_dot(r, r)) > OD_TOL * b_norm:
            return it
        _od_apply(s, pos, com, grain_start, wv, mm, mw, nbr_start, nbr_idx, half, n_mobile,
                  planes, pd, force, ovl, a_s)
        alpha = rz / _od_dot(s, a_s)
        for g in range(u.shape[0]):
            for c in range(3):
                u[g, c] += alpha * s[g, c]
                r[g, c] -= alpha * a_s[g, c]
                z[g, c] = inv_diag[g, c] * r[g, c]
        rz_new = _od_dot(r, z)
        beta = rz_new / rz
        rz = rz_new
        for g in range(u.shape[0]):
            for c in range(3):
                s[g, c] = z[g, c] + beta * s[g, c]
    return -1


@njit(**JIT_FLAGS)
def advance_overdamped(pos, vel, force, ovl, com, angle, com_vel, omega, grain_start, grain_of,
                       body_offset, nbr_start, nbr_idx, pos_ref, planes, p, pd, gravity_angle,
                       gravity_rate, move_walls, n_steps, mode, skin):
    """Overdamped counterpart of ``advance`` (see the section comment above).

    Args: as for ``advance``; grain_of: (n_elem,) grain of each element; pd: p with k_g and
    gravity set to 0 (the damping-only force pass). Returns (status, steps_done, gravity_angle,
    max_overlap, cg_iterations): status OK, REBUILD, NONFINITE, OVERLAP or NOCONVERGE (CG did
    not reach OD_TOL; the step is not taken); cg_iterations summed over the steps taken.
    """
    n_mobile = body_offset.shape[0]
    n_grain = com.shape[0]
    limit2 = 0.25 * skin * skin
    dt = p.dt
    theta = gravity_angle
    half = mode == SERIAL_HALF
    if half:
        mm, mw = _split_half(nbr_start, nbr_idx, n_mobile)
    else:
        mm = np.zeros((0, 2), dtype=np.int32)
        mw = mm
    wv = np.zeros_like(vel)
    u = np.empty((n_grain, 3))
    b = np.empty((n_grain, 3))
    inv_diag = np.empty((n_grain, 3))
    diag = np.empty((n_grain, 3))
    r = np.empty((n_grain, 3))
    z = np.empty((n_grain, 3))
    s = np.empty((n_grain, 3))
    a_s = np.empty((n_grain, 3))
    for g in range(n_grain):
        u[g, 0] = com_vel[g, 0]
        u[g, 1] = com_vel[g, 1]
        u[g, 2] = omega[g]
    om = 0.0
    iters = 0
    for step in range(n_steps):
        gx = p.gravity * math.sin(theta)
        gy = -p.gravity * math.cos(theta)
        # b = J^T F(x, 0): mobile velocities zero, walls at their own
        for i in range(n_mobile):
            vel[i, 0] = 0.0
            vel[i, 1] = 0.0
        om_step = _od_forces(pos, vel, mm, mw, nbr_start, nbr_idx, half, n_mobile, planes, p,
                             gx, gy, force, ovl)
        for g in range(n_grain):
            fx, fy, tq = _grain_load(g, grain_start, pos, com, force)
            b[g, 0] = fx
            b[g, 1] = fy
            b[g, 2] = tq
        _od_diagonal(pos, com, grain_start, grain_of, nbr_start, nbr_idx, half, n_mobile, planes,
                     p, diag, inv_diag)
        it = _od_solve(u, b, inv_diag, pos, com, grain_start, wv, mm, mw, nbr_start, nbr_idx,
                       half, n_mobile, planes, pd, force, ovl, r, z, s, a_s)
        if it < 0:
            return NOCONVERGE, step, theta, om, iters
        iters += it
        n_bad = 0
        n_far = 0
        for g in range(n_grain):
            x = com[g, 0] + dt * u[g, 0]
            y = com[g, 1] + dt * u[g, 1]
            com[g, 0] = x
            com[g, 1] = y
            com_vel[g, 0] = u[g, 0]
            com_vel[g, 1] = u[g, 1]
            st = grain_start[g]
            en = grain_start[g + 1]
            if en - st == 1:
                pos[st, 0] = x
                pos[st, 1] = y
                vel[st, 0] = u[g, 0]
                vel[st, 1] = u[g, 1]
                bb, ff = _check_move(x, y, pos_ref[st, 0], pos_ref[st, 1], limit2)
                n_bad += bb
                n_far += ff
            else:
                a = angle[g] + dt * u[g, 2]
                angle[g] = a
                omega[g] = u[g, 2]
                c = math.cos(a)
                sn = math.sin(a)
                for i in range(st, en):
                    xe, ye, vxe, vye = _place_one(c, sn, body_offset[i, 0], body_offset[i, 1], x,
                                                  y, u[g, 0], u[g, 1], u[g, 2])
                    pos[i, 0] = xe
                    pos[i, 1] = ye
                    vel[i, 0] = vxe
                    vel[i, 1] = vye
                    bb, ff = _check_move(xe, ye, pos_ref[i, 0], pos_ref[i, 1], limit2)
                    n_bad += bb
                    n_far += ff
        if move_walls:
            w_bad, w_far = _move_walls(pos, vel, pos_ref, n_mobile, dt, limit2)
            n_bad += w_bad
            n_far += w_far
        theta += gravity_rate * dt
        om = max(om, om_step)
        if n_bad > 0:
            return NONFINITE, step + 1, theta, om, iters
        if om_step > p.overlap_max:
            return OVERLAP, step + 1, theta, om, iters
        if n_far > 0:
            return REBUILD, step + 1, theta, om, iters
    return OK, n_steps, theta, om, iters


# ---- 7. energy minimisation (FIRE) ---------------------------------------------------------------
# U(x, y, phi) = elastic + gravitational energy over the grains' positions and orientations
# (SPEC §3: with no tangential springs and no Coulomb cap a pile at rest is a local minimum of U;
# the damping and plate-drag forces vanish at rest). The force on a grain is -grad U: the element
# forces of the force kernel at zero velocities (every velocity-dependent term is then 0, plate
# drag and Coulomb plates included), reduced onto the grain by _grain_load; torques only for
# grains of more than one element (single elements carry no rotation, as in the dynamics).
#
# FIRE (Bitzek et al., PRL 97, 170201, 2006) in its 2.0 form (Guenole et al., Comput. Mater.
# Sci. 175, 109584, 2020), as in LAMMPS src/min_fire.cpp (written by Guenole and Bitzek):
# semi-implicit Euler of the fictitious dynamics M dV/dt = F, I domega/dt = tau; every
# iteration first takes the power P = sum F.V + tau omega (rigid bodies: HOOMD-blue's
# FIREEnergyMinimizer, after Nguyen et al., Comput. Phys. Commun. 182, 2307, 2011: translational
# plus rotational power, the velocity mixing with the translational norms for V and the
# rotational norms for omega):
#   P > 0: after n_delay such iterations in a row, dt = min(f_inc dt, dt_max), alpha *= f_alpha;
#          V += dt F/M, omega += dt tau/I, then V = (1 - alpha) V + alpha |V| F/|F| (same for
#          omega with tau);
#   P <= 0: (unless within the first n_delay iterations) alpha = alpha_start, dt = f_dec dt (not
#          below dt_min); half a step back, x -= dt V/2; V = omega = 0; forces again; then the
#          Euler step. More than max_uphill such iterations in a row: STUCK.
# Each iteration moves no element further than max_move (the step is shortened, dt is kept).
# Converged when every grain's |F| <= tol M g and every rigid grain's |tau| <= tol M g r_g.
# Serial only, in a fixed order: a second cached entry point reaching the prange loops is the
# crash pattern of tests/engine/test_cache_bug.py, and the result is the same for any thread
# count. Status OK means max_iter iterations were taken without convergence.

CONVERGED = 5
STUCK = 6


class FireParams(NamedTuple):
    """Flat float64 FIRE parameters (engine.MinimizeSettings made absolute)."""

    dt_max: float  # [time]
    dt_min: float  # [time]
    f_inc: float
    f_dec: float
    alpha_start: float
    f_alpha: float
    n_delay: float  # iterations
    max_uphill: float  # iterations with P <= 0 in a row
    tolerance: float  # residual relative to the weight (torque: weight x r_g)
    max_move: float  # [length]


@njit(**JIT_FLAGS)
def _fire_loads(pos, vel, force, ovl, com, grain_start, mm, mw, nbr_start, nbr_idx, half,
                n_mobile, planes, p, gx, gy, mass, multi, load):
    """Conservative element forces (vel is all zeros) reduced onto the grains into load
    (n_grain, 3); returns (force residual / weight, torque residual / (weight r_g), max overlap).
    """
    om = _od_forces(pos, vel, mm, mw, nbr_start, nbr_idx, half, n_mobile, planes, p, gx, gy,
                    force, ovl)
    rf = 0.0
    rt = 0.0
    for g in range(mass.shape[0]):
        fx, fy, tq = _grain_load(g, grain_start, pos, com, force)
        if not multi[g]:
            tq = 0.0
        load[g, 0] = fx
        load[g, 1] = fy
        load[g, 2] = tq
        w = mass[g] * p.gravity
        rf = max(rf, math.sqrt(fx * fx + fy * fy) / w)
        rt = max(rt, abs(tq) / (w * p.radius))
    return rf, rt, om


@njit(**JIT_FLAGS)
def _fire_loads_friction(pos, vel, force, tau, ovl, com, angle, grain_start, grain_of, fmm,
                         fmm_e, fmw, fmw_e, n_mobile, planes, p, gx, gy, mass, multi, hist,
                         plane_xi, anchor_xi, pos_prev, ang_prev, sv, sw, wz, load):
    """_fire_loads with static friction (section 8): the slip of each spring is the move since
    the last evaluation (pos - pos_prev, angle - ang_prev; h = 1), the damping velocities are
    zero, the history is committed and pos_prev, ang_prev set to the current configuration."""
    for i in range(pos.shape[0]):
        sv[i, 0] = pos[i, 0] - pos_prev[i, 0]
        sv[i, 1] = pos[i, 1] - pos_prev[i, 1]
    for g in range(angle.shape[0]):
        sw[g] = angle[g] - ang_prev[g]
    # no damping: vel is zero, and so is wz, the angular velocities the damping sees
    om = _friction_forces(pos, vel, wz, sv, sw, 1.0, False, grain_of, fmm, fmm_e, fmw, fmw_e,
                          n_mobile, planes, p, gx, gy, True, False, hist, plane_xi, anchor_xi, hist,
                          plane_xi, anchor_xi, force, tau, ovl)
    pos_prev[:] = pos
    ang_prev[:] = angle
    rf = 0.0
    rt = 0.0
    for g in range(mass.shape[0]):
        fx, fy, tq = _grain_load(g, grain_start, pos, com, force)
        for i in range(grain_start[g], grain_start[g + 1]):
            tq += tau[i]
        if not multi[g]:
            tq = 0.0
        load[g, 0] = fx
        load[g, 1] = fy
        load[g, 2] = tq
        w = mass[g] * p.gravity
        rf = max(rf, math.sqrt(fx * fx + fy * fy) / w)
        rt = max(rt, abs(tq) / (w * p.radius))
    return rf, rt, om


@njit(**JIT_FLAGS)
def _fire_eval(pos, vel, force, tau, ovl, com, angle, grain_start, grain_of, mm, mw,
               fmm, fmm_e, fmw, fmw_e, nbr_start, nbr_idx, half, n_mobile, planes, p, gx, gy,
               mass, multi, hist, plane_xi, anchor_xi, pos_prev, ang_prev, sv, sw, wz, load):
    """One force evaluation of FIRE, frictionless (_fire_loads; hist None) or with friction.
    ``hist is None`` is decided when Numba compiles (a None argument prunes the branch), so
    the frictionless minimiser never compiles the frictional loads."""
    if hist is not None:
        return _fire_loads_friction(pos, vel, force, tau, ovl, com, angle, grain_start,
                                    grain_of, fmm, fmm_e, fmw, fmw_e, n_mobile, planes, p, gx,
                                    gy, mass, multi, hist, plane_xi, anchor_xi, pos_prev,
                                    ang_prev, sv, sw, wz, load)
    return _fire_loads(pos, vel, force, ovl, com, grain_start, mm, mw, nbr_start, nbr_idx, half,
                       n_mobile, planes, p, gx, gy, mass, multi, load)


@njit(**JIT_FLAGS)
def _fire_place(pos, com, angle, grain_start, body_offset, pos_ref, limit2):
    """Element centres from the grain positions and angles, with the move checks:
    (number of non-finite moves, number of moves beyond the limit)."""
    n_bad = 0
    n_far = 0
    for g in range(com.shape[0]):
        s = grain_start[g]
        e = grain_start[g + 1]
        x = com[g, 0]
        y = com[g, 1]
        if e - s == 1:
            pos[s, 0] = x
            pos[s, 1] = y
            b, f = _check_move(x, y, pos_ref[s, 0], pos_ref[s, 1], limit2)
            n_bad += b
            n_far += f
        else:
            c = math.cos(angle[g])
            sn = math.sin(angle[g])
            for i in range(s, e):
                xe, ye, _vx, _vy = _place_one(c, sn, body_offset[i, 0], body_offset[i, 1], x, y,
                                              0.0, 0.0, 0.0)
                pos[i, 0] = xe
                pos[i, 1] = ye
                b, f = _check_move(xe, ye, pos_ref[i, 0], pos_ref[i, 1], limit2)
                n_bad += b
                n_far += f
    return n_bad, n_far


@njit(**JIT_FLAGS)
def minimize_fire(pos, vel, force, ovl, com, angle, com_vel, omega, grain_start, body_offset,
                  mass, inertia, nbr_start, nbr_idx, pos_ref, planes, p, fp, gravity_angle, mode,
                  skin, max_iter, fire_state, fire_counts, out, grain_of, hist, plane_xi,
                  anchor_xi, pos_prev, ang_prev):
    """Up to max_iter FIRE iterations toward a local minimum of U (see the section comment).

    Args:
        pos: (n_elem, 2) element centres [length], moved with the grains.
        vel: (n_elem, 2) all zeros (the forces are then -grad U).
        force, ovl: (n_mobile, 2), (n_mobile,) work arrays.
        com, angle: grain positions [length] and orientations [rad], changed in place.
        com_vel, omega: the FIRE velocities [length/time], [rad/time], kept between calls.
        grain_start, body_offset, mass, inertia: as for ``advance``.
        nbr_start, nbr_idx, pos_ref: neighbour list built at pos_ref.
        planes, p: flat walls and params.KernelParams.
        fp: FireParams.
        gravity_angle: theta [rad]; mode: SERIAL_HALF uses the half list, any other mode the
            full-list gather (serial; the same sums in the same order).
        skin: a rebuild is asked for when an element moved skin/2 from pos_ref [length].
        max_iter: most iterations to take.
        fire_state: (2,) float64 [dt, alpha], kept between calls.
        fire_counts: (4,) int64 [P > 0 in a row, P <= 0 in a row, iterations since the start,
            1 if the Euler step of a velocity reset is pending (a rebuild came between)].
        out: (3,) float64, filled with (force residual, torque residual, max overlap) at the
            last force evaluation.
        grain_of: (n_elem,) grain of each element (-1: wall).
        hist, plane_xi, anchor_xi: static friction's history (section 8; list-aligned,
            (n_mobile, n_plane), (n_mobile, 2) [length]), updated in place; hist None when
            neither p.mu > 0 nor p.stick (then plane_xi and anchor_xi are left alone): a
            specialisation without the frictional loads, compiled only when used.
        pos_prev, ang_prev: (n_elem, 2), (n_grain,) the configuration of the last force
            evaluation, whose move is each spring's slip (friction only), kept between calls.

    Returns:
        (status, iterations, force_evaluations): status CONVERGED, OK (max_iter taken), REBUILD
        (rebuild the list and call again), STUCK, NONFINITE or OVERLAP.
    """
    n_mobile = body_offset.shape[0]
    n_grain = com.shape[0]
    limit2 = 0.25 * skin * skin
    half = mode == SERIAL_HALF
    if half:
        mm, mw = _split_half(nbr_start, nbr_idx, n_mobile)
    else:
        mm = np.zeros((0, 2), dtype=np.int32)
        mw = mm
    gx = p.gravity * math.sin(gravity_angle)
    gy = -p.gravity * math.cos(gravity_angle)
    friction = hist is not None
    if hist is not None:
        fmm, fmm_e, fmw, fmw_e = upper_pairs(nbr_start, nbr_idx, n_mobile, half)
    else:
        fmm = np.zeros((0, 2), dtype=np.int32)
        fmm_e = np.zeros(0, dtype=np.int64)
        fmw = fmm
        fmw_e = fmm_e
    tau = np.zeros(n_mobile)
    sv = np.zeros((pos.shape[0], 2) if friction else (0, 2))
    sw = np.zeros(n_grain if friction else 0)
    wz = np.zeros(n_grain if friction else 0)
    multi = np.empty(n_grain, dtype=np.bool_)
    reach = np.zeros(n_grain)
    for g in range(n_grain):
        multi[g] = grain_start[g + 1] - grain_start[g] > 1 or p.rolling > 0.0
        for i in range(grain_start[g], grain_start[g + 1]):
            d = math.sqrt(body_offset[i, 0] ** 2 + body_offset[i, 1] ** 2)
            reach[g] = max(reach[g], d)
    load = np.empty((n_grain, 3))
    dt = fire_state[0]
    alpha = fire_state[1]
    n_pos = fire_counts[0]
    n_neg = fire_counts[1]
    n_total = fire_counts[2]
    pending = fire_counts[3]
    rf, rt, om = _fire_eval(pos, vel, force, tau, ovl, com, angle, grain_start,
                            grain_of, mm, mw, fmm, fmm_e, fmw, fmw_e, nbr_start, nbr_idx, half,
                            n_mobile, planes, p, gx, gy, mass, multi, hist, plane_xi, anchor_xi,
                            pos_prev, ang_prev, sv, sw, wz, load)
    evals = 1
    status = OK
    done = 0
    if rf <= fp.tolerance and rt <= fp.tolerance and pending == 0:
        status = CONVERGED
    while status == OK and done < max_iter:
        mix = False
        if pending == 0:
            power = 0.0
            for g in range(n_grain):
                power += load[g, 0] * com_vel[g, 0] + load[g, 1] * com_vel[g, 1]
                power += load[g, 2] * omega[g]
            if power > 0.0:
                n_pos += 1
                n_neg = 0
                if n_pos > fp.n_delay:
                    dt = min(dt * fp.f_inc, fp.dt_max)
                    alpha *= fp.f_alpha
                mix = True
            else:
                n_pos = 0
                n_neg += 1
                if n_neg > fp.max_uphill:
                    status = STUCK
                    break
                if n_total >= fp.n_delay:
                    alpha = fp.alpha_start
                    if dt * fp.f_dec >= fp.dt_min:
                        dt *= fp.f_dec
                # half a step back (the uphill move overshot), then restart from rest
                for g in range(n_grain):
                    com[g, 0] -= 0.5 * dt * com_vel[g, 0]
                    com[g, 1] -= 0.5 * dt * com_vel[g, 1]
                    angle[g] -= 0.5 * dt * omega[g]
                    com_vel[g, 0] = 0.0
                    com_vel[g, 1] = 0.0
                    omega[g] = 0.0
                n_bad, n_far = _fire_place(pos, com, angle, grain_start, body_offset, pos_ref,
                                           limit2)
                if n_bad > 0:
                    status = NONFINITE
                    break
                if n_far > 0:
                    pending = 1
                    status = REBUILD
                    break
                rf, rt, om = _fire_eval(pos, vel, force, tau, ovl, com, angle,
                                        grain_start, grain_of, mm, mw, fmm, fmm_e, fmw, fmw_e,
                                        nbr_start, nbr_idx, half, n_mobile, planes, p, gx, gy,
                                        mass, multi, hist, plane_xi, anchor_xi, pos_prev,
                                        ang_prev, sv, sw, wz, load)
                evals += 1
        pending = 0
        # semi-implicit Euler of the fictitious dynamics, then FIRE's velocity mixing
        vv = 0.0
        ff = 0.0
        ww = 0.0
        tt = 0.0
        for g in range(n_grain):
            com_vel[g, 0] += dt * load[g, 0] / mass[g]
            com_vel[g, 1] += dt * load[g, 1] / mass[g]
            if multi[g]:
                omega[g] += dt * load[g, 2] / inertia[g]
            vv += com_vel[g, 0] ** 2 + com_vel[g, 1] ** 2
            ff += load[g, 0] ** 2 + load[g, 1] ** 2
            ww += omega[g] ** 2
            tt += load[g, 2] ** 2
        if mix:
            cv = alpha * math.sqrt(vv / ff) if ff > 0.0 else 0.0
            cw = alpha * math.sqrt(ww / tt) if tt > 0.0 else 0.0
            for g in range(n_grain):
                com_vel[g, 0] = (1.0 - alpha) * com_vel[g, 0] + cv * load[g, 0]
                com_vel[g, 1] = (1.0 - alpha) * com_vel[g, 1] + cv * load[g, 1]
                omega[g] = (1.0 - alpha) * omega[g] + cw * load[g, 2]
        vmax = 0.0
        for g in range(n_grain):
            sp = math.sqrt(com_vel[g, 0] ** 2 + com_vel[g, 1] ** 2) + abs(omega[g]) * reach[g]
            vmax = max(vmax, sp)
        dtv = dt
        if dtv * vmax > fp.max_move:
            dtv = fp.max_move / vmax
        for g in range(n_grain):
            com[g, 0] += dtv * com_vel[g, 0]
            com[g, 1] += dtv * com_vel[g, 1]
            angle[g] += dtv * omega[g]
        n_total += 1
        done += 1
        n_bad, n_far = _fire_place(pos, com, angle, grain_start, body_offset, pos_ref, limit2)
        if n_bad > 0:
            status = NONFINITE
            break
        if n_far > 0:
            status = REBUILD
            break
        rf, rt, om = _fire_eval(pos, vel, force, tau, ovl, com, angle, grain_start,
                                grain_of, mm, mw, fmm, fmm_e, fmw, fmw_e, nbr_start, nbr_idx,
                                half, n_mobile, planes, p, gx, gy, mass, multi, hist, plane_xi,
                                anchor_xi, pos_prev, ang_prev, sv, sw, wz, load)
        evals += 1
        if om > p.overlap_max:
            status = OVERLAP
            break
        if rf <= fp.tolerance and rt <= fp.tolerance:
            status = CONVERGED
    fire_state[0] = dt
    fire_state[1] = alpha
    fire_counts[0] = n_pos
    fire_counts[1] = n_neg
    fire_counts[2] = n_total
    fire_counts[3] = pending
    out[0] = rf
    out[1] = rt
    out[2] = om
    return status, done, evals


# ---- 8. static friction: tangential history (Cundall-Strack) -------------------------------------
# ContactParams.mu > 0 or stick plates (KernelParams.mu, .stick). The paper's forces stay as they
# are (elastic, normal damping, viscous shear gamma_s at the element centres, plate drag); added:
#   - per contact, a tangential spring on the slip xi of the contact points (the standard
#     Cundall-Strack update, LAMMPS pair gran/hooke/history):
#         xi += h v_t,  v_t = (v_i - v_j).t + r_g (w_i + w_j),  t = (-n_y, n_x), n from i to j,
#         f_t = -(k_t m xi + gamma_t m_d v_t),  and if |f_t| > mu |F_n|:  f_t scaled to
#         mu |F_n| and xi = -(f_t + gamma_t m_d v_t) / (k_t m)  (the spring slid),
#     F_n = k_g m overlap + gamma m_d (v_i - v_j).n the normal force; f_t t acts at the contact
#     point, r_g from each centre (LAMMPS's lever arm), so both elements also get the torque
#     r_g f_t. xi is a scalar: in 2D the spring lies along t, and with t_ji = -t_ij the slip and
#     xi are the same seen from either element, so a pair needs one value. A contact that opens
#     forgets it (xi = 0);
#   - against each flat wall, the same spring (n the wall's inward normal N, t = (-N_y, N_x),
#     v_t = v_i.t - r_g w_i, torque -r_g f_t);
#   - stick plates: an anchor per mobile element, xi_p += h v_i (a 2-vector), force -k_t m xi_p
#     capped at mu_p m g in magnitude (then xi_p = -F / (k_t m)); the plate drag -eta m v stays.
# The slip increment is h times a "slip velocity" given apart from the velocities that damp: the
# dynamics passes vel, omega and h = dt (x_{n+1} - x_n = dt v_{n+1} in semi-implicit Euler, so
# xi is the contact points' relative displacement); the energy minimisation passes the
# displacements since its last force evaluation with h = 1 and zero velocities (no damping).
# History lives in an array aligned with the neighbour list (one value per entry; only entries
# with j > i are used, so a full list and a half list hold it alike); Simulation moves it across
# rebuilds and spatial sorting (``history_to_list``, ``history_from_list``). Serial, in list order:
# the result does not depend on the thread count. The frictional dynamics integrates by
# semi-implicit Euler (params.check_dynamics refuses the others); single elements rotate only
# with KernelParams.rolling.


@njit(**INLINE_FLAGS)
def _cs_spring(xi, vt, ktm, ct, cap):
    """Cundall-Strack spring: (xi, f_t) after capping |f_t| = |k_t m xi + c v_t| at ``cap``."""
    f = -(ktm * xi + ct * vt)
    af = abs(f)
    if af > cap:
        f = f * (cap / af)
        xi = -(f + ct * vt) / ktm
    return xi, f


@njit(**JIT_FLAGS)
def upper_pairs(nbr_start, nbr_idx, n_mobile, half):
    """Each pair of the list once, in list order, as two flat sequences with the list entry of
    each: (mobile-mobile (n_mm, 2) int32, their entries (n_mm,) int64, mobile-immobile (n_mw, 2),
    their entries). A half list holds every pair once (whichever row it is in); of a full list,
    the entries of row i with j > i (a wall's index is above every mobile one)."""
    n_mm = 0
    n_mw = 0
    for i in range(n_mobile):
        for k in range(nbr_start[i], nbr_start[i + 1]):
            j = nbr_idx[k]
            if j >= n_mobile:
                n_mw += 1
            elif half or j > i:
                n_mm += 1
    mm = np.empty((n_mm, 2), dtype=np.int32)
    mm_e = np.empty(n_mm, dtype=np.int64)
    mw = np.empty((n_mw, 2), dtype=np.int32)
    mw_e = np.empty(n_mw, dtype=np.int64)
    a = 0
    b = 0
    for i in range(n_mobile):
        for k in range(nbr_start[i], nbr_start[i + 1]):
            j = nbr_idx[k]
            if j >= n_mobile:
                mw[b, 0] = i
                mw[b, 1] = j
                mw_e[b] = k
                b += 1
            elif half or j > i:
                mm[a, 0] = i
                mm[a, 1] = j
                mm_e[a] = k
                a += 1
    return mm, mm_e, mw, mw_e


@njit(**JIT_FLAGS)
def history_to_list(contacts, contact_xi, nbr_start, nbr_idx, half, out_hist):
    """Put each contact's xi on the list entry ``upper_pairs`` uses for its pair; every other
    entry 0. Contacts the list does not hold are dropped (open, if the list was built at these
    positions: it holds every pair within the cutoff). Returns the number dropped."""
    out_hist[:] = 0.0
    n_mobile = nbr_start.shape[0] - 1
    lost = 0
    for c in range(contacts.shape[0]):
        a = min(contacts[c, 0], contacts[c, 1])
        b = max(contacts[c, 0], contacts[c, 1])
        found = False
        for k in range(nbr_start[a], nbr_start[a + 1]):
            if nbr_idx[k] == b:
                out_hist[k] = contact_xi[c]
                found = True
                break
        if half and not found and b < n_mobile:  # a half list may hold it in row b
            for k in range(nbr_start[b], nbr_start[b + 1]):
                if nbr_idx[k] == a:
                    out_hist[k] = contact_xi[c]
                    found = True
                    break
        lost += int(not found)
    return lost


@njit(**JIT_FLAGS)
def history_from_list(nbr_start, nbr_idx, hist, n_mobile, half):
    """The stretched springs of a list-aligned history (the entries ``upper_pairs`` uses):
    (contacts (n, 2) int64, each row (smaller, larger index), xi (n,)), in list order."""
    n = 0
    for i in range(n_mobile):
        for k in range(nbr_start[i], nbr_start[i + 1]):
            if (half or nbr_idx[k] > i) and hist[k] != 0.0:
                n += 1
    contacts = np.empty((n, 2), dtype=np.int64)
    xi = np.empty(n)
    q = 0
    for i in range(n_mobile):
        for k in range(nbr_start[i], nbr_start[i + 1]):
            j = nbr_idx[k]
            if (half or j > i) and hist[k] != 0.0:
                contacts[q, 0] = min(i, j)
                contacts[q, 1] = max(i, j)
                xi[q] = hist[k]
                q += 1
    return contacts, xi


@njit(**INLINE_FLAGS)
def _contact_cs(dx, dy, r2, dvx, dvy, wsum, sdx, sdy, ssum, h, moving, xi0, dia, kgm, gm, cn, gsm,
                ktm, ct, mu, radius):
    """A touching pair's force on i with its tangential spring (section comment): the paper's
    force of ``_contact`` (one square root and one division) plus f_t t. dx, dy = r_j - r_i;
    dvx, dvy = v_i - v_j; wsum = w_i + w_j (damping); sdx, sdy, ssum: the same of the slip
    velocities, times h, unless ``moving`` (the slip velocities are the velocities: the slip is
    h v_t); xi0: the spring before. Returns (F_x, F_y, overlap, xi, f_t)."""
    r = math.sqrt(r2)
    inv = 1.0 / r
    ov = dia - r
    nx = dx * inv
    ny = dy * inv
    vn = dvx * nx + dvy * ny
    s = -kgm * ov - cn * vn
    vt = -dvx * ny + dvy * nx + radius * wsum
    slip = h * vt if moving else h * (-sdx * ny + sdy * nx + radius * ssum)
    xi, ft = _cs_spring(xi0 + slip, vt, ktm, ct, mu * abs(kgm * ov + gm * vn))
    return s * nx + gsm * dvx - ft * ny, s * ny + gsm * dvy + ft * nx, ov, xi, ft


@njit(**JIT_FLAGS)
def _friction_forces(pos, vel, omega, sv, sw, h, moving, grain_of, mm, mm_e, mw, mw_e, n_mobile,
                     planes, p, gx, gy, spin, track, hist_in, plane_in, anchor_in, hist_out,
                     plane_out, anchor_out, force, tau, ovl):
    """Element forces and spin torques with static friction (section comment); the new
    history goes to the ``*_out`` arrays (the ``*_in`` ones, to commit). Returns the largest
    overlap.

    Args:
        pos, vel: (n_elem, 2) centres [length] and the velocities that damp [length/time].
        omega: (n_grain,) angular velocities that damp [rad/time].
        sv, sw, h: slip velocities (n_elem, 2), (n_grain,) and their factor [time]: the slip
            increment is h (sv_i - sv_j).t + h r_g (sw_i + sw_j).
        moving: sv and sw are vel and omega (the dynamics): the contacts' slip is then h v_t,
            computed once.
        grain_of: (n_elem,) grain of each element (-1: wall).
        mm, mm_e, mw, mw_e: ``upper_pairs`` of the list; hist_in/out: (capacity,) list-aligned
            xi. plane_in/out: (n_mobile, n_plane); anchor_in/out: (n_mobile, 2) [length].
        spin: some grain turns (composite grains, or rolling disks); else omega and sw are 0
            and not read, and tau is not summed (nothing turns).
        track: keep each element's largest overlap in ovl (else ovl holds the flat walls'
            only, as in _forces_half; the returned maximum is always exact).
        force: (n_mobile, 2) out [force]; tau: (n_mobile,) out: torque of the tangential
            forces about each element centre [force length]; ovl: (n_mobile,) out.

    Summation order per element: gravity, plate and flat walls, mobile partners, immobile ones.
    """
    dia, dia2, km, cn_m, cn_w, gs_m, gs_w = _coefs(p)
    radius = p.radius
    m = p.mass
    md_m = 0.5 * m if p.reduced_mass > 0.0 else m
    ktm = p.k_t * m
    kgm = p.k_g * m
    mu = p.mu
    cap_p = p.mu_p * m * p.gravity
    stick = p.stick > 0.0
    om_all = 0.0
    if planes.shape[0] == 0 and not stick and not p.coulomb > 0.0:
        # the common case as a loop LLVM can vectorise (same operations as _body_force)
        fgx = m * gx
        fgy = m * gy
        em = p.eta * m
        for i in range(n_mobile):
            force[i, 0] = fgx - em * vel[i, 0]
            force[i, 1] = fgy - em * vel[i, 1]
            tau[i] = 0.0
            ovl[i] = 0.0
    else:
        for i in range(n_mobile):
            xi_ = pos[i, 0]
            yi_ = pos[i, 1]
            vxi = vel[i, 0]
            vyi = vel[i, 1]
            wi = 0.0
            swi = 0.0
            if spin:
                gi = grain_of[i]
                wi = omega[gi]
                swi = sw[gi]
            fx, fy = _body_force(vxi, vyi, p, gx, gy)
            tq = 0.0
            if stick:
                ax_ = anchor_in[i, 0] + h * sv[i, 0]
                ay_ = anchor_in[i, 1] + h * sv[i, 1]
                fax = -ktm * ax_
                fay = -ktm * ay_
                mag = math.sqrt(fax * fax + fay * fay)
                if mag > cap_p:
                    sc = cap_p / mag
                    fax *= sc
                    fay *= sc
                    ax_ = -fax / ktm
                    ay_ = -fay / ktm
                anchor_out[i, 0] = ax_
                anchor_out[i, 1] = ay_
                fx += fax
                fy += fay
            om = 0.0
            for q in range(planes.shape[0]):
                nx = planes[q, 0]
                ny = planes[q, 1]
                d = nx * xi_ + ny * yi_ - planes[q, 2]
                if d < radius:
                    ov = radius - d
                    ax, ay = _plane_force(ov, vxi, vyi, nx, ny, p)
                    fx += ax
                    fy += ay
                    if mu > 0.0:
                        vt = -vxi * ny + vyi * nx - radius * wi
                        slip = h * (-sv[i, 0] * ny + sv[i, 1] * nx - radius * swi)
                        fn = abs(kgm * ov - p.gamma * m * (vxi * nx + vyi * ny))
                        xi, ft = _cs_spring(plane_in[i, q] + slip, vt, ktm, p.gamma_t * m,
                                            mu * fn)
                        plane_out[i, q] = xi
                        fx -= ft * ny
                        fy += ft * nx
                        tq -= radius * ft
                    else:
                        plane_out[i, q] = 0.0
                    if ov > om:
                        om = ov
                else:
                    plane_out[i, q] = 0.0
            force[i, 0] = fx
            force[i, 1] = fy
            tau[i] = tq
            ovl[i] = om
            if om > om_all:
                om_all = om
    gm_m = p.gamma * md_m
    gm_w = p.gamma * m
    ct_m = p.gamma_t * md_m
    ct_w = p.gamma_t * m
    for q in range(mm.shape[0]):
        iu = np.uint64(mm[q, 0])
        ju = np.uint64(mm[q, 1])
        k = mm_e[q]
        dx = pos[ju, 0] - pos[iu, 0]
        dy = pos[ju, 1] - pos[iu, 1]
        r2 = dx * dx + dy * dy
        if r2 < dia2:
            dvx = vel[iu, 0] - vel[ju, 0]
            dvy = vel[iu, 1] - vel[ju, 1]
            if mu > 0.0:
                wsum = 0.0
                ssum = 0.0
                if spin:
                    gi = grain_of[iu]
                    gj = grain_of[ju]
                    wsum = omega[gi] + omega[gj]
                    ssum = sw[gi] + sw[gj]
                sdx = 0.0 if moving else sv[iu, 0] - sv[ju, 0]
                sdy = 0.0 if moving else sv[iu, 1] - sv[ju, 1]
                ax, ay, ov, xi, ft = _contact_cs(
                    dx, dy, r2, dvx, dvy, wsum, sdx, sdy, ssum, h, moving, hist_in[k], dia, kgm,
                    gm_m, cn_m, gs_m, ktm, ct_m, mu, radius)
                hist_out[k] = xi
                if spin:
                    tau[iu] += radius * ft
                    tau[ju] += radius * ft
            else:
                ax, ay, ov = _contact(dx, dy, r2, dvx, dvy, dia, km, cn_m, gs_m)
                hist_out[k] = 0.0
            force[iu, 0] += ax
            force[iu, 1] += ay
            force[ju, 0] -= ax
            force[ju, 1] -= ay
            if track:
                ovl[iu] = max(ovl[iu], ov)
                ovl[ju] = max(ovl[ju], ov)
            if ov > om_all:
                om_all = ov
        else:
            hist_out[k] = 0.0
    for q in range(mw.shape[0]):
        iu = np.uint64(mw[q, 0])
        ju = np.uint64(mw[q, 1])
        k = mw_e[q]
        dx = pos[ju, 0] - pos[iu, 0]
        dy = pos[ju, 1] - pos[iu, 1]
        r2 = dx * dx + dy * dy
        if r2 < dia2:
            dvx = vel[iu, 0] - vel[ju, 0]
            dvy = vel[iu, 1] - vel[ju, 1]
            if mu > 0.0:
                wsum = 0.0
                ssum = 0.0
                if spin:
                    gi = grain_of[iu]
                    wsum = omega[gi]
                    ssum = sw[gi]
                sdx = 0.0 if moving else sv[iu, 0] - sv[ju, 0]
                sdy = 0.0 if moving else sv[iu, 1] - sv[ju, 1]
                ax, ay, ov, xi, ft = _contact_cs(
                    dx, dy, r2, dvx, dvy, wsum, sdx, sdy, ssum, h, moving, hist_in[k], dia, kgm,
                    gm_w, cn_w, gs_w, ktm, ct_w, mu, radius)
                hist_out[k] = xi
                if spin:
                    tau[iu] += radius * ft
            else:
                ax, ay, ov = _contact(dx, dy, r2, dvx, dvy, dia, km, cn_w, gs_w)
                hist_out[k] = 0.0
            force[iu, 0] += ax
            force[iu, 1] += ay
            if track:
                ovl[iu] = max(ovl[iu], ov)
            if ov > om_all:
                om_all = ov
        else:
            hist_out[k] = 0.0
    return om_all


@njit(**JIT_FLAGS)
def _euler_friction(dt, grain_start, body_offset, inv_mass, inertia, force, tau, pos, vel, com,
                    angle, com_vel, omega, acc, alpha, pos_ref, limit2, rolling):
    """Euler step of every grain with the spin torques of the tangential forces (torque
    sum d_i x F_i + tau_i); single elements turn only when ``rolling`` (as disks, their centre
    the grain's). Returns (n non-finite, n beyond the move limit)."""
    n_bad = 0
    n_far = 0
    for g in range(inv_mass.shape[0]):
        s = grain_start[g]
        e = grain_start[g + 1]
        if e - s == 1:
            x, y, vx, vy, ax, ay = _euler_point(com[g, 0], com[g, 1], com_vel[g, 0],
                                                com_vel[g, 1], force[s, 0], force[s, 1],
                                                inv_mass[g], dt)
            com[g, 0] = x
            com[g, 1] = y
            com_vel[g, 0] = vx
            com_vel[g, 1] = vy
            acc[g, 0] = ax
            acc[g, 1] = ay
            pos[s, 0] = x
            pos[s, 1] = y
            vel[s, 0] = vx
            vel[s, 1] = vy
            if rolling:
                al = tau[s] / inertia[g]
                w = omega[g] + dt * al
                omega[g] = w
                angle[g] += dt * w
                alpha[g] = al
            b, f = _check_move(x, y, pos_ref[s, 0], pos_ref[s, 1], limit2)
            n_bad += b
            n_far += f
            continue
        x = com[g, 0]
        y = com[g, 1]
        fx = 0.0
        fy = 0.0
        tq = 0.0
        for i in range(s, e):
            fx += force[i, 0]
            fy += force[i, 1]
            tq += (pos[i, 0] - x) * force[i, 1] - (pos[i, 1] - y) * force[i, 0] + tau[i]
        x, y, a, vx, vy, w, ax, ay, al = _euler_body(
            x, y, angle[g], com_vel[g, 0], com_vel[g, 1], omega[g], fx, fy, tq, inv_mass[g],
            inertia[g], dt)
        com[g, 0] = x
        com[g, 1] = y
        angle[g] = a
        com_vel[g, 0] = vx
        com_vel[g, 1] = vy
        omega[g] = w
        acc[g, 0] = ax
        acc[g, 1] = ay
        alpha[g] = al
        c = math.cos(a)
        sn = math.sin(a)
        for i in range(s, e):
            xe, ye, vxe, vye = _place_one(c, sn, body_offset[i, 0], body_offset[i, 1], x, y, vx,
                                          vy, w)
            pos[i, 0] = xe
            pos[i, 1] = ye
            vel[i, 0] = vxe
            vel[i, 1] = vye
            b, f = _check_move(xe, ye, pos_ref[i, 0], pos_ref[i, 1], limit2)
            n_bad += b
            n_far += f
    return n_bad, n_far


@njit(**JIT_FLAGS)
def advance_friction(pos, vel, force, tau, ovl, com, angle, com_vel, omega, acc, alpha,
                     grain_start, grain_of, body_offset, mass, inertia, nbr_start, nbr_idx,
                     pos_ref, planes, hist, plane_xi, anchor_xi, p, gravity_angle, gravity_rate,
                     move_walls, n_steps, skin, half):
    """``advance`` with static friction (section comment): semi-implicit Euler, serial.

    Args: as for ``advance``, and tau: (n_mobile,) work array [force length]; grain_of:
    (n_elem,); hist: (capacity,) list-aligned contact xi, plane_xi (n_mobile, n_plane),
    anchor_xi (n_mobile, 2) [length], all updated in place; half: the list is a half list
    (any other list is full; the friction pass is serial and visits each pair once either way).

    Returns:
        (status, steps_done, gravity_angle, max_overlap) as ``advance``.
    """
    n_mobile = body_offset.shape[0]
    limit2 = 0.25 * skin * skin
    dt = p.dt
    theta = gravity_angle
    inv_mass = 1.0 / mass
    mm, mm_e, mw, mw_e = upper_pairs(nbr_start, nbr_idx, n_mobile, half)
    rolling = p.rolling > 0.0
    points = mass.shape[0] == n_mobile  # every grain a single element
    spin = rolling or not points
    om = 0.0
    for step in range(n_steps):
        gx = p.gravity * math.sin(theta)
        gy = -p.gravity * math.cos(theta)
        om_step = _friction_forces(pos, vel, omega, vel, omega, dt, True, grain_of, mm, mm_e, mw,
                                   mw_e, n_mobile, planes, p, gx, gy, spin, False, hist, plane_xi,
                                   anchor_xi, hist, plane_xi, anchor_xi, force, tau, ovl)
        if points and not rolling:  # no turns at all: the branch-free loop of the dynamics
            n_bad, n_far = _euler_points(dt, inv_mass, force, pos, vel, com, com_vel, acc,
                                         pos_ref, limit2)
        else:
            n_bad, n_far = _euler_friction(dt, grain_start, body_offset, inv_mass, inertia,
                                           force, tau, pos, vel, com, angle, com_vel, omega, acc,
                                           alpha, pos_ref, limit2, rolling)
        if move_walls:
            w_bad, w_far = _move_walls(pos, vel, pos_ref, n_mobile, dt, limit2)
            n_bad += w_bad
            n_far += w_far
        theta += gravity_rate * dt
        om = max(om, om_step)
        if n_bad > 0:
            return NONFINITE, step + 1, theta, om
        if om_step > p.overlap_max:
            return OVERLAP, step + 1, theta, om
        if n_far > 0:
            return REBUILD, step + 1, theta, om
    return OK, n_steps, theta, om


@njit(**JIT_FLAGS)
def compute_forces_friction(pos, vel, omega, grain_of, nbr_start, nbr_idx, half, n_mobile, planes,
                            p, gravity_angle, dt, hist, plane_xi, anchor_xi, out_force, out_tau,
                            out_ovl):
    """Element forces and spin torques the next frictional step would apply (the pending slip
    dt v included), the history left as it is."""
    gx = p.gravity * math.sin(gravity_angle)
    gy = -p.gravity * math.cos(gravity_angle)
    mm, mm_e, mw, mw_e = upper_pairs(nbr_start, nbr_idx, n_mobile, half)
    spin = p.rolling > 0.0 or omega.shape[0] < n_mobile
    _friction_forces(pos, vel, omega, vel, omega, dt, True, grain_of, mm, mm_e, mw, mw_e,
                     n_mobile, planes, p, gx, gy, spin, True, hist, plane_xi, anchor_xi,
                     hist.copy(), plane_xi.copy(), anchor_xi.copy(), out_force, out_tau, out_ovl)


# ---- 9. energy minimisation (L-BFGS) -------------------------------------------------------------
# The same U and the same rigid-body coordinates as FIRE (section 7), minimised by limited-memory
# BFGS (Nocedal, Math. Comp. 35, 773, 1980; Nocedal & Wright, Numerical Optimization, 2006,
# Alg. 7.4-7.5) with a backtracking Armijo line search. Frictionless only: a trial point of the
# line search is an evaluation that is not kept, and the springs of section 8 would commit the
# slip of every evaluation (minimization.check_method refuses friction).
#   coordinates: mass-weighted, q = (sqrt(M) x, sqrt(M) y, sqrt(I) phi) per grain (phi only for
#       grains that turn), so the gradient is -(F/sqrt(M), tau/sqrt(I)), the metric FIRE's
#       fictitious dynamics uses;
#   direction: the two-loop recursion over the last ``memory`` pairs (s, y), H0 = (s.y / y.y) I
#       (first step: steepest descent, H0 = 1/(6 k_g), the stiffest packing mode);
#       a direction that is not downhill resets the memory;
#   step: alpha = 1, shortened so that no element moves more than max_move (as in FIRE: no
#       jump across a contact) nor 0.4 skin (a trial beyond the list's reach is taken again
#       after a rebuild at the accepted point), halved (or the minimum of the quadratic
#       through U(0), U'(0), U(alpha), kept in [0.1, 0.5] alpha) until
#       U(alpha) - U(0) <= c1 alpha U'(0);
#   energy differences exactly: U(alpha) - U(0) = the difference of the elastic sums (small
#       numbers: rounding 1e-16 of the elastic energy) plus the gravitational change computed
#       from the move, -alpha sum sqrt(M) g.d; the total U (~ N M g H) would round at the level
#       of the decreases near convergence (F^2/k per grain ~ 1e-15);
#   a pair (s, y) with s.y <= 0 is not stored (BFGS needs positive curvature).
# Converged as FIRE: every grain's |F| <= tol M g and every turning grain's |tau| <= tol M g r_g.
# A rebuild between calls keeps the memory (the configuration is the one accepted last).

LB_C1 = 1e-4  # Armijo's sufficient-decrease constant (Nocedal & Wright's value)
LB_MAX_BACKTRACK = 40  # trials of one line search before a restart along -g (then STUCK)


class LbfgsParams(NamedTuple):
    """Flat float64 L-BFGS parameters (engine.MinimizeSettings made absolute)."""

    memory: float  # pairs kept
    tolerance: float  # residual relative to the weight (torque: weight x r_g)
    max_move: float  # [length]
    h0: float  # first inverse Hessian scale [time^2] (mass-weighted coordinates)


@njit(**JIT_FLAGS)
def _lb_loads(pos, com, grain_start, mm, mw, n_mobile, planes, p, gx, gy, mass, multi, force,
              load):
    """Conservative element forces and their grain loads (n_grain, 3) with the elastic energy:
    (elastic energy [mass length^2/time^2], force residual / weight, torque residual /
    (weight r_g), max overlap). mm, mw: each mobile-mobile and mobile-immobile pair once."""
    dia = 2.0 * p.radius
    dia2 = dia * dia
    km = p.k_g * p.mass
    radius = p.radius
    fgx = p.mass * gx
    fgy = p.mass * gy
    ue = 0.0
    om = 0.0
    for i in range(n_mobile):
        fx = fgx
        fy = fgy
        for q in range(planes.shape[0]):
            d = planes[q, 0] * pos[i, 0] + planes[q, 1] * pos[i, 1] - planes[q, 2]
            if d < radius:
                ov = radius - d
                fx += km * ov * planes[q, 0]
                fy += km * ov * planes[q, 1]
                ue += 0.5 * km * ov * ov
                om = max(om, ov)
        force[i, 0] = fx
        force[i, 1] = fy
    for k in range(mm.shape[0]):
        iu = np.uint64(mm[k, 0])
        ju = np.uint64(mm[k, 1])
        dx = pos[ju, 0] - pos[iu, 0]
        dy = pos[ju, 1] - pos[iu, 1]
        r2 = dx * dx + dy * dy
        if r2 < dia2:
            r = math.sqrt(r2)
            ov = dia - r
            s = -km * ov / r
            force[iu, 0] += s * dx
            force[iu, 1] += s * dy
            force[ju, 0] -= s * dx
            force[ju, 1] -= s * dy
            ue += 0.5 * km * ov * ov
            om = max(om, ov)
    for k in range(mw.shape[0]):
        iu = np.uint64(mw[k, 0])
        ju = np.uint64(mw[k, 1])
        dx = pos[ju, 0] - pos[iu, 0]
        dy = pos[ju, 1] - pos[iu, 1]
        r2 = dx * dx + dy * dy
        if r2 < dia2:
            r = math.sqrt(r2)
            ov = dia - r
            s = -km * ov / r
            force[iu, 0] += s * dx
            force[iu, 1] += s * dy
            ue += 0.5 * km * ov * ov
            om = max(om, ov)
    rf = 0.0
    rt = 0.0
    for g in range(mass.shape[0]):
        fx, fy, tq = _grain_load(g, grain_start, pos, com, force)
        if not multi[g]:
            tq = 0.0
        load[g, 0] = fx
        load[g, 1] = fy
        load[g, 2] = tq
        w = mass[g] * p.gravity
        rf = max(rf, math.sqrt(fx * fx + fy * fy) / w)
        rt = max(rt, abs(tq) / (w * p.radius))
    return ue, rf, rt, om


@njit(**INLINE_FLAGS)
def _lb_dot(a, b):
    """Sum of a * b over (n, 3) arrays."""
    t = 0.0
    for g in range(a.shape[0]):
        for c in range(3):
            t += a[g, c] * b[g, c]
    return t


@njit(**JIT_FLAGS)
def _lb_direction(grad, s_mem, y_mem, rho, n_stored, head, gamma, alpha_k, out):
    """out = -H grad by the two-loop recursion over the n_stored newest pairs (ring buffer, the
    newest at head - 1); explicit loops (no temporaries: the recursion costs as much as a force
    evaluation of these piles)."""
    m = s_mem.shape[0]
    n = grad.shape[0]
    for g in range(n):
        for c in range(3):
            out[g, c] = grad[g, c]
    for j in range(n_stored):
        k = (head - 1 - j) % m
        a = 0.0
        for g in range(n):
            for c in range(3):
                a += s_mem[k, g, c] * out[g, c]
        a *= rho[k]
        alpha_k[k] = a
        for g in range(n):
            for c in range(3):
                out[g, c] -= a * y_mem[k, g, c]
    for g in range(n):
        for c in range(3):
            out[g, c] *= gamma
    for j in range(n_stored):
        k = (head - n_stored + j) % m
        b = 0.0
        for g in range(n):
            for c in range(3):
                b += y_mem[k, g, c] * out[g, c]
        b = alpha_k[k] - rho[k] * b
        for g in range(n):
            for c in range(3):
                out[g, c] += b * s_mem[k, g, c]
    for g in range(n):
        for c in range(3):
            out[g, c] = -out[g, c]


@njit(**JIT_FLAGS)
def minimize_lbfgs(pos, com, angle, grain_start, body_offset, mass, inertia, nbr_start, nbr_idx,
                   pos_ref, planes, p, lp, gravity_angle, mode, skin, max_iter, s_mem, y_mem, rho,
                   lb_state, lb_counts, out):
    """Up to max_iter L-BFGS iterations toward a local minimum of U (section comment).

    Args:
        pos: (n_elem, 2) element centres [length], moved with the grains.
        com, angle: grain positions [length] and orientations [rad], changed in place.
        grain_start, body_offset, mass, inertia: as for ``advance``.
        nbr_start, nbr_idx, pos_ref: neighbour list built at pos_ref.
        planes, p: flat walls and params.KernelParams (frictionless: p.mu and p.stick unused).
        lp: LbfgsParams.
        gravity_angle: theta [rad]; mode: SERIAL_HALF for a half list, else a full list.
        skin: a rebuild is asked for when an element moved skin/2 from pos_ref [length].
        max_iter: most iterations (accepted steps) to take.
        s_mem, y_mem: (memory, n_grain, 3) the stored pairs; rho: (memory,) 1 / s.y; kept
            between calls.
        lb_state: (1,) float64 [gamma of the newest pair, 0 before the first].
        lb_counts: (2,) int64 [pairs stored, ring head], kept between calls.
        out: (3,) float64, filled with (force residual, torque residual, max overlap) at the
            last accepted point.

    Returns:
        (status, iterations, force_evaluations): CONVERGED, OK (max_iter taken), REBUILD (the
        list is stale for the next trial: rebuild at the current, accepted configuration and
        call again), STUCK (no step lowers U), NONFINITE or OVERLAP.
    """
    n_mobile = body_offset.shape[0]
    n_grain = com.shape[0]
    limit2 = 0.25 * skin * skin
    half = mode == SERIAL_HALF
    mm, _mme, mw, _mwe = upper_pairs(nbr_start, nbr_idx, n_mobile, half)
    gx = p.gravity * math.sin(gravity_angle)
    gy = -p.gravity * math.cos(gravity_angle)
    multi = np.empty(n_grain, dtype=np.bool_)
    reach = np.zeros(n_grain)
    sq_m = np.empty(n_grain)
    sq_i = np.empty(n_grain)
    for g in range(n_grain):
        multi[g] = grain_start[g + 1] - grain_start[g] > 1 or p.rolling > 0.0
        for i in range(grain_start[g], grain_start[g + 1]):
            d = math.sqrt(body_offset[i, 0] ** 2 + body_offset[i, 1] ** 2)
            reach[g] = max(reach[g], d)
        sq_m[g] = math.sqrt(mass[g])
        sq_i[g] = math.sqrt(inertia[g])
    force = np.empty((n_mobile, 2))
    load = np.empty((n_grain, 3))
    grad = np.zeros((n_grain, 3))
    grad_t = np.zeros((n_grain, 3))
    direc = np.zeros((n_grain, 3))
    alpha_k = np.zeros(s_mem.shape[0])
    com0 = com.copy()
    ang0 = angle.copy()
    m = s_mem.shape[0]
    n_stored = lb_counts[0]
    head = lb_counts[1]
    gamma = lb_state[0]
    # a trial stays within 0.4 skin of the accepted point, so that after a rebuild there (the
    # REBUILD status) the next trial needs none
    cap = min(lp.max_move, 0.4 * skin)

    ue, rf, rt, om = _lb_loads(pos, com, grain_start, mm, mw, n_mobile, planes, p, gx, gy, mass,
                               multi, force, load)
    for g in range(n_grain):
        grad[g, 0] = -load[g, 0] / sq_m[g]
        grad[g, 1] = -load[g, 1] / sq_m[g]
        grad[g, 2] = -load[g, 2] / sq_i[g] if multi[g] else 0.0
    evals = 1
    done = 0
    status = OK
    if rf <= lp.tolerance and rt <= lp.tolerance:
        status = CONVERGED
    while status == OK and done < max_iter:
        if n_stored > 0:
            _lb_direction(grad, s_mem, y_mem, rho, n_stored, head, gamma, alpha_k, direc)
        else:
            direc[:, :] = -lp.h0 * grad
        slope = _lb_dot(grad, direc)
        if not slope < 0.0:  # not downhill: forget the curvature seen so far
            n_stored = 0
            direc[:, :] = -lp.h0 * grad
            slope = _lb_dot(grad, direc)
        # the gravitational energy change per unit alpha, and the largest element move
        dug = 0.0
        vmax = 0.0
        for g in range(n_grain):
            dug -= sq_m[g] * (gx * direc[g, 0] + gy * direc[g, 1])
            sp = (math.sqrt(direc[g, 0] ** 2 + direc[g, 1] ** 2) / sq_m[g]
                  + abs(direc[g, 2]) / sq_i[g] * reach[g])
            vmax = max(vmax, sp)
        step = 1.0
        if step * vmax > cap:
            step = cap / vmax
        com0[:, :] = com
        ang0[:] = angle
        accepted = False
        rebuild = False
        ue_t = ue
        rf_t = rf
        rt_t = rt
        om_t = om
        for _trial in range(LB_MAX_BACKTRACK):
            for g in range(n_grain):
                com[g, 0] = com0[g, 0] + step * direc[g, 0] / sq_m[g]
                com[g, 1] = com0[g, 1] + step * direc[g, 1] / sq_m[g]
                if multi[g]:
                    angle[g] = ang0[g] + step * direc[g, 2] / sq_i[g]
            n_bad, n_far = _fire_place(pos, com, angle, grain_start, body_offset, pos_ref, limit2)
            if n_bad > 0:
                status = NONFINITE
                break
            if n_far > 0:
                rebuild = True
                break
            ue_t, rf_t, rt_t, om_t = _lb_loads(pos, com, grain_start, mm, mw, n_mobile, planes,
                                               p, gx, gy, mass, multi, force, load)
            evals += 1
            du = (ue_t - ue) + step * dug
            if du <= LB_C1 * step * slope:
                accepted = True
                break
            # the minimum of the quadratic through U(0), U'(0) and U(step), within [0.1, 0.5]
            denom = 2.0 * (du - slope * step)
            nxt = -slope * step * step / denom if denom > 0.0 else 0.5 * step
            step = min(max(nxt, 0.1 * step), 0.5 * step)
        if status != OK:
            break
        if not accepted:
            # back to the accepted point: the list was stale (rebuild and go on) or no step
            # along this direction lowered U (a restart along -g, then STUCK)
            com[:, :] = com0
            angle[:] = ang0
            _fire_place(pos, com, angle, grain_start, body_offset, pos_ref, limit2)
            if rebuild:
                status = REBUILD
                break
            if n_stored == 0:
                status = STUCK
                break
            n_stored = 0
            continue
        if om_t > p.overlap_max:
            status = OVERLAP
            ue, rf, rt, om = ue_t, rf_t, rt_t, om_t
            break
        for g in range(n_grain):
            grad_t[g, 0] = -load[g, 0] / sq_m[g]
            grad_t[g, 1] = -load[g, 1] / sq_m[g]
            grad_t[g, 2] = -load[g, 2] / sq_i[g] if multi[g] else 0.0
        sy = 0.0
        yy = 0.0
        for g in range(n_grain):
            for c in range(3):
                sv = step * direc[g, c]
                yv = grad_t[g, c] - grad[g, c]
                s_mem[head, g, c] = sv
                y_mem[head, g, c] = yv
                sy += sv * yv
                yy += yv * yv
        if sy > 0.0 and yy > 0.0:
            rho[head] = 1.0 / sy
            gamma = sy / yy
            head = (head + 1) % m
            n_stored = min(n_stored + 1, m)
        grad[:, :] = grad_t
        ue, rf, rt, om = ue_t, rf_t, rt_t, om_t
        done += 1
        if rf <= lp.tolerance and rt <= lp.tolerance:
            status = CONVERGED
    lb_state[0] = gamma
    lb_counts[0] = n_stored
    lb_counts[1] = head
    out[0] = rf
    out[1] = rt
    out[2] = om
    return status, done, evals


# ---- 10. sleeping --------------------------------------------------------------------------------
# RunParams.sleep: grains at rest are put to sleep and not integrated, as game engines do (Box2D,
# Bullet, PhysX: bodies at rest sleep and wake on contact). Semi-implicit Euler, serial, any list
# (each pair once, ``upper_pairs``), frictionless and with static friction (section 8). A grain
#   - falls asleep when, for ``hold`` time in a row, its fastest element is slower than ``speed``
#     (|V| + |omega| reach) and its net force is below ``force`` x its weight M g (and, if it
#     turns, its torque below force x M g r_g). Its velocities are then set to 0 and it stays
#     where it is;
#   - wakes when an awake element faster than ``wake_speed`` touches one of its elements, or
#     when its net load changes by more than ``wake_force`` x M g (torque: x M g r_g) from the
#     load it had on the first step asleep (taken then, with its own velocity zero: the damping
#     of its last creep is not a load). Gravity is part of the load, so a turn of gravity by
#     wake_force radians wakes every sleeper. An awake grain resting on a sleeping one (slower
#     than wake_speed) does not wake it by touch: its weight is a load, and wakes it only when it
#     changes by more than the threshold;
#   - wakes with its island: the sleeping grains touching a grain that wakes (one layer; their
#     own neighbours wake on the next steps if their loads change).
# Forces between two sleeping elements, and of sleeping elements with walls, flat walls and
# stick plates, are not recomputed: a grain that falls asleep adds them to its elements' frozen
# loads (and the reactions to its sleeping partners'), a grain that wakes takes them out again
# (``_grain_sleeps``, ``_grain_wakes``: at zero velocity, the springs as they are — a sleeping
# contact's spring is frozen, not re-capped); every step adds them to the live forces. Pairs
# with an awake element are computed every step as in section 8 (sleepers carry zero velocity
# there); a pair of two sleepers is skipped before its positions are read. A sleeper's load is
# read only when it is in a live pair, its reference is pending or gravity turned. While walls
# move (move_walls) nothing sleeps. Every decision is taken in a fixed order over grains and
# pairs
# after each step: the result does not depend on the thread count.


class SleepParams(NamedTuple):
    """Flat float64 sleeping thresholds (RunParams.sleep_*)."""

    speed: float  # [length/time]
    force: float  # [1] x the grain's weight
    hold: float  # [time]
    wake_speed: float  # [length/time]
    wake_force: float  # [1] x the grain's weight


@njit(**INLINE_FLAGS)
def _static_pair(dx, dy, r2, xi0, mu, dia, km, kgm, ktm, radius):
    """The force on i of a touching pair at rest (dx, dy = r_j - r_i), its spring xi0 as it is
    (capped at mu k_g m overlap, not stored): (F_x, F_y, f_t)."""
    if mu > 0.0:
        ax, ay, _ov, _xi, ft = _contact_cs(dx, dy, r2, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, True,
                                           xi0, dia, kgm, 0.0, 0.0, 0.0, ktm, 0.0, mu, radius)
        return ax, ay, ft
    ax, ay, _ov = _contact(dx, dy, r2, 0.0, 0.0, dia, km, 0.0, 0.0)
    return ax, ay, 0.0


@njit(**JIT_FLAGS)
def _incidence(mm, mw, n_mobile):
    """The pairs of each mobile element, CSR: (start (n_mobile + 1,), pair ids): q < n_mm is
    mm[q], n_mm + q is mw[q]."""
    n_mm = mm.shape[0]
    count = np.zeros(n_mobile + 1, dtype=np.int64)
    for q in range(n_mm):
        count[mm[q, 0] + 1] += 1
        count[mm[q, 1] + 1] += 1
    for q in range(mw.shape[0]):
        count[mw[q, 0] + 1] += 1
    for i in range(n_mobile):
        count[i + 1] += count[i]
    fill = count[:-1].copy()
    inc = np.empty(count[n_mobile], dtype=np.int64)
    for q in range(n_mm):
        for c in range(2):
            i = mm[q, c]
            inc[fill[i]] = q
            fill[i] += 1
    for q in range(mw.shape[0]):
        i = mw[q, 0]
        inc[fill[i]] = n_mm + q
        fill[i] += 1
    return count, inc


@njit(**JIT_FLAGS)
def _grain_sleeps(g, grain_start, pos, mm, mm_e, mw, mw_e, inc_start, inc, n_mobile, planes, p,
                  spin, hist, plane_xi, anchor_xi, elem_asleep, frozen, frozen_tau):
    """Grain g falls asleep: its elements' frozen loads get the flat walls, the stick anchors
    and every pair with a wall or an element already asleep, and those partners the reaction
    (a pair of two sleepers is added once, when the second of them falls asleep)."""
    dia = 2.0 * p.radius
    dia2 = dia * dia
    km = -p.k_g * p.mass
    kgm = p.k_g * p.mass
    ktm = p.k_t * p.mass
    mu = p.mu
    radius = p.radius
    cap_p = p.mu_p * p.mass * p.gravity
    n_mm = mm.shape[0]
    for i in range(grain_start[g], grain_start[g + 1]):
        elem_asleep[i] = 1
        fx = 0.0
        fy = 0.0
        tq = 0.0
        if p.stick > 0.0:
            fax = -ktm * anchor_xi[i, 0]
            fay = -ktm * anchor_xi[i, 1]
            mag = math.sqrt(fax * fax + fay * fay)
            if mag > cap_p:
                fax *= cap_p / mag
                fay *= cap_p / mag
            fx += fax
            fy += fay
        for q in range(planes.shape[0]):
            nx = planes[q, 0]
            ny = planes[q, 1]
            d = nx * pos[i, 0] + ny * pos[i, 1] - planes[q, 2]
            if d < radius:
                ov = radius - d
                fx += kgm * ov * nx
                fy += kgm * ov * ny
                if mu > 0.0:
                    _xi, ft = _cs_spring(plane_xi[i, q], 0.0, ktm, 0.0, mu * kgm * ov)
                    fx -= ft * ny
                    fy += ft * nx
                    tq -= radius * ft
        frozen[i, 0] += fx
        frozen[i, 1] += fy
        frozen_tau[i] += tq
    for i in range(grain_start[g], grain_start[g + 1]):
        for c in range(inc_start[i], inc_start[i + 1]):
            q = inc[c]
            if q < n_mm:
                a = mm[q, 0]
                b = mm[q, 1]
                k = mm_e[q]
            else:
                a = mw[q - n_mm, 0]
                b = mw[q - n_mm, 1]
                k = mw_e[q - n_mm]
            j = b if a == i else a
            wall = j >= n_mobile
            if not wall and elem_asleep[j] == 0:
                continue
            if not wall and j >= grain_start[g] and j < grain_start[g + 1]:
                continue
            dx = pos[b, 0] - pos[a, 0]
            dy = pos[b, 1] - pos[a, 1]
            r2 = dx * dx + dy * dy
            if r2 < dia2:
                ax, ay, ft = _static_pair(dx, dy, r2, hist[k], mu, dia, km, kgm, ktm, radius)
                frozen[a, 0] += ax
                frozen[a, 1] += ay
                if not wall:
                    frozen[b, 0] -= ax
                    frozen[b, 1] -= ay
                if spin:
                    frozen_tau[a] += radius * ft
                    if not wall:
                        frozen_tau[b] += radius * ft


@njit(**JIT_FLAGS)
def _grain_wakes(g, grain_start, pos, mm, mm_e, mw, mw_e, inc_start, inc, n_mobile, p, spin,
                 hist, elem_asleep, frozen, frozen_tau):
    """Grain g wakes: the reactions of its pairs leave its sleeping partners' frozen loads, and
    its own frozen loads are cleared."""
    dia = 2.0 * p.radius
    dia2 = dia * dia
    km = -p.k_g * p.mass
    kgm = p.k_g * p.mass
    ktm = p.k_t * p.mass
    mu = p.mu
    radius = p.radius
    n_mm = mm.shape[0]
    for i in range(grain_start[g], grain_start[g + 1]):
        for c in range(inc_start[i], inc_start[i + 1]):
            q = inc[c]
            if q >= n_mm:
                continue  # a wall holds no frozen load
            a = mm[q, 0]
            b = mm[q, 1]
            j = b if a == i else a
            if elem_asleep[j] == 0:
                continue
            dx = pos[b, 0] - pos[a, 0]
            dy = pos[b, 1] - pos[a, 1]
            r2 = dx * dx + dy * dy
            if r2 < dia2:
                ax, ay, ft = _static_pair(dx, dy, r2, hist[mm_e[q]], mu, dia, km, kgm, ktm,
                                          radius)
                if j == a:
                    frozen[a, 0] -= ax
                    frozen[a, 1] -= ay
                else:
                    frozen[b, 0] += ax
                    frozen[b, 1] += ay
                if spin:
                    frozen_tau[j] -= radius * ft
    for i in range(grain_start[g], grain_start[g + 1]):
        elem_asleep[i] = 0
        frozen[i, 0] = 0.0
        frozen[i, 1] = 0.0
        frozen_tau[i] = 0.0


@njit(**JIT_FLAGS)
def _sleep_forces(pos, vel, omega, grain_of, elem_asleep, mm, mm_e, mw, mw_e, n_mobile, planes,
                  p, gx, gy, spin, dt, wake_speed, hist, plane_xi, anchor_xi, frozen, frozen_tau,
                  touched, live, force, tau):
    """One step's element forces with sleepers (section comment): awake elements as in
    ``_friction_forces`` (dynamics: slip h v_t, h = dt); sleeping ones gravity plus their frozen
    loads; the pairs with an awake element live (a pair of two sleepers is skipped before its
    positions are read). For a sleeping grain in a live pair live[g] = 1, and touched[g] = 1
    if an awake element faster than wake_speed touches it. Returns the largest overlap of the
    live forces."""
    dia, dia2, km, cn_m, cn_w, gs_m, gs_w = _coefs(p)
    radius = p.radius
    m = p.mass
    md_m = 0.5 * m if p.reduced_mass > 0.0 else m
    ktm = p.k_t * m
    kgm = p.k_g * m
    mu = p.mu
    cap_p = p.mu_p * m * p.gravity
    stick = p.stick > 0.0
    ws2 = wake_speed * wake_speed
    om_all = 0.0
    fgx = m * gx
    fgy = m * gy
    for i in range(n_mobile):
        if elem_asleep[i] != 0:
            force[i, 0] = fgx + frozen[i, 0]
            force[i, 1] = fgy + frozen[i, 1]
            tau[i] = frozen_tau[i]
            continue
        xi_ = pos[i, 0]
        yi_ = pos[i, 1]
        vxi = vel[i, 0]
        vyi = vel[i, 1]
        wi = omega[grain_of[i]] if spin else 0.0
        fx, fy = _body_force(vxi, vyi, p, gx, gy)
        tq = 0.0
        if stick:
            ax_ = anchor_xi[i, 0] + dt * vxi
            ay_ = anchor_xi[i, 1] + dt * vyi
            fax = -ktm * ax_
            fay = -ktm * ay_
            mag = math.sqrt(fax * fax + fay * fay)
            if mag > cap_p:
                sc = cap_p / mag
                fax *= sc
                fay *= sc
                ax_ = -fax / ktm
                ay_ = -fay / ktm
            anchor_xi[i, 0] = ax_
            anchor_xi[i, 1] = ay_
            fx += fax
            fy += fay
        for q in range(planes.shape[0]):
            nx = planes[q, 0]
            ny = planes[q, 1]
            d = nx * xi_ + ny * yi_ - planes[q, 2]
            if d < radius:
                ov = radius - d
                ax, ay = _plane_force(ov, vxi, vyi, nx, ny, p)
                fx += ax
                fy += ay
                if mu > 0.0:
                    vt = -vxi * ny + vyi * nx - radius * wi
                    fn = abs(kgm * ov - p.gamma * m * (vxi * nx + vyi * ny))
                    xi, ft = _cs_spring(plane_xi[i, q] + dt * vt, vt, ktm, p.gamma_t * m,
                                        mu * fn)
                    plane_xi[i, q] = xi
                    fx -= ft * ny
                    fy += ft * nx
                    tq -= radius * ft
                else:
                    plane_xi[i, q] = 0.0
                om_all = max(om_all, ov)
            else:
                plane_xi[i, q] = 0.0
        force[i, 0] = fx
        force[i, 1] = fy
        tau[i] = tq
    gm_m = p.gamma * md_m
    gm_w = p.gamma * m
    ct_m = p.gamma_t * md_m
    ct_w = p.gamma_t * m
    for q in range(mm.shape[0]):
        iu = np.uint64(mm[q, 0])
        ju = np.uint64(mm[q, 1])
        sa = elem_asleep[iu]
        sb = elem_asleep[ju]
        if sa != 0 and sb != 0:
            continue
        if sa != 0:
            live[grain_of[iu]] = 1
        elif sb != 0:
            live[grain_of[ju]] = 1
        k = mm_e[q]
        dx = pos[ju, 0] - pos[iu, 0]
        dy = pos[ju, 1] - pos[iu, 1]
        r2 = dx * dx + dy * dy
        if r2 < dia2:
            dvx = vel[iu, 0] - vel[ju, 0]
            dvy = vel[iu, 1] - vel[ju, 1]
            if sa != 0:
                if vel[ju, 0] ** 2 + vel[ju, 1] ** 2 > ws2:
                    touched[grain_of[iu]] = 1
            elif sb != 0:
                if vel[iu, 0] ** 2 + vel[iu, 1] ** 2 > ws2:
                    touched[grain_of[ju]] = 1
            if mu > 0.0:
                wsum = omega[grain_of[iu]] + omega[grain_of[ju]] if spin else 0.0
                ax, ay, ov, xi, ft = _contact_cs(
                    dx, dy, r2, dvx, dvy, wsum, 0.0, 0.0, 0.0, dt, True, hist[k], dia, kgm,
                    gm_m, cn_m, gs_m, ktm, ct_m, mu, radius)
                hist[k] = xi
                if spin:
                    tau[iu] += radius * ft
                    tau[ju] += radius * ft
            else:
                ax, ay, ov = _contact(dx, dy, r2, dvx, dvy, dia, km, cn_m, gs_m)
            force[iu, 0] += ax
            force[iu, 1] += ay
            force[ju, 0] -= ax
            force[ju, 1] -= ay
            om_all = max(om_all, ov)
        else:
            hist[k] = 0.0
    for q in range(mw.shape[0]):
        iu = np.uint64(mw[q, 0])
        if elem_asleep[iu] != 0:
            continue
        ju = np.uint64(mw[q, 1])
        k = mw_e[q]
        dx = pos[ju, 0] - pos[iu, 0]
        dy = pos[ju, 1] - pos[iu, 1]
        r2 = dx * dx + dy * dy
        if r2 < dia2:
            dvx = vel[iu, 0] - vel[ju, 0]
            dvy = vel[iu, 1] - vel[ju, 1]
            if mu > 0.0:
                wsum = omega[grain_of[iu]] if spin else 0.0
                ax, ay, ov, xi, ft = _contact_cs(
                    dx, dy, r2, dvx, dvy, wsum, 0.0, 0.0, 0.0, dt, True, hist[k], dia, kgm,
                    gm_w, cn_w, gs_w, ktm, ct_w, mu, radius)
                hist[k] = xi
                if spin:
                    tau[iu] += radius * ft
            else:
                ax, ay, ov = _contact(dx, dy, r2, dvx, dvy, dia, km, cn_w, gs_w)
            force[iu, 0] += ax
            force[iu, 1] += ay
            om_all = max(om_all, ov)
        else:
            hist[k] = 0.0
    return om_all


@njit(**JIT_FLAGS)
def _euler_awake(dt, awake, n_awake, grain_start, body_offset, inv_mass, inertia, force, tau,
                 pos, vel, com, angle, com_vel, omega, acc, alpha, pos_ref, limit2, rolling):
    """``_euler_friction`` over the awake grains only: (n non-finite, n beyond the limit)."""
    n_bad = 0
    n_far = 0
    for a in range(n_awake):
        g = awake[a]
        s = grain_start[g]
        e = grain_start[g + 1]
        if e - s == 1:
            x, y, vx, vy, ax, ay = _euler_point(com[g, 0], com[g, 1], com_vel[g, 0],
                                                com_vel[g, 1], force[s, 0], force[s, 1],
                                                inv_mass[g], dt)
            com[g, 0] = x
            com[g, 1] = y
            com_vel[g, 0] = vx
            com_vel[g, 1] = vy
            acc[g, 0] = ax
            acc[g, 1] = ay
            pos[s, 0] = x
            pos[s, 1] = y
            vel[s, 0] = vx
            vel[s, 1] = vy
            if rolling:
                al = tau[s] / inertia[g]
                w = omega[g] + dt * al
                omega[g] = w
                angle[g] += dt * w
                alpha[g] = al
            b, f = _check_move(x, y, pos_ref[s, 0], pos_ref[s, 1], limit2)
            n_bad += b
            n_far += f
            continue
        x = com[g, 0]
        y = com[g, 1]
        fx = 0.0
        fy = 0.0
        tq = 0.0
        for i in range(s, e):
            fx += force[i, 0]
            fy += force[i, 1]
            tq += (pos[i, 0] - x) * force[i, 1] - (pos[i, 1] - y) * force[i, 0] + tau[i]
        x, y, a_, vx, vy, w, ax, ay, al = _euler_body(
            x, y, angle[g], com_vel[g, 0], com_vel[g, 1], omega[g], fx, fy, tq, inv_mass[g],
            inertia[g], dt)
        com[g, 0] = x
        com[g, 1] = y
        angle[g] = a_
        com_vel[g, 0] = vx
        com_vel[g, 1] = vy
        omega[g] = w
        acc[g, 0] = ax
        acc[g, 1] = ay
        alpha[g] = al
        c = math.cos(a_)
        sn = math.sin(a_)
        for i in range(s, e):
            xe, ye, vxe, vye = _place_one(c, sn, body_offset[i, 0], body_offset[i, 1], x, y, vx,
                                          vy, w)
            pos[i, 0] = xe
            pos[i, 1] = ye
            vel[i, 0] = vxe
            vel[i, 1] = vye
            b, f = _check_move(xe, ye, pos_ref[i, 0], pos_ref[i, 1], limit2)
            n_bad += b
            n_far += f
    return n_bad, n_far


@njit(**JIT_FLAGS)
def _sleep_update(sp, p, dt, grain_start, grain_of, pos, vel, com, com_vel, omega, acc, alpha,
                  mass, reach, turns, force, tau, mm, mm_e, mw, mw_e, inc_start, inc, planes,
                  spin, hist, plane_xi, anchor_xi, gravity_turned, asleep, rest_time, sleep_load,
                  elem_asleep, frozen, frozen_tau, touched, live, waking):
    """The sleep decisions after a step (section comment), in grain order, and the frozen loads
    they change: returns the number of grains that fell asleep or woke. A sleeper's load is
    read only when it is in a live pair, its reference is pending or gravity turned (else it
    is what it was). touched, live: from the force pass (cleared here); waking: work array."""
    n_grain = mass.shape[0]
    n_mobile = elem_asleep.shape[0]
    n_mm = mm.shape[0]
    n_waking = 0
    for g in range(n_grain):
        waking[g] = 0
        st = asleep[g]
        if st != 0 and live[g] == 0 and st == 1 and not gravity_turned:
            continue
        live[g] = 0
        s0 = grain_start[g]
        w = mass[g] * p.gravity
        if st == 0 and not turns[g]:  # a single element: its force is the grain's
            v2 = com_vel[g, 0] ** 2 + com_vel[g, 1] ** 2
            f2 = force[s0, 0] ** 2 + force[s0, 1] ** 2
            fw = sp.force * w
            quiet = v2 < sp.speed * sp.speed and f2 < fw * fw
            rest_time[g] = rest_time[g] + dt if quiet else 0.0
            touched[g] = 0
            continue
        fx, fy, tq = _grain_load(g, grain_start, pos, com, force)
        for i in range(s0, grain_start[g + 1]):
            tq += tau[i]
        if not turns[g]:
            tq = 0.0
        if st == 0:
            speed = math.sqrt(com_vel[g, 0] ** 2 + com_vel[g, 1] ** 2) + abs(omega[g]) * reach[g]
            quiet = (speed < sp.speed and math.sqrt(fx * fx + fy * fy) < sp.force * w
                     and abs(tq) < sp.force * w * p.radius)
            rest_time[g] = rest_time[g] + dt if quiet else 0.0
        elif touched[g] != 0:
            waking[g] = 1
        elif st == 2:
            sleep_load[g, 0] = fx
            sleep_load[g, 1] = fy
            sleep_load[g, 2] = tq
            asleep[g] = 1
        else:
            dfx = fx - sleep_load[g, 0]
            dfy = fy - sleep_load[g, 1]
            if (math.sqrt(dfx * dfx + dfy * dfy) > sp.wake_force * w
                    or abs(tq - sleep_load[g, 2]) > sp.wake_force * w * p.radius):
                waking[g] = 1
        touched[g] = 0
        n_waking += waking[g]
    changes = 0
    if n_waking > 0:
        # the island: sleeping grains touching a grain that wakes (one layer)
        dia2 = 4.0 * p.radius * p.radius
        for g in range(n_grain):
            if waking[g] != 1:
                continue
            for i in range(grain_start[g], grain_start[g + 1]):
                for c in range(inc_start[i], inc_start[i + 1]):
                    q = inc[c]
                    if q >= n_mm:
                        continue
                    a = mm[q, 0]
                    b = mm[q, 1]
                    j = b if a == i else a
                    h = grain_of[j]
                    if asleep[h] == 0 or waking[h] != 0:
                        continue
                    dx = pos[b, 0] - pos[a, 0]
                    dy = pos[b, 1] - pos[a, 1]
                    if dx * dx + dy * dy < dia2:
                        waking[h] = 2
        for g in range(n_grain):
            if waking[g] != 0:
                _grain_wakes(g, grain_start, pos, mm, mm_e, mw, mw_e, inc_start, inc, n_mobile,
                             p, spin, hist, elem_asleep, frozen, frozen_tau)
                asleep[g] = 0
                rest_time[g] = 0.0
                changes += 1
    for g in range(n_grain):
        if asleep[g] == 0 and waking[g] == 0 and rest_time[g] >= sp.hold:
            asleep[g] = 2
            com_vel[g, 0] = 0.0
            com_vel[g, 1] = 0.0
            omega[g] = 0.0
            acc[g, 0] = 0.0
            acc[g, 1] = 0.0
            alpha[g] = 0.0
            for i in range(grain_start[g], grain_start[g + 1]):
                vel[i, 0] = 0.0
                vel[i, 1] = 0.0
            _grain_sleeps(g, grain_start, pos, mm, mm_e, mw, mw_e, inc_start, inc, n_mobile,
                          planes, p, spin, hist, plane_xi, anchor_xi, elem_asleep, frozen,
                          frozen_tau)
            changes += 1
    return changes


@njit(**JIT_FLAGS)
def _awake_list(asleep, awake):
    """The awake grains' indices into awake; returns their number."""
    n = 0
    for g in range(asleep.shape[0]):
        if asleep[g] == 0:
            awake[n] = g
            n += 1
    return n


@njit(**JIT_FLAGS)
def advance_sleep(pos, vel, force, tau, ovl, com, angle, com_vel, omega, acc, alpha,
                  grain_start, grain_of, body_offset, mass, inertia, nbr_start, nbr_idx, pos_ref,
                  planes, hist, plane_xi, anchor_xi, asleep, rest_time, sleep_load, p, sp,
                  gravity_angle, gravity_rate, move_walls, n_steps, skin, half):
    """``advance_friction`` with sleeping grains (section comment): semi-implicit Euler, serial;
    frictionless when p.mu = 0 and no stick plates (the history arrays are then zeros).

    Args: as for ``advance_friction``, and asleep, rest_time, sleep_load: the State's sleeping
    arrays (updated in place); sp: SleepParams.

    Returns:
        (status, steps_done, gravity_angle, max_overlap, n_asleep) as ``advance``; n_asleep: the
        grains asleep at the end.
    """
    n_mobile = body_offset.shape[0]
    n_grain = mass.shape[0]
    limit2 = 0.25 * skin * skin
    dt = p.dt
    theta = gravity_angle
    inv_mass = 1.0 / mass
    mm, mm_e, mw, mw_e = upper_pairs(nbr_start, nbr_idx, n_mobile, half)
    inc_start, inc = _incidence(mm, mw, n_mobile)
    rolling = p.rolling > 0.0
    spin = rolling or mass.shape[0] < n_mobile
    reach = np.zeros(n_grain)
    turns = np.empty(n_grain, dtype=np.bool_)
    for g in range(n_grain):
        turns[g] = grain_start[g + 1] - grain_start[g] > 1 or rolling
        for i in range(grain_start[g], grain_start[g + 1]):
            d = math.sqrt(body_offset[i, 0] ** 2 + body_offset[i, 1] ** 2)
            reach[g] = max(reach[g], d)
    if move_walls:  # nothing sleeps while walls move
        for g in range(n_grain):
            asleep[g] = 0
            rest_time[g] = 0.0
    elem_asleep = np.zeros(n_mobile, dtype=np.int64)
    frozen = np.zeros((n_mobile, 2))
    frozen_tau = np.zeros(n_mobile)
    for g in range(n_grain):  # the frozen loads of the sleepers, pair by pair as they fell
        if asleep[g] != 0:
            _grain_sleeps(g, grain_start, pos, mm, mm_e, mw, mw_e, inc_start, inc, n_mobile,
                          planes, p, spin, hist, plane_xi, anchor_xi, elem_asleep, frozen,
                          frozen_tau)
    awake = np.empty(n_grain, dtype=np.int64)
    n_awake = _awake_list(asleep, awake)
    touched = np.zeros(n_grain, dtype=np.int64)
    live = np.zeros(n_grain, dtype=np.int64)
    waking = np.zeros(n_grain, dtype=np.int64)
    ovl[:] = 0.0
    om = 0.0
    for step in range(n_steps):
        gx = p.gravity * math.sin(theta)
        gy = -p.gravity * math.cos(theta)
        om_step = _sleep_forces(pos, vel, omega, grain_of, elem_asleep, mm, mm_e, mw, mw_e,
                                n_mobile, planes, p, gx, gy, spin, dt, sp.wake_speed, hist,
                                plane_xi, anchor_xi, frozen, frozen_tau, touched, live, force,
                                tau)
        n_bad, n_far = _euler_awake(dt, awake, n_awake, grain_start, body_offset, inv_mass,
                                    inertia, force, tau, pos, vel, com, angle, com_vel, omega,
                                    acc, alpha, pos_ref, limit2, rolling)
        if move_walls:
            w_bad, w_far = _move_walls(pos, vel, pos_ref, n_mobile, dt, limit2)
            n_bad += w_bad
            n_far += w_far
        else:
            # gravity that turns changes every sleeper's load: read them all (a first step
            # reads them all too: the loads of a call's start)
            turned = gravity_rate != 0.0 or step == 0
            changes = _sleep_update(sp, p, dt, grain_start, grain_of, pos, vel, com, com_vel,
                                    omega, acc, alpha, mass, reach, turns, force, tau, mm, mm_e,
                                    mw, mw_e, inc_start, inc, planes, spin, hist, plane_xi,
                                    anchor_xi, turned, asleep, rest_time, sleep_load,
                                    elem_asleep, frozen, frozen_tau, touched, live, waking)
            if changes > 0:
                n_awake = _awake_list(asleep, awake)
        theta += gravity_rate * dt
        om = max(om, om_step)
        if n_bad > 0:
            return NONFINITE, step + 1, theta, om, n_grain - n_awake
        if om_step > p.overlap_max:
            return OVERLAP, step + 1, theta, om, n_grain - n_awake
        if n_far > 0:
            return REBUILD, step + 1, theta, om, n_grain - n_awake
    return OK, n_steps, theta, om, n_grain - n_awake
