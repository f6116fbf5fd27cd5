"""Packings with known structure for the structure and picture tests (plain NumPy, no engine).

Lattice: spacing a = 2 r_g = 0.8, rows of height h = sqrt(3)/2 a, row 0 is the rough floor
(wall elements at x = 0, a, ..., W), odd rows shifted by a/2.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

R_G = 0.4
A = 2 * R_G
H = A * np.sqrt(3.0) / 2.0


@dataclass
class Scene:
    """pos (n_elem, 2) mobile first; grain_of (n_elem,); grain_start (n_grain + 1,);
    row (n_mobile,) lattice row of each mobile element (-1 if none); planes or None."""

    pos: np.ndarray
    grain_of: np.ndarray
    grain_start: np.ndarray
    row: np.ndarray
    planes: np.ndarray | None = None

    @property
    def n_mobile(self) -> int:
        return int(self.grain_start[-1])

    @property
    def top_row(self) -> np.ndarray:
        """(n_mobile,) bool, element in the highest lattice row."""
        return self.row == self.row.max()


def _monomers(mob: np.ndarray, wall: np.ndarray, row: np.ndarray, planes=None) -> Scene:
    mob = np.asarray(mob, dtype=float).reshape(-1, 2)
    wall = np.asarray(wall, dtype=float).reshape(-1, 2)
    n = mob.shape[0]
    return Scene(
        pos=np.concatenate([mob, wall]),
        grain_of=np.concatenate([np.arange(n), -np.ones(wall.shape[0], dtype=int)]),
        grain_start=np.arange(n + 1),
        row=np.asarray(row, dtype=int),
        planes=planes,
    )


def zigzag_crystal(m: int = 12, rows: int = 10, wall_rows_above: int = 4) -> Scene:
    """Perfect monomer crystal filling a box wall to wall, every wall commensurate.

    Floor: wall elements at y = 0, x = 0, a, ..., m a. Side walls: the lattice sites at the
    ends of each row (x = 0 and W in even rows, a/2 and W - a/2 in odd rows), i.e. a zigzag
    column of wall elements spaced a along the 60/120 degree lattice lines, continued
    ``wall_rows_above`` rows above the crystal (0: the top row is flush with the walls).
    Mobile: every other lattice site of rows 1..rows.
    """
    w = m * A
    mob, wall, row = [], [(k * A, 0.0) for k in range(m + 1)], []
    for j in range(1, rows + wall_rows_above + 1):
        y = j * H
        left = 0.5 * A * (j % 2)
        right = w - left
        wall += [(left, y), (right, y)]
        if j <= rows:
            for x in np.arange(left + A, right - 0.5 * A, A):
                mob.append((x, y))
                row.append(j)
    return _monomers(mob, wall, row)


def column_box(
    m: int = 25, rows: int = 20, box_h: float = 36.0, lid: bool = False, smooth: bool = False
) -> Scene:
    """Perfect crystal in the engine's lining: straight side columns (incommensurate).

    Walls as ``engine.scene.wall_elements``: floor at y = 0, x = 0, a, ..., W (or a smooth
    plane y = 0 with the bottom row at y = r_g), columns x = 0 and x = W at y = a, 2a, ..., box_h,
    optionally a lid at y = box_h. Mobile: lattice sites of rows 1..rows at least a from every
    wall element (so the rows next to the columns have gaps, as in a real box).
    """
    w = m * A
    wall = [] if smooth else [(k * A, 0.0) for k in range(m + 1)]
    ys = np.arange(A, box_h + 1e-9, A)
    wall += [(0.0, y) for y in ys] + [(w, y) for y in ys]
    if lid:
        wall += [(x, box_h) for x in np.arange(A, w - 0.5 * A + 1e-9, A)]
    wall = np.array(wall)
    tree = cKDTree(wall)
    y0 = R_G - H if smooth else 0.0
    mob, row = [], []
    for j in range(1, rows + 1):
        for x in np.arange(0.5 * A * (j % 2), w + 1e-9, A):
            p = (x, y0 + j * H)
            if A - 1e-9 <= x <= w - A + 1e-9 and tree.query(p)[0] >= A - 1e-9:
                mob.append(p)
                row.append(j)
    planes = np.array([[0.0, 1.0, 0.0]]) if smooth else None
    return _monomers(mob, wall, row, planes)


def remove_elements(scene: Scene, idx) -> Scene:
    """The monomer scene without the mobile elements ``idx`` (vacancies)."""
    keep = np.ones(scene.n_mobile, dtype=bool)
    keep[np.asarray(idx, dtype=int)] = False
    return _monomers(
        scene.pos[: scene.n_mobile][keep],
        scene.pos[scene.n_mobile :],
        scene.row[keep],
        scene.planes,
    )


def jitter(scene: Scene, amplitude: float, seed: int) -> Scene:
    """Gaussian noise of standard deviation ``amplitude`` on the mobile elements."""
    rng = np.random.default_rng(seed)
    pos = scene.pos.copy()
    pos[: scene.n_mobile] += rng.normal(scale=amplitude, size=(scene.n_mobile, 2))
    return Scene(pos, scene.grain_of, scene.grain_start, scene.row, scene.planes)


def dimer_tiling(scene: Scene, seed: int) -> Scene:
    """Pair lattice neighbours of a monomer crystal into dimers along random lattice lines.

    Greedy random matching; unmatched sites stay monomers. Elements are reordered so each
    grain's elements are consecutive (the State's CSR layout).
    """
    rng = np.random.default_rng(seed)
    nm = scene.n_mobile
    mob = scene.pos[:nm]
    pairs = cKDTree(mob).query_pairs(A * 1.01, output_type="ndarray")
    nbrs: list[list[int]] = [[] for _ in range(nm)]
    for i, j in pairs:
        nbrs[i].append(j)
        nbrs[j].append(i)
    free = np.ones(nm, dtype=bool)
    grains: list[list[int]] = []
    for i in rng.permutation(nm):
        if not free[i]:
            continue
        cand = [j for j in nbrs[i] if free[j]]
        free[i] = False
        if cand:
            j = int(rng.choice(cand))
            free[j] = False
            grains.append([int(i), j])
        else:
            grains.append([int(i)])
    order = np.array([k for g in grains for k in g])
    sizes = np.array([len(g) for g in grains])
    gs = np.concatenate([[0], np.cumsum(sizes)])
    n_wall = scene.pos.shape[0] - nm
    return Scene(
        pos=np.concatenate([mob[order], scene.pos[nm:]]),
        grain_of=np.concatenate([np.repeat(np.arange(len(grains)), sizes), -np.ones(n_wall, int)]),
        grain_start=gs,
        row=scene.row[order],
        planes=scene.planes,
    )


def random_pile(n: int = 300, m: int = 20, seed: int = 0, steps: int = 1500) -> Scene:
    """A disordered, jammed pile: bidisperse disks (diameters a and 1.4 a, the usual 2D glass
    former, which cannot crystallise) relaxed by overdamped soft repulsion under gravity in a
    box with a rough floor and column walls, gravity switched off for the last 200 steps."""
    rng = np.random.default_rng(seed)
    w = m * A
    floor = np.stack([np.arange(m + 1) * A, np.zeros(m + 1)], axis=1)
    ys = np.arange(1, 40) * A
    wall = np.concatenate(
        [floor, np.stack([np.zeros_like(ys), ys], 1), np.stack([np.full_like(ys, w), ys], 1)]
    )
    diam = np.where(rng.random(n) < 0.5, A, 1.4 * A)
    d_all = np.concatenate([diam, np.full(wall.shape[0], A)])
    x = np.stack([rng.uniform(A, w - A, n), rng.uniform(A, 25.0, n)], axis=1)
    for step in range(steps):
        p = np.concatenate([x, wall])
        i, j = cKDTree(p).query_pairs(1.4 * A, output_type="ndarray").T
        keep = i < n
        i, j = i[keep], j[keep]
        r = p[j] - p[i]
        dist = np.linalg.norm(r, axis=1)
        f = (np.clip(0.5 * (d_all[i] + d_all[j]) - dist, 0.0, None) / dist)[:, None] * r
        force = np.zeros_like(x)
        np.add.at(force, i, -f)
        mj = j < n
        np.add.at(force, j[mj], f[mj])
        if step < steps - 200:
            force[:, 1] -= 0.02
        x += 0.5 * force
    return _monomers(x, wall, -np.ones(n, dtype=int))
