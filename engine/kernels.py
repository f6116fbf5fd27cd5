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

Two force loops with the same physics: ``_forces_full`` gathers over a full list with one writer
per row (``_forces_parallel`` runs it under prange, bit-identical for any thread count) and
``_forces_half`` uses a half list with Newton's third law (serial only; differs from the gather by
rounding, because the summation order differs).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

JIT_FLAGS = {"cache": True, "error_model": "numpy", "fastmath": False}
# Helpers are inlined at the Numba IR level (see "Loop structure" below).
INLINE_FLAGS = {"inline": "always", **JIT_FLAGS}

# status codes returned by advance (mirrored by simulation.Status)
OK = 0
REBUILD = 1
NONFINITE = 2
OVERLAP = 3

# force-loop modes
SERIAL_FULL = 0
SERIAL_HALF = 1
PARALLEL_FULL = 2

# integrators (index into params.INTEGRATORS)
EULER = 0
VERLET = 1


# stage of _half_pass after each grain's rows: Euler step, Verlet kick, or nothing
_FORCES_ONLY = 2

# Loop structure. Numba increfs and decrefs every array passed to a helper, inlined or not, and
# LLVM's reference-count pruning removes those pairs only when the helper's control flow is
# simple: a helper that takes arrays and branches around a loop keeps ~20 ns of atomic updates per
# call (measured; the original Euler loop spent 150 ns per grain there). So helpers that take
# arrays are straight-line code or plain loops without branches, every branch that matters sits
# in a top-level function, and the pair loop, which branches, is written out in each of the three
# force loops. Neighbour indices are used as unsigned integers, so that Numba emits no
# negative-index wraparound for the gathers of the pair loop.


@njit(**INLINE_FLAGS)
def _coefs(p):
    """Loop-invariant pair coefficients: (dia, dia^2, -k_g m, gamma m_d and -gamma_s m_d for
    mobile-mobile and mobile-immobile pairs)."""
    dia = 2.0 * p.radius
    md_m = 0.5 * p.mass if p.reduced_mass > 0.0 else p.mass
    md_w = p.mass
    return (dia, dia * dia, -p.k_g * p.mass, p.gamma * md_m, p.gamma * md_w,
            -p.gamma_s * md_m, -p.gamma_s * md_w)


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
def _contact(dx, dy, r2, dvx, dvy, dia, km, gm, gsm):
    """Contact force on i and overlap of a touching pair (r2 < dia^2) [force], [length].

    dx, dy = r_j - r_i; dvx, dvy = v_i - v_j; km = -k_g m; gm = gamma m_d; gsm = -gamma_s m_d.
    """
    r = math.sqrt(r2)
    nx = dx / r
    ny = dy / r
    ov = dia - r
    vn = dvx * nx + dvy * ny
    vt = -dvx * ny + dvy * nx
    fn = km * ov - gm * vn
    ft = gsm * vt
    return fn * nx - ft * ny, fn * ny + ft * nx, ov


@njit(**INLINE_FLAGS)
def _check_move(x, y, x_ref, y_ref, limit2):
    """(1 if the move since the last rebuild is non-finite, 1 if it reached the limit)."""
    dx = x - x_ref
    dy = y - y_ref
    d2 = dx * dx + dy * dy
    finite = math.isfinite(d2)
    return int(not finite), int(finite) * int(not d2 < limit2)


@njit(**JIT_FLAGS)
def _forces_full(pos, vel, nbr_start, nbr_idx, n_mobile, planes, p, gx, gy, force, ovl):
    # gather, not scatter: one writer per row keeps results independent of thread count
    dia, dia2, km, gm_m, gm_w, gs_m, gs_w = _coefs(p)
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
                gm = gm_m if mobile else gm_w
                gsm = gs_m if mobile else gs_w
                ax, ay, ov = _contact(dx, dy, r2, vxi - vel[ju, 0], vyi - vel[ju, 1], dia, km,
                                      gm, gsm)
                fx += ax
                fy += ay
                if ov > om:
                    om = ov
        force[i, 0] = fx
        force[i, 1] = fy
        ovl[i] = om


