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

from numba import njit, prange

JIT_FLAGS = {"cache": True, "error_model": "numpy", "fastmath": False}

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


@njit(**JIT_FLAGS)
def _external(i, pos, vel, planes, p, gx, gy):
    """Gravity, plate friction and flat-wall forces on mobile element i."""
    m = p.mass
    vx = vel[i, 0]
    vy = vel[i, 1]
    fx = m * gx
    fy = m * gy
    if p.coulomb > 0.0:
        speed = math.sqrt(vx * vx + vy * vy)
        c = p.mu_p * m * p.gravity / max(speed, p.v_reg)
        fx -= c * vx
        fy -= c * vy
    else:
        fx -= p.eta * m * vx
        fy -= p.eta * m * vy
    ov_max = 0.0
    for q in range(planes.shape[0]):
        nx = planes[q, 0]
        ny = planes[q, 1]
        d = nx * pos[i, 0] + ny * pos[i, 1] - planes[q, 2]
        if d < p.radius:
            ov = p.radius - d
            vn = vx * nx + vy * ny
            vt = -vx * ny + vy * nx
            fn = p.k_g * m * ov - p.gamma * m * vn
            ft = -p.gamma_s * m * vt
            fx += fn * nx - ft * ny
            fy += fn * ny + ft * nx
            if ov > ov_max:
                ov_max = ov
    return fx, fy, ov_max


@njit(**JIT_FLAGS)
def _pair(i, j, pos, vel, n_mobile, p):
    """Contact force on i from j and their overlap (0 when apart) [force], [length]."""
    dx = pos[j, 0] - pos[i, 0]
    dy = pos[j, 1] - pos[i, 1]
    r2 = dx * dx + dy * dy
    dia = 2.0 * p.radius
    if r2 >= dia * dia:
        return 0.0, 0.0, 0.0
    r = math.sqrt(r2)
    nx = dx / r
    ny = dy / r
    ov = dia - r
    dvx = vel[i, 0] - vel[j, 0]
    dvy = vel[i, 1] - vel[j, 1]
    vn = dvx * nx + dvy * ny
    vt = -dvx * ny + dvy * nx
    md = p.mass
    if p.reduced_mass > 0.0 and j < n_mobile:
        md = 0.5 * p.mass
    fn = -p.k_g * p.mass * ov - p.gamma * md * vn
    ft = -p.gamma_s * md * vt
    return fn * nx - ft * ny, fn * ny + ft * nx, ov


@njit(**JIT_FLAGS)
def _row_full(i, pos, vel, nbr_start, nbr_idx, n_mobile, planes, p, gx, gy, force, ovl):
    fx, fy, om = _external(i, pos, vel, planes, p, gx, gy)
    for k in range(nbr_start[i], nbr_start[i + 1]):
        j = nbr_idx[k]
        ax, ay, ov = _pair(i, j, pos, vel, n_mobile, p)
        fx += ax
        fy += ay
        if ov > om:
            om = ov
    force[i, 0] = fx
    force[i, 1] = fy
    ovl[i] = om


@njit(**JIT_FLAGS)
def _forces_full(pos, vel, nbr_start, nbr_idx, n_mobile, planes, p, gx, gy, force, ovl):
    # gather, not scatter: one writer per row keeps results independent of thread count
    for i in range(n_mobile):
        _row_full(i, pos, vel, nbr_start, nbr_idx, n_mobile, planes, p, gx, gy, force, ovl)


@njit(parallel=True, **JIT_FLAGS)
def _forces_parallel(pos, vel, nbr_start, nbr_idx, n_mobile, planes, p, gx, gy, force, ovl):
    for i in prange(n_mobile):
        _row_full(i, pos, vel, nbr_start, nbr_idx, n_mobile, planes, p, gx, gy, force, ovl)


@njit(**JIT_FLAGS)
def _forces_half(pos, vel, nbr_start, nbr_idx, n_mobile, planes, p, gx, gy, force, ovl):
    for i in range(n_mobile):
        fx, fy, om = _external(i, pos, vel, planes, p, gx, gy)
        force[i, 0] = fx
        force[i, 1] = fy
        ovl[i] = om
    for i in range(n_mobile):
        fx = 0.0
        fy = 0.0
        om = ovl[i]
        for k in range(nbr_start[i], nbr_start[i + 1]):
            j = nbr_idx[k]
            ax, ay, ov = _pair(i, j, pos, vel, n_mobile, p)
            if ov > 0.0:
                fx += ax
                fy += ay
                if ov > om:
                    om = ov
                if j < n_mobile:
                    force[j, 0] -= ax
                    force[j, 1] -= ay
                    if ov > ovl[j]:
                        ovl[j] = ov
        force[i, 0] += fx
        force[i, 1] += fy
        ovl[i] = om


