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


class ParameterError(EngineError, ValueError):
    """A parameter value an engine object refuses.

    The message is ``Owner.name = value; allowed: …``; the attributes let a caller (the study
    layer) name its own key for the field without reading the text.

    Attributes:
        owner: the class whose field it is ('ContactParams', 'TiltSettings', 'State', …), or
            the function whose argument it is ('delaunay_neighbors', 'build_state').
        name: the field (or argument) name.
        value: the refused value.
        allowed: what would be accepted: a sentence, or the tuple of a choice field's values.
    """

    def __init__(self, owner: str, name: str, value: object,
                 allowed: str | tuple[str, ...]) -> None:
        self.owner = owner
        self.name = name
        self.value = value
        self.allowed = allowed
        super().__init__(f"{owner}.{name} = {value!r}; allowed: {self.allowed_text}")

    @property
    def allowed_text(self) -> str:
        """``allowed`` as the message shows it (a choice tuple in Python notation)."""
        return self.allowed if isinstance(self.allowed, str) else repr(self.allowed)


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