@njit(parallel=True, **JIT_FLAGS)
def _forces_parallel(pos, vel, nbr_start, nbr_idx, n_mobile, planes, p, gx, gy, force, ovl):
    # the body of _forces_full under prange (see "Loop structure" on why it is not a helper)
    dia, dia2, km, gm_m, gm_w, gs_m, gs_w = _coefs(p)
    radius = p.radius
    for i in prange(n_mobile):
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
                gm = gm_m if mobile else gm_w
                gsm = gs_m if mobile else gs_w
                ax, ay, ov = _contact(dx, dy, r2, vxi - vel[ju, 0], vyi - vel[ju, 1], dia, km,
                                      gm, gsm)
                fx += ax
                fy += ay
                if ov > om:
                    om = ov
        force[i, 0] = fx
        force[i, 1] = fy
        ovl[i] = om


@njit(**INLINE_FLAGS)
def _grain_load(g, grain_start, pos, com, force):
    """Net force and torque about the centre of mass on grain g."""
    fx = 0.0
    fy = 0.0
    tq = 0.0
    for i in range(grain_start[g], grain_start[g + 1]):
        dx = pos[i, 0] - com[g, 0]
        dy = pos[i, 1] - com[g, 1]
        fx += force[i, 0]
        fy += force[i, 1]
        tq += dx * force[i, 1] - dy * force[i, 0]
    return fx, fy, tq


@njit(**INLINE_FLAGS)
def _place(g, grain_start, body_offset, com, angle, vx, vy, w, pos, vel):
    """Element positions from the grain's centre and angle; element velocities V + w x d."""
    c = math.cos(angle[g])
    s = math.sin(angle[g])
    cx = com[g, 0]
    cy = com[g, 1]
    for i in range(grain_start[g], grain_start[g + 1]):
        bx = body_offset[i, 0]
        by = body_offset[i, 1]
        dx = c * bx - s * by
        dy = s * bx + c * by
        pos[i, 0] = cx + dx
        pos[i, 1] = cy + dy
        vel[i, 0] = vx - w * dy
        vel[i, 1] = vy + w * dx


# Per-grain steps. "point" is a single-element grain (no rotation, no reduction), "rigid" a
# clump: force and torque reduction, then the elements placed from the centre and angle with
# velocities V + w x d. The caller picks one (the branch lives there, see "Loop structure").


@njit(**INLINE_FLAGS)
def _euler_point(g, s, dt, inv_m, fx, fy, pos, vel, com, com_vel, acc):
    """Semi-implicit Euler, v += dt F/m, x += dt v, for grain g = element s under force (fx, fy)."""
    ax = fx * inv_m
    ay = fy * inv_m
    vx = com_vel[g, 0] + dt * ax
    vy = com_vel[g, 1] + dt * ay
    x = com[g, 0] + dt * vx
    y = com[g, 1] + dt * vy
    com_vel[g, 0] = vx
    com_vel[g, 1] = vy
    com[g, 0] = x
    com[g, 1] = y
    acc[g, 0] = ax
    acc[g, 1] = ay
    pos[s, 0] = x
    pos[s, 1] = y
    vel[s, 0] = vx
    vel[s, 1] = vy


@njit(**INLINE_FLAGS)
def _euler_rigid(g, dt, inv_m, grain_start, body_offset, inertia, force, pos, vel, com, angle,
                 com_vel, omega, acc, alpha):
    """Semi-implicit Euler for a rigid grain: V += dt F/M, w += dt T/I, then x, angle."""
    fx, fy, tq = _grain_load(g, grain_start, pos, com, force)
    ax = fx * inv_m
    ay = fy * inv_m
    al = tq / inertia[g]
    vx = com_vel[g, 0] + dt * ax
    vy = com_vel[g, 1] + dt * ay
    w = omega[g] + dt * al
    com_vel[g, 0] = vx
    com_vel[g, 1] = vy
    omega[g] = w
    com[g, 0] += dt * vx
    com[g, 1] += dt * vy
    angle[g] += dt * w
    acc[g, 0] = ax
    acc[g, 1] = ay
    alpha[g] = al
    _place(g, grain_start, body_offset, com, angle, vx, vy, w, pos, vel)


