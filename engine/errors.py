"""Engine errors and domain outcomes.

Every message names the thing, its value and what is allowed.
"""

from __future__ import annotations


class EngineError(Exception):
    """Base class of every error the engine raises."""


class StepTooLarge(EngineError, ValueError):
    """A time step beyond the computed stability limit (SPEC §1, time step)."""

    def __init__(self, dt: float, limit: float, integrator: str, detail: str = "") -> None:
        self.dt = dt
        self.limit = limit
        self.integrator = integrator
        scheme = ("the overdamped dynamics" if integrator == "overdamped"
                  else f"integrator '{integrator}'")
        msg = (
            f"dt = {dt:g} is beyond the stability limit dt_max = {limit:.4g} of {scheme} "
            f"for these parameters; allowed: 0 < dt < {limit:.4g}"
        )
        if detail:
            msg += f" ({detail})"
        super().__init__(msg)


class Unstable(EngineError):
    """A run stopped because it blew up (non-finite values, overlap, energy growth).

    Attributes:
        reason: short code: 'nonfinite', 'overlap', 'energy_growth' or 'noconverge' (the
            overdamped velocity solve).
        step: step at which it was detected.
        diagnosis: a sentence saying what was seen and what to change.
    """

    def __init__(self, reason: str, step: int, diagnosis: str) -> None:
        self.reason = reason
        self.step = step
        self.diagnosis = diagnosis
        super().__init__(f"unstable ({reason}) at step {step}: {diagnosis}")