@njit(**JIT_FLAGS)
def _forces(mode, pos, vel, nbr_start, nbr_idx, n_mobile, planes, p, gx, gy, force, ovl):
    if mode == SERIAL_HALF:
        _forces_half(pos, vel, nbr_start, nbr_idx, n_mobile, planes, p, gx, gy, force, ovl)
    elif mode == PARALLEL_FULL:
        _forces_parallel(pos, vel, nbr_start, nbr_idx, n_mobile, planes, p, gx, gy, force, ovl)
    else:
        _forces_full(pos, vel, nbr_start, nbr_idx, n_mobile, planes, p, gx, gy, force, ovl)


@njit(**JIT_FLAGS)
def _grain_load(g, grain_start, pos, com, force):
    """Net force and torque about the centre of mass on grain g."""
    s = grain_start[g]
    e = grain_start[g + 1]
    fx = 0.0
    fy = 0.0
    tq = 0.0
    for i in range(s, e):
        dx = pos[i, 0] - com[g, 0]
        dy = pos[i, 1] - com[g, 1]
        fx += force[i, 0]
        fy += force[i, 1]
        tq += dx * force[i, 1] - dy * force[i, 0]
    return fx, fy, tq


@njit(**JIT_FLAGS)
def _place(g, grain_start, body_offset, com, angle, vx, vy, w, pos, vel):
    """Element positions from the grain's centre and angle; element velocities V + w x d."""
    c = math.cos(angle[g])
    s = math.sin(angle[g])
    for i in range(grain_start[g], grain_start[g + 1]):
        bx = body_offset[i, 0]
        by = body_offset[i, 1]
        dx = c * bx - s * by
        dy = s * bx + c * by
        pos[i, 0] = com[g, 0] + dx
        pos[i, 1] = com[g, 1] + dy
        vel[i, 0] = vx - w * dy
        vel[i, 1] = vy + w * dx


@njit(**JIT_FLAGS)
def _euler_grain(g, dt, grain_start, body_offset, mass, inertia, force, pos, vel,
                 com, angle, com_vel, omega, acc, alpha):
    """Semi-implicit Euler: v += dt F/M, x += dt v (forces from the lagged velocity)."""
    s = grain_start[g]
    inv_m = 1.0 / mass[g]
    if grain_start[g + 1] - s == 1:
        # single element: no rotation, no reduction
        ax = force[s, 0] * inv_m
        ay = force[s, 1] * inv_m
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
        return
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


@njit(**JIT_FLAGS)
def _verlet_drift(g, dt, grain_start, body_offset, pos, vel, com, angle, com_vel, omega,
                  acc, alpha):
    """Velocity Verlet first half: V_half = V + dt/2 a, x += dt V_half.

    Stores V_half in com_vel/omega and the predicted velocity V_half + dt/2 a in the element
    velocities, which the velocity-dependent forces then use.
    """
    h = 0.5 * dt
    vx = com_vel[g, 0] + h * acc[g, 0]
    vy = com_vel[g, 1] + h * acc[g, 1]
    w = omega[g] + h * alpha[g]
    com_vel[g, 0] = vx
    com_vel[g, 1] = vy
    omega[g] = w
    com[g, 0] += dt * vx
    com[g, 1] += dt * vy
    s = grain_start[g]
    if grain_start[g + 1] - s == 1:
        pos[s, 0] = com[g, 0]
        pos[s, 1] = com[g, 1]
        vel[s, 0] = vx + h * acc[g, 0]
        vel[s, 1] = vy + h * acc[g, 1]
        return
    angle[g] += dt * w
    _place(g, grain_start, body_offset, com, angle, vx + h * acc[g, 0], vy + h * acc[g, 1],
           w + h * alpha[g], pos, vel)


@njit(**JIT_FLAGS)
def _verlet_kick(g, dt, grain_start, body_offset, mass, inertia, force, pos, vel, com, angle,
                 com_vel, omega, acc, alpha):
    """Velocity Verlet second half: a = F/M, V = V_half + dt/2 a."""
    h = 0.5 * dt
    s = grain_start[g]
    inv_m = 1.0 / mass[g]
    if grain_start[g + 1] - s == 1:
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
        return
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
def _euler_all(dt, grain_start, body_offset, mass, inertia, force, pos, vel, com, angle,
               com_vel, omega, acc, alpha):
    for g in range(mass.shape[0]):
        _euler_grain(g, dt, grain_start, body_offset, mass, inertia, force, pos, vel, com,
                     angle, com_vel, omega, acc, alpha)