@njit(**INLINE_FLAGS)
def _drift_point(g, s, dt, pos, vel, com, com_vel, omega, acc, alpha):
    """Velocity Verlet first half for grain g = element s (see _drift_all)."""
    h = 0.5 * dt
    vx = com_vel[g, 0] + h * acc[g, 0]
    vy = com_vel[g, 1] + h * acc[g, 1]
    w = omega[g] + h * alpha[g]
    com_vel[g, 0] = vx
    com_vel[g, 1] = vy
    omega[g] = w
    com[g, 0] += dt * vx
    com[g, 1] += dt * vy
    pos[s, 0] = com[g, 0]
    pos[s, 1] = com[g, 1]
    vel[s, 0] = vx + h * acc[g, 0]
    vel[s, 1] = vy + h * acc[g, 1]


@njit(**INLINE_FLAGS)
def _drift_rigid(g, dt, grain_start, body_offset, pos, vel, com, angle, com_vel, omega, acc,
                 alpha):
    """Velocity Verlet first half for a rigid grain (see _drift_all)."""
    h = 0.5 * dt
    vx = com_vel[g, 0] + h * acc[g, 0]
    vy = com_vel[g, 1] + h * acc[g, 1]
    w = omega[g] + h * alpha[g]
    com_vel[g, 0] = vx
    com_vel[g, 1] = vy
    omega[g] = w
    com[g, 0] += dt * vx
    com[g, 1] += dt * vy
    angle[g] += dt * w
    _place(g, grain_start, body_offset, com, angle, vx + h * acc[g, 0], vy + h * acc[g, 1],
           w + h * alpha[g], pos, vel)


@njit(**INLINE_FLAGS)
def _kick_point(g, s, dt, inv_m, fx, fy, vel, com_vel, acc):
    """Velocity Verlet second half, a = F/m, v = v_half + dt/2 a, for grain g = element s."""
    h = 0.5 * dt
    ax = fx * inv_m
    ay = fy * inv_m
    vx = com_vel[g, 0] + h * ax
    vy = com_vel[g, 1] + h * ay
    acc[g, 0] = ax
    acc[g, 1] = ay
    com_vel[g, 0] = vx
    com_vel[g, 1] = vy
    vel[s, 0] = vx
    vel[s, 1] = vy


@njit(**INLINE_FLAGS)
def _kick_rigid(g, dt, inv_m, grain_start, body_offset, inertia, force, pos, vel, com, angle,
                com_vel, omega, acc, alpha):
    """Velocity Verlet second half for a rigid grain: a = F/M, V = V_half + dt/2 a."""
    h = 0.5 * dt
    fx, fy, tq = _grain_load(g, grain_start, pos, com, force)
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
    _place(g, grain_start, body_offset, com, angle, vx, vy, w, pos, vel)


