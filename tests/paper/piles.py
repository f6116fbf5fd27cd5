"""The piles of the paper smoke tests: one case as a study runs it, through the public API.

A case of ``studies/table1.toml`` is ``engine.prepare`` with the scene's box, a linear n-mer
of touching elements and the preparation's settings (every other key at its default), the
structure analysis of the packing (``outputs.structure``) and ``engine.tilt`` with the study's
[protocol] (``aqs``, the default surface detector, ``max_angle = 70``); the values below are the
ones its archive holds for the same scene and seed (checked against ``repose run`` at 400
elements: seed 0 of the dropped monomers, Θs 20.75°, P_d bulk 0.144).
"""

from __future__ import annotations

from dataclasses import dataclass

from engine import Box, ContactParams, PrepareSettings, TiltSettings, linear_nmer, prepare, tilt
from workflows.analysis.structure import analyze_packing

R_G = ContactParams().radius  # the model's element radius (SPEC §1) [length]
TILT = TiltSettings(mode="aqs", max_angle=70.0)  # studies/table1.toml's [protocol]


@dataclass(frozen=True)
class Pile:
    """What a smoke test reads of one case."""

    theta_s: float  # Θs, the surface detector's (the default) [degree]
    theta_fraction: float  # the older fraction definition, from the same tilt [degree]
    p_d_bulk: float  # P_d without the layer at the walls [1]


def pile(aspect: int, method: str, n_elements: int, width: float, height: float, seed: int,
         tilted: bool = True) -> Pile:
    """Prepare one pile of linear n-mers (``aspect`` elements), analyse it, tilt it (unless
    ``tilted`` is False: the angles are then NaN)."""
    packing = prepare(Box(width, height), linear_nmer(aspect, 2 * R_G),
                      settings=PrepareSettings(method=method, n_elements=n_elements), seed=seed)
    structure = analyze_packing(packing)
    if not tilted:
        return Pile(float("nan"), float("nan"), structure.p_d_bulk)
    res = tilt(packing, settings=TILT)
    return Pile(res.theta_s, res.theta_fraction, structure.p_d_bulk)