@njit(parallel=True, **JIT_FLAGS)
def _euler_all_parallel(dt, grain_start, body_offset, mass, inertia, force, pos, vel, com,
                        angle, com_vel, omega, acc, alpha):
    for g in prange(mass.shape[0]):
        _euler_grain(g, dt, grain_start, body_offset, mass, inertia, force, pos, vel, com,
                     angle, com_vel, omega, acc, alpha)


@njit(**JIT_FLAGS)
def _check_moves(pos, pos_ref, n_check, limit2):
    """Scan after a position update: (non-finite position?, rebuild needed?)."""
    rebuild = False
    for i in range(n_check):
        dx = pos[i, 0] - pos_ref[i, 0]
        dy = pos[i, 1] - pos_ref[i, 1]
        d2 = dx * dx + dy * dy
        if not d2 < limit2:
            if not math.isfinite(d2):
                return True, False
            rebuild = True
    return False, rebuild


@njit(**JIT_FLAGS)
def _max_overlap(ovl):
    om = 0.0
    for i in range(ovl.shape[0]):
        if ovl[i] > om:
            om = ovl[i]
    return om


@njit(**JIT_FLAGS)
def _move_walls(pos, vel, n_mobile, dt):
    for i in range(n_mobile, pos.shape[0]):
        pos[i, 0] += dt * vel[i, 0]
        pos[i, 1] += dt * vel[i, 1]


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
    n_elem = pos.shape[0]
    n_check = n_elem if move_walls else n_mobile
    limit2 = 0.25 * skin * skin
    dt = p.dt
    g = p.gravity
    theta = gravity_angle
    parallel = mode == PARALLEL_FULL
    om = 0.0
    phase = start_phase
    for step in range(n_steps):
        gx = g * math.sin(theta)
        gy = -g * math.cos(theta)
        if integrator == EULER:
            _forces(mode, pos, vel, nbr_start, nbr_idx, n_mobile, planes, p, gx, gy, force, ovl)
            if parallel:
                _euler_all_parallel(dt, grain_start, body_offset, mass, inertia, force, pos, vel,
                                    com, angle, com_vel, omega, acc, alpha)
            else:
                _euler_all(dt, grain_start, body_offset, mass, inertia, force, pos, vel, com,
                           angle, com_vel, omega, acc, alpha)
            if move_walls:
                _move_walls(pos, vel, n_mobile, dt)
            theta += gravity_rate * dt
            bad, rebuild = _check_moves(pos, pos_ref, n_check, limit2)
            om_step = _max_overlap(ovl)
            om = max(om, om_step)
            if bad:
                return NONFINITE, step + 1, theta, om, 0
            if om_step > p.overlap_max:
                return OVERLAP, step + 1, theta, om, 0
            if rebuild:
                return REBUILD, step + 1, theta, om, 0
        else:
            if phase == 0:
                for gr in range(mass.shape[0]):
                    _verlet_drift(gr, dt, grain_start, body_offset, pos, vel, com, angle,
                                  com_vel, omega, acc, alpha)
                if move_walls:
                    _move_walls(pos, vel, n_mobile, dt)
                bad, rebuild = _check_moves(pos, pos_ref, n_check, limit2)
                if bad:
                    return NONFINITE, step, theta, om, 0
                if rebuild:
                    # the drift is done; the caller rebuilds and resumes at the force stage
                    return REBUILD, step, theta, om, 1
            phase = 0
            _forces(mode, pos, vel, nbr_start, nbr_idx, n_mobile, planes, p, gx, gy, force, ovl)
            for gr in range(mass.shape[0]):
                _verlet_kick(gr, dt, grain_start, body_offset, mass, inertia, force, pos, vel,
                             com, angle, com_vel, omega, acc, alpha)
            theta += gravity_rate * dt
            om_step = _max_overlap(ovl)
            om = max(om, om_step)
            if om_step > p.overlap_max:
                return OVERLAP, step + 1, theta, om, 0
    return OK, n_steps, theta, om, 0


@njit(**JIT_FLAGS)
def compute_forces(pos, vel, nbr_start, nbr_idx, n_mobile, planes, p, gravity_angle, mode,
                   out_force, out_ovl):
    """Element forces at the given positions and velocities (tests, Verlet start-up).

    Args: as for ``advance``; out_force: (n_mobile, 2), out_ovl: (n_mobile,).
    """
    gx = p.gravity * math.sin(gravity_angle)
    gy = -p.gravity * math.cos(gravity_angle)
    _forces(mode, pos, vel, nbr_start, nbr_idx, n_mobile, planes, p, gx, gy, out_force, out_ovl)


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
