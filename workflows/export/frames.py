"""The piles of one archived case, recomputed: prepared, just before and after Θs, collapse frames.

Contract: ``locate(archive, where, store)`` finds the one case the ``--where`` selection names
and rebuilds its ``CaseSpec`` from the study text the archive keeps (``study_text`` and
``study_overrides``, provenance); ``case_frames(located, what)`` returns the ``xyz.Frame`` s of
that pile. The prepared packing comes from the store (``packings/<stage id>.nc``) when there is
one, else it is prepared again; the tilt states and the collapse frames are recomputed by
``engine.tilt_run`` and ``engine.collapse`` from the packing. Both are deterministic (the seed is
part of the case, the kernels are serial), so the recomputed piles are the ones the run saw,
as long as the code is the one that wrote the archive: ``Located.same_code`` says whether the
rebuilt case id equals the archived one (``identity``: it includes the code version). Which
states a case has is its protocol's (``Protocol.export``, ``Protocol.animate``):
``require_state`` refuses the others, naming the protocols that have them.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

import engine

from .. import protocols
from ..archive.dataset import open_archive
from ..archive.query import QueryError, select
from ..execution.packings import load_packing
from ..execution.store import Store, default_store
from ..study.grid import Case
from ..study.loader import loads_study
from .xyz import Frame

if TYPE_CHECKING:
    import xarray as xr

# 'prepared' (the packing) is every case's; the others are the protocols' (``Protocol.export``)
WHAT: tuple[str, ...] = ("prepared", *protocols.EXPORT_STATES)


@dataclass(frozen=True)
class Located:
    """One archived case, rebuilt.

    Attributes:
        case: the rebuilt case (grid point, CaseSpec, ids under this code).
        archived_id: the case id the archive holds for that grid point.
        packing_file: the stored packing used, or None when it was prepared again.
        packing: the prepared pile.
    """

    case: Case
    archived_id: str
    packing_file: Path | None
    packing: engine.Packing

    @property
    def same_code(self) -> bool:
        return self.case.case_id == self.archived_id


def _grid_index(full: xr.Dataset, sel: Any, dims: tuple[str, ...]) -> tuple[int, ...]:
    idx = []
    for d in dims:
        if sel.sizes.get(d, 1) != 1:
            raise QueryError(f"--where selects {sel.sizes[d]} values of '{d}'; allowed: exactly "
                             f"one case (give --where {d}=VALUE; values: "
                             + ", ".join(str(v) for v in full[d].values) + ")")
        hits = np.flatnonzero(np.asarray(full[d].values) == np.asarray(sel[d].values).ravel()[0])
        idx.append(int(hits[0]))
    return tuple(idx)


def locate(archive: str | Path, where: Mapping[str, str], store: str | Path | None) -> Located:
    """The case of ``archive`` that ``where`` selects, with its packing (see the module doc).

    Raises:
        QueryError: the selection is not exactly one case, or the archive has no study text.
    """
    full = open_archive(archive)
    text = full.attrs.get("study_text")
    if not text:
        raise QueryError(f"{archive}: no study_text attribute; allowed: archives written by "
                         "repose run (they keep the study they ran)")
    overrides = [o for o in str(full.attrs.get("study_overrides", "")).split("\n") if o]
    study = loads_study(str(text), file=str(full.attrs.get("study_file", archive)),
                        overrides=overrides, as_archived=True)
    index = _grid_index(full, select(full, where), study.grid.dims)
    case = next(c for c in study.cases if c.index == index)
    archived = str(np.asarray(full["case_id"].values)[index]) if index else str(
        full["case_id"].values)
    path = Store.at(store or default_store(archive)).packing_path(case.stage_id)
    spec = case.spec
    if path.exists():
        packing = engine.Packing.from_arrays(dict(load_packing(path).arrays or {}))
        return Located(case, archived, path, packing)
    packing = engine.prepare(spec.box, spec.shape, spec.contact, spec.run, spec.prepare,
                             spec.seed)
    return Located(case, archived, None, packing)


def state_frame(state: engine.State, box: engine.Box, radius: float,
                info: Mapping[str, float | int | str]) -> Frame:
    """Every element of a state (grains and walls) as a Frame."""
    grain = state.grain_of.copy()
    orient = np.where(grain >= 0, state.angle[np.maximum(grain, 0)], 0.0)
    return Frame(state.pos.copy(), state.vel.copy(), grain, orient, radius,
                 (float(box.width), float(box.height)), dict(info))


def require_state(located: Located, kind: protocols.StateKind, state: str,
                  command: str, why: str = "") -> None:
    """Refuse a state the located case's protocol does not have (``Protocol.export`` or
    ``.animate``).

    Args:
        located: the case.
        kind: 'export' or 'animate'.
        state: the state asked for.
        command: what asked, for the message ('--what collapse', 'plot collapse').
        why: what the state is, in words, appended to the allowed values.

    Raises:
        QueryError: naming the case's protocol and the protocols that have the state.
    """
    p = located.case.spec.protocol
    if state not in p.states(kind):
        having = ", ".join(protocols.with_state(kind, state)) or "none"
        raise QueryError(f"{command}: the case's protocol is '{p.name}'; allowed: protocols "
                         f"with state '{state}': {having}{f' ({why})' if why else ''}")


def case_frames(located: Located, what: str) -> list[Frame]:
    """The frames of a located case: one for 'prepared', 'before' and 'after'; every sample of
    every trajectory window for 'collapse' (mobile elements only: the window keeps those)."""
    if what not in WHAT:
        raise QueryError(f"--what {what!r}; allowed: " + ", ".join(WHAT))
    spec = located.case.spec
    pk = located.packing
    r = float(spec.contact.radius)
    label = located.case.label()
    if what == "prepared":
        return [state_frame(pk.state, pk.box, r, {"frame": "prepared", "case": label,
                                                  "Time": float(pk.state.time)})]
    require_state(located, "export", what, f"--what {what}")
    if what in ("before", "after"):  # the tilt's states (engine.tilt_run)
        result, states = engine.tilt_run(pk, spec.contact, spec.run,
                                         spec.settings_as(engine.TiltSettings))
        st = states.before if what == "before" else states.after
        theta = result.theta_stable if what == "before" else result.theta_s
        return [state_frame(st, pk.box, r, {
            "frame": what, "case": label, "theta": float(theta),
            "gravity_angle_deg": float(np.degrees(st.gravity_angle)),
            "theta_s": float(result.theta_s), "Time": float(st.time)})]
    # the state 'collapse': the trajectory windows of the collapse protocol
    settings = spec.settings_as(engine.CollapseSettings)
    res = engine.collapse(pk, spec.contact, spec.run, settings)
    n_mobile = pk.state.n_mobile
    grain = pk.state.grain_of[:n_mobile].copy()
    dt = float(spec.run.dt)
    every = max(1, round(settings.window_every / dt)) * dt  # as the engine samples
    frames = []
    for k, (pos, vel, ang) in enumerate(zip(res.windows, res.window_velocities,
                                            res.window_angles, strict=True)):
        for j in range(pos.shape[0]):
            frames.append(Frame(pos[j], vel[j], grain, ang[j][grain], r,
                                (float(pk.box.width), float(pk.box.height)),
                                {"frame": "collapse", "case": label, "window": k,
                                 "Time": round(res.window_times[k] / dt) * dt + j * every}))
    return frames