@njit(**JIT_FLAGS)
def _half_pass(stage, pos, vel, nbr_start, nbr_idx, planes, p, gx, gy, dt, grain_start,
               body_offset, inv_mass, inertia, com, angle, com_vel, omega, acc, alpha, pos_ref,
               limit2, force, ovl):
    """Forces over a half list with Newton's third law, fused with the step of each grain.

    Row i of a half list holds mobile j > i and immobile j, so once the rows of grain g are done
    its forces are complete and its elements are never read again in this pass: the grain is
    stepped right away (stage EULER: Euler step and move checks; VERLET: the kick), while its data
    are in cache. Forces and their summation order are those of the unfused loop.

    Returns (number of non-finite moves, number of moves beyond the limit, largest overlap).
    """
    n_mobile = force.shape[0]
    dia, dia2, km, gm_m, gm_w, gs_m, gs_w = _coefs(p)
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
        force[i, 0] = fx
        force[i, 1] = fy
        ovl[i] = om
    n_bad = 0
    n_far = 0
    om_all = 0.0
    for g in range(grain_start.shape[0] - 1):
        s = grain_start[g]
        e = grain_start[g + 1]
        for i in range(s, e):
            xi = pos[i, 0]
            yi = pos[i, 1]
            vxi = vel[i, 0]
            vyi = vel[i, 1]
            fx = 0.0
            fy = 0.0
            om = ovl[i]
            for k in range(nbr_start[i], nbr_start[i + 1]):
                j = nbr_idx[k]
                ju = np.uint64(j)
                dx = pos[ju, 0] - xi
                dy = pos[ju, 1] - yi
                r2 = dx * dx + dy * dy
                if r2 < dia2:
                    mobile = j < n_mobile
                    gm = gm_m if mobile else gm_w
                    gsm = gs_m if mobile else gs_w
                    ax, ay, ov = _contact(dx, dy, r2, vxi - vel[ju, 0], vyi - vel[ju, 1], dia,
                                          km, gm, gsm)
                    fx += ax
                    fy += ay
                    if ov > om:
                        om = ov
                    if mobile:
                        force[ju, 0] -= ax
                        force[ju, 1] -= ay
                        if ov > ovl[ju]:
                            ovl[ju] = ov
            force[i, 0] += fx
            force[i, 1] += fy
            ovl[i] = om
            if om > om_all:
                om_all = om
        if stage == EULER:
            if e - s == 1:
                _euler_point(g, s, dt, inv_mass[g], force[s, 0], force[s, 1], pos, vel, com,
                             com_vel, acc)
            else:
                _euler_rigid(g, dt, inv_mass[g], grain_start, body_offset, inertia, force, pos,
                             vel, com, angle, com_vel, omega, acc, alpha)
            for i in range(s, e):
                b, f = _check_move(pos[i, 0], pos[i, 1], pos_ref[i, 0], pos_ref[i, 1], limit2)
                n_bad += b
                n_far += f
        elif stage == VERLET:
            if e - s == 1:
                _kick_point(g, s, dt, inv_mass[g], force[s, 0], force[s, 1], vel, com_vel, acc)
            else:
                _kick_rigid(g, dt, inv_mass[g], grain_start, body_offset, inertia, force, pos,
                            vel, com, angle, com_vel, omega, acc, alpha)
    return n_bad, n_far, om_all


@njit(**JIT_FLAGS)
def _forces_serial(mode, pos, vel, nbr_start, nbr_idx, n_mobile, planes, p, gx, gy, force, ovl):
    """Element forces and overlaps only, serial loops (half list or full-list gather)."""
    if mode == SERIAL_HALF:
        # rows grouped one per "grain": with _FORCES_ONLY the grouping does not matter
        rows = np.arange(n_mobile + 1)
        empty = np.zeros((0, 2))
        none = np.zeros(0)
        _half_pass(_FORCES_ONLY, pos, vel, nbr_start, nbr_idx, planes, p, gx, gy, 0.0, rows,
                   empty, none, none, empty, none, empty, none, empty, none, empty, 0.0, force,
                   ovl)
    else:
        _forces_full(pos, vel, nbr_start, nbr_idx, n_mobile, planes, p, gx, gy, force, ovl)


@njit(**JIT_FLAGS)
def _forces(mode, pos, vel, nbr_start, nbr_idx, n_mobile, planes, p, gx, gy, force, ovl):
    """Element forces and overlaps only (the Verlet step of the full modes)."""
    if mode == PARALLEL_FULL:
        _forces_parallel(pos, vel, nbr_start, nbr_idx, n_mobile, planes, p, gx, gy, force, ovl)
    else:
        _forces_serial(mode, pos, vel, nbr_start, nbr_idx, n_mobile, planes, p, gx, gy, force,
                       ovl)


