"""repose engine: the granular model of Olson, Reichhardt, McCloskey & Zieve in Numba.

Public API (no I/O, no study files). See SPEC §1 for the model and its interpretations.
"""

from .collapsing import (
    CollapseResult,
    CollapseSettings,
    collapse,
    collapse_use,
    flank_slope,
    spectral_peak,
)
from .compile import KernelUse, minimize_use, run_use, warm_up
from .detection import DETECTOR_KINDS, AvalancheDetector, Detectors, DetectorSettings
from .errors import EngineError, ParameterError, StepTooLarge, Unstable
from .minimization import MinimizeResult, MinimizeSettings, minimize
from .params import DYNAMICS, INTEGRATORS, ContactParams, RunParams
from .preparation import (
    METHODS,
    PREP_INTEGRATORS,
    Packing,
    PrepareInfo,
    PrepareSettings,
    check_preparation,
    check_scene,
    grain_length,
    preparation_run,
    preparation_use,
    prepare,
    surface_profile,
)
from .scene import Box, check_lining, wall_elements
from .shapes import Shape, bent_trimer, linear_nmer
from .simulation import Counters, Energies, Simulation, Status
from .stability import check_dt, critical_dt, pair_contact, tangential_decay_rate, wall_contact
from .state import State, build_state
from .tilting import (
    TILT_MODES,
    TiltFailureResult,
    TiltResult,
    TiltSettings,
    TiltStates,
    check_quasi_static,
    check_tilt,
    failure_measures,
    tilt,
    tilt_failure,
    tilt_run,
    tilt_use,
)

__all__ = [
    "DETECTOR_KINDS",
    "DYNAMICS",
    "INTEGRATORS",
    "METHODS",
    "PREP_INTEGRATORS",
    "TILT_MODES",
    "AvalancheDetector",
    "Box",
    "CollapseResult",
    "CollapseSettings",
    "ContactParams",
    "Counters",
    "DetectorSettings",
    "Detectors",
    "Energies",
    "EngineError",
    "KernelUse",
    "MinimizeResult",
    "MinimizeSettings",
    "Packing",
    "ParameterError",
    "PrepareInfo",
    "PrepareSettings",
    "RunParams",
    "Shape",
    "Simulation",
    "State",
    "Status",
    "StepTooLarge",
    "TiltFailureResult",
    "TiltResult",
    "TiltSettings",
    "TiltStates",
    "Unstable",
    "bent_trimer",
    "build_state",
    "check_dt",
    "check_lining",
    "check_preparation",
    "check_quasi_static",
    "check_scene",
    "check_tilt",
    "collapse",
    "collapse_use",
    "critical_dt",
    "failure_measures",
    "flank_slope",
    "grain_length",
    "linear_nmer",
    "minimize",
    "minimize_use",
    "pair_contact",
    "preparation_run",
    "preparation_use",
    "prepare",
    "run_use",
    "spectral_peak",
    "surface_profile",
    "tangential_decay_rate",
    "tilt",
    "tilt_failure",
    "tilt_run",
    "tilt_use",
    "wall_contact",
    "wall_elements",
    "warm_up",
]
