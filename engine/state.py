"""State: one mutable struct of arrays holding every element and grain (style §4.1).

Elements [0, n_mobile) belong to grains; elements [n_mobile, n_elem) are immobile wall
elements. Elements of grain g are grain_start[g]:grain_start[g+1] (CSR). All float arrays are
float64 and C-contiguous, all index arrays int64; ``__post_init__`` enforces it once, so the
kernels see one set of argument types and compile once.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from .errors import ParameterError
from .shapes import Shape

_FLOAT_FIELDS = (
    "pos", "vel", "body_offset", "com", "angle", "com_vel", "omega", "acc", "alpha",
    "mass", "inertia", "planes", "contact_xi", "plane_xi", "anchor_xi", "rest_time",
    "sleep_load",
)
_INT_FIELDS = ("grain_of", "grain_start", "wall_id", "contacts", "asleep")
# the contact history (static friction, kernels section 8): states saved before it existed
# have none, which is the state of a frictionless pile
HISTORY_FIELDS = ("contacts", "contact_xi", "plane_xi", "anchor_xi")
# sleeping (kernels section 10): states saved before it existed have none (every grain awake)
SLEEP_FIELDS = ("asleep", "rest_time", "sleep_load")


@dataclass(eq=False)
class State:
    """Positions and velocities of every element and grain (paper units).

    Attributes:
        pos: (n_elem, 2) element centres [length].
        vel: (n_elem, 2) element velocities [length/time]; walls 0 unless a protocol moves them.
        grain_of: (n_elem,) grain index, -1 for wall elements.
        grain_start: (n_grain + 1,) CSR offsets of each grain's elements.
        body_offset: (n_mobile, 2) element offsets in the grain frame [length].
        com: (n_grain, 2) centres of mass [length].
        angle: (n_grain,) orientation of the body frame [rad].
        com_vel: (n_grain, 2) centre-of-mass velocities [length/time].
        omega: (n_grain,) angular velocities [rad/time] (0 for single elements).
        acc: (n_grain, 2) accelerations of the last force evaluation [length/time^2] (verlet).
        alpha: (n_grain,) angular accelerations of the last force evaluation [rad/time^2].
        mass: (n_grain,) [mass].
        inertia: (n_grain,) [mass length^2].
        wall_id: (n_elem - n_mobile,) which wall each immobile element lines
            (0 floor, 1 left, 2 right, 3 top).
        planes: (n_plane, 3) flat walls n.x >= c as rows (n_x, n_y, c), e.g. a smooth floor.
        contacts: (n_contact, 2) element pairs (i < j; j may be a wall element) whose
            tangential spring is stretched (static friction; empty without).
        contact_xi: (n_contact,) their tangential slip xi along t = (-n_y, n_x), n the unit
            vector from i to j, since the contact formed or last slid [length].
        plane_xi: (n_mobile, n_plane) the same against each flat wall [length].
        anchor_xi: (n_mobile, 2) each element's displacement since its stick-slip plate anchor
            last slid [length].
        asleep: (n_grain,) sleeping (kernels section 10): 0 awake, 1 asleep, 2 asleep with
            its reference load still to be taken.
        rest_time: (n_grain,) how long an awake grain has met the sleep thresholds [time].
        sleep_load: (n_grain, 3) a sleeping grain's net force and torque when it fell asleep
            (its wake reference) [force], [force length].
        gravity_angle: theta of SPEC §1 [rad]; gravity is g (sin theta, -cos theta).
        time: simulated time [time].
        step: steps taken.
    """

    pos: NDArray[np.float64]
    vel: NDArray[np.float64]
    grain_of: NDArray[np.int64]
    grain_start: NDArray[np.int64]
    body_offset: NDArray[np.float64]
    com: NDArray[np.float64]
    angle: NDArray[np.float64]
    com_vel: NDArray[np.float64]
    omega: NDArray[np.float64]
    acc: NDArray[np.float64]
    alpha: NDArray[np.float64]
    mass: NDArray[np.float64]
    inertia: NDArray[np.float64]
    wall_id: NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, np.int64))
    planes: NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, 3)))
    contacts: NDArray[np.int64] = field(default_factory=lambda: np.zeros((0, 2), np.int64))
    contact_xi: NDArray[np.float64] = field(default_factory=lambda: np.zeros(0))
    plane_xi: NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, 0)))
    anchor_xi: NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, 2)))
    asleep: NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, np.int64))
    rest_time: NDArray[np.float64] = field(default_factory=lambda: np.zeros(0))
    sleep_load: NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, 3)))
    gravity_angle: float = 0.0
    time: float = 0.0
    step: int = 0

    def __post_init__(self) -> None:
        for name in _FLOAT_FIELDS:
            setattr(self, name, np.ascontiguousarray(getattr(self, name), dtype=np.float64))
        for name in _INT_FIELDS:
            setattr(self, name, np.ascontiguousarray(getattr(self, name), dtype=np.int64))
        self.planes = self.planes.reshape(-1, 3)
        self.contacts = self.contacts.reshape(-1, 2)
        n_elem = self.pos.shape[0]
        n_grain = self.grain_start.shape[0] - 1
        n_mobile = int(self.grain_start[-1])
        n_plane = self.planes.shape[0]
        if self.plane_xi.size == 0:
            self.plane_xi = np.zeros((n_mobile, n_plane))
        if self.anchor_xi.size == 0:
            self.anchor_xi = np.zeros((n_mobile, 2))
        if self.asleep.size == 0:
            self.asleep = np.zeros(n_grain, dtype=np.int64)
        if self.rest_time.size == 0:
            self.rest_time = np.zeros(n_grain)
        if self.sleep_load.size == 0:
            self.sleep_load = np.zeros((n_grain, 3))
        checks = {
            "pos": (self.pos.shape, (n_elem, 2)),
            "vel": (self.vel.shape, (n_elem, 2)),
            "grain_of": (self.grain_of.shape, (n_elem,)),
            "body_offset": (self.body_offset.shape, (n_mobile, 2)),
            "com": (self.com.shape, (n_grain, 2)),
            "angle": (self.angle.shape, (n_grain,)),
            "com_vel": (self.com_vel.shape, (n_grain, 2)),
            "omega": (self.omega.shape, (n_grain,)),
            "acc": (self.acc.shape, (n_grain, 2)),
            "alpha": (self.alpha.shape, (n_grain,)),
            "mass": (self.mass.shape, (n_grain,)),
            "inertia": (self.inertia.shape, (n_grain,)),
            "wall_id": (self.wall_id.shape, (n_elem - n_mobile,)),
            "contact_xi": (self.contact_xi.shape, (self.contacts.shape[0],)),
            "plane_xi": (self.plane_xi.shape, (n_mobile, n_plane)),
            "anchor_xi": (self.anchor_xi.shape, (n_mobile, 2)),
            "asleep": (self.asleep.shape, (n_grain,)),
            "rest_time": (self.rest_time.shape, (n_grain,)),
            "sleep_load": (self.sleep_load.shape, (n_grain, 3)),
        }
        for name, (got, want) in checks.items():
            if got != want:
                raise ParameterError("State", name, got, f"an array of shape {want}")
        self.gravity_angle = float(self.gravity_angle)
        self.time = float(self.time)
        self.step = int(self.step)

    @property
    def n_elem(self) -> int:
        return int(self.pos.shape[0])

    @property
    def n_mobile(self) -> int:
        return int(self.grain_start[-1])

    @property
    def n_grain(self) -> int:
        return int(self.grain_start.shape[0] - 1)

    @property
    def has_rotation(self) -> bool:
        """True when some grain has more than one element (rigid-body rotation needed)."""
        return bool(np.any(np.diff(self.grain_start) > 1))

    def grain_sizes(self) -> NDArray[np.int64]:
        return np.diff(self.grain_start)

    def copy(self) -> State:
        kw = {name: getattr(self, name).copy() for name in _FLOAT_FIELDS + _INT_FIELDS}
        return State(**kw, gravity_angle=self.gravity_angle, time=self.time, step=self.step)

    def to_arrays(self) -> dict[str, np.ndarray | float | int]:
        """Everything needed to continue the run exactly, as plain arrays and scalars."""
        out: dict[str, np.ndarray | float | int] = {
            name: getattr(self, name).copy() for name in _FLOAT_FIELDS + _INT_FIELDS
        }
        out["gravity_angle"] = self.gravity_angle
        out["time"] = self.time
        out["step"] = self.step
        return out

    @classmethod
    def from_arrays(cls, arrays: dict[str, np.ndarray | float | int]) -> State:
        names = (*_FLOAT_FIELDS, *_INT_FIELDS, "gravity_angle", "time", "step")
        missing = [n for n in names
                   if n not in arrays and n not in HISTORY_FIELDS + SLEEP_FIELDS]
        if missing:
            raise ParameterError("State", "from_arrays", sorted(arrays),
                                 f"arrays of every State field (State.to_arrays); missing: "
                                 f"{', '.join(missing)}")
        return cls(**{n: arrays[n] for n in names if n in arrays})  # type: ignore[arg-type]

    def wake_all(self) -> None:
        """Every grain awake, its rest time forgotten (sleeping, kernels section 10)."""
        self.asleep[:] = 0
        self.rest_time[:] = 0.0
        self.sleep_load[:] = 0.0

    def mobile_pos(self) -> NDArray[np.float64]:
        return self.pos[: self.n_mobile]


def build_state(
    shapes: list[Shape],
    coms: NDArray[np.float64],
    angles: NDArray[np.float64],
    wall_pos: NDArray[np.float64],
    wall_id: NDArray[np.int64],
    element_mass: float,
    radius: float,
    planes: NDArray[np.float64] | None = None,
) -> State:
    """Assemble a State at rest from grains (shape, centre, angle) and wall elements.

    Args:
        shapes: one Shape per grain.
        coms: (n_grain, 2) centres of mass [length].
        angles: (n_grain,) body-frame orientations [rad].
        wall_pos: (n_wall, 2) immobile element centres [length].
        wall_id: (n_wall,) wall label of each immobile element.
        element_mass: m [mass]; radius: r_g [length].
        planes: (n_plane, 3) flat walls, or None.
    """
    coms = np.asarray(coms, dtype=np.float64).reshape(-1, 2)
    angles = np.asarray(angles, dtype=np.float64).reshape(-1)
    if not (len(shapes) == coms.shape[0] == angles.shape[0]):
        raise ParameterError("build_state", "coms", coms.shape[0],
                             f"one centre and one angle per shape ({len(shapes)} shapes, "
                             f"{angles.shape[0]} angles)")
    # (size, mass, inertia) once per distinct shape object, and arrays filled at once when every
    # grain is the same object: a drop builds its state again for every grain it releases (the
    # per-grain Python work was 40 % of a 705-element drop's CPU time)
    n_grain = len(shapes)
    if shapes and all(sh is shapes[0] for sh in shapes):
        one = shapes[0]
        sizes = np.full(n_grain, one.n_elements, dtype=np.int64)
        masses = np.full(n_grain, one.mass(element_mass))
        inertias = np.full(n_grain, one.inertia(element_mass, radius))
        body = np.tile(one.offsets, (n_grain, 1))
    else:
        props: dict[int, tuple[int, float, float]] = {}
        for sh in shapes:
            if id(sh) not in props:
                props[id(sh)] = (sh.n_elements, sh.mass(element_mass),
                                 sh.inertia(element_mass, radius))
        per_grain = [props[id(sh)] for sh in shapes]
        sizes = np.array([t[0] for t in per_grain], dtype=np.int64)
        masses = np.array([t[1] for t in per_grain], dtype=np.float64)
        inertias = np.array([t[2] for t in per_grain], dtype=np.float64)
        body = np.concatenate([s.offsets for s in shapes]) if shapes else np.zeros((0, 2))
    grain_start = np.zeros(len(shapes) + 1, dtype=np.int64)
    np.cumsum(sizes, out=grain_start[1:])
    n_mobile = int(grain_start[-1])
    gidx = np.repeat(np.arange(len(shapes), dtype=np.int64), sizes)
    c, s = np.cos(angles)[gidx], np.sin(angles)[gidx]
    world = np.stack([c * body[:, 0] - s * body[:, 1], s * body[:, 0] + c * body[:, 1]], axis=1)
    mobile = coms[gidx] + world
    wall_pos = np.asarray(wall_pos, dtype=np.float64).reshape(-1, 2)
    pos = np.concatenate([mobile, wall_pos])
    n_elem = pos.shape[0]
    grain_of = np.concatenate([gidx, -np.ones(n_elem - n_mobile, dtype=np.int64)])
    return State(
        pos=pos,
        vel=np.zeros((n_elem, 2)),
        grain_of=grain_of,
        grain_start=grain_start,
        body_offset=body,
        com=coms.copy(),
        angle=angles.copy(),
        com_vel=np.zeros((n_grain, 2)),
        omega=np.zeros(n_grain),
        acc=np.zeros((n_grain, 2)),
        alpha=np.zeros(n_grain),
        mass=masses,
        inertia=inertias,
        wall_id=np.asarray(wall_id, dtype=np.int64),
        planes=np.zeros((0, 3)) if planes is None else planes,
    )