@njit(**JIT_FLAGS)
def _euler_all(dt, grain_start, body_offset, inv_mass, inertia, force, pos, vel, com, angle,
               com_vel, omega, acc, alpha, pos_ref, ovl, limit2):
    """Euler step of every grain + checks: (n non-finite, n beyond the limit, max overlap)."""
    n_bad = 0
    n_far = 0
    om = 0.0
    for g in range(inv_mass.shape[0]):
        s = grain_start[g]
        e = grain_start[g + 1]
        if e - s == 1:
            _euler_point(g, s, dt, inv_mass[g], force[s, 0], force[s, 1], pos, vel, com,
                         com_vel, acc)
        else:
            _euler_rigid(g, dt, inv_mass[g], grain_start, body_offset, inertia, force, pos, vel,
                         com, angle, com_vel, omega, acc, alpha)
        for i in range(s, e):
            b, f = _check_move(pos[i, 0], pos[i, 1], pos_ref[i, 0], pos_ref[i, 1], limit2)
            n_bad += b
            n_far += f
            if ovl[i] > om:
                om = ovl[i]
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
        if e - s == 1:
            _euler_point(g, s, dt, inv_mass[g], force[s, 0], force[s, 1], pos, vel, com,
                         com_vel, acc)
        else:
            _euler_rigid(g, dt, inv_mass[g], grain_start, body_offset, inertia, force, pos, vel,
                         com, angle, com_vel, omega, acc, alpha)
        gb = 0
        gf = 0
        go = 0.0
        for i in range(s, e):
            b, f = _check_move(pos[i, 0], pos[i, 1], pos_ref[i, 0], pos_ref[i, 1], limit2)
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
    n_bad = 0
    n_far = 0
    for g in range(com.shape[0]):
        s = grain_start[g]
        e = grain_start[g + 1]
        if e - s == 1:
            _drift_point(g, s, dt, pos, vel, com, com_vel, omega, acc, alpha)
        else:
            _drift_rigid(g, dt, grain_start, body_offset, pos, vel, com, angle, com_vel, omega,
                         acc, alpha)
        for i in range(s, e):
            b, f = _check_move(pos[i, 0], pos[i, 1], pos_ref[i, 0], pos_ref[i, 1], limit2)
            n_bad += b
            n_far += f
    return n_bad, n_far


@njit(**JIT_FLAGS)
def _kick_all(dt, grain_start, body_offset, inv_mass, inertia, force, pos, vel, com, angle,
              com_vel, omega, acc, alpha, ovl):
    """Velocity Verlet second half of every grain; returns the largest overlap."""
    om = 0.0
    for g in range(inv_mass.shape[0]):
        s = grain_start[g]
        e = grain_start[g + 1]
        if e - s == 1:
            _kick_point(g, s, dt, inv_mass[g], force[s, 0], force[s, 1], vel, com_vel, acc)
        else:
            _kick_rigid(g, dt, inv_mass[g], grain_start, body_offset, inertia, force, pos, vel,
                        com, angle, com_vel, omega, acc, alpha)
        for i in range(s, e):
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


@njit(**JIT_FLAGS)
def advance(pos, vel, force, ovl, com, angle, com_vel, omega, acc, alpha,
            grain_start, body_offset, mass, inertia, nbr_start, nbr_idx, pos_ref, planes,
            p, gravity_angle, gravity_rate, move_walls, n_steps, integrator, mode, skin,
            start_phase):
    """Advance the system up to n_steps steps, stopping early when Python must act.

    Args:
        pos, vel: (n_elem, 2) element centres [length] and velocities [length/time].
        force: (n_mobile, 2) work array, the last element forces [force].
        ovl: (n_mobile,) work array, largest overlap of each element at the last force call.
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
    om = 0.0
    phase = start_phase
    for step in range(n_steps):
        gx = g * math.sin(theta)
        gy = -g * math.cos(theta)
        if integrator == EULER:
            if half:
                n_bad, n_far, om_step = _half_pass(
                    EULER, pos, vel, nbr_start, nbr_idx, planes, p, gx, gy, dt, grain_start,
                    body_offset, inv_mass, inertia, com, angle, com_vel, omega, acc, alpha,
                    pos_ref, limit2, force, ovl)
            elif parallel:
                _forces_parallel(pos, vel, nbr_start, nbr_idx, n_mobile, planes, p, gx, gy,
                                 force, ovl)
                n_bad, n_far, om_step = _euler_all_parallel(
                    dt, grain_start, body_offset, inv_mass, inertia, force, pos, vel, com, angle,
                    com_vel, omega, acc, alpha, pos_ref, ovl, limit2)
            else:
                _forces_full(pos, vel, nbr_start, nbr_idx, n_mobile, planes, p, gx, gy, force,
                             ovl)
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
                _, _, om_step = _half_pass(
                    VERLET, pos, vel, nbr_start, nbr_idx, planes, p, gx, gy, dt, grain_start,
                    body_offset, inv_mass, inertia, com, angle, com_vel, omega, acc, alpha,
                    pos_ref, limit2, force, ovl)
            else:
                _forces(mode, pos, vel, nbr_start, nbr_idx, n_mobile, planes, p, gx, gy, force,
                        ovl)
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
