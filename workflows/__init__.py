"""repose workflows: study files in, netCDF archives out.

Light at import: neither the engine nor dask, xarray or matplotlib is imported here. The
subpackages are the stages a study goes through (see ARCHITECTURE.md)::

    study/      load_study(path, overrides)   TOML → validated Study; the grid's cases, each a
                                              typed CaseSpec with its identity
    protocols   the protocol registry          name → settings, result, run function, cost
    execution/  run_study(study, archive)      dask: run_stage / run_case on CaseSpecs,
                                              persisted one by one (store, packings)
    archive/    build_dataset, query           store → one xarray Dataset → netCDF
    analysis/   structure, ordering, robustness, convergence, reference
    plots/      figures and packing pictures
    api         the Python API below           what the command does, from a notebook
    cli/        the ``repose`` command

The Python API (``workflows.api``; its names are loaded here on first use, so that
``import workflows`` stays light)::

    import workflows
    study = workflows.load_study("studies/quick.toml", {"grid.seed": 2})
    print(workflows.estimate(study))             # what repose validate prints
    ds = workflows.run(study)                    # an xarray.Dataset: runs/quick.nc
    ds.theta_s.mean("seed")                      # plain xarray
    workflows.plot_phase(ds, x="aspect", y="preparation")   # matplotlib Axes
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # for type checkers; at run time __getattr__ loads them on first use
    from .api import (
        ParameterError,
        StudyError,
        StudyErrors,
        compare,
        estimate,
        load_study,
        open_archive,
        plot_line,
        plot_packing,
        plot_phase,
        query,
        robustness,
        run,
    )

__all__ = [
    "ParameterError",
    "StudyError",
    "StudyErrors",
    "compare",
    "estimate",
    "load_study",
    "open_archive",
    "plot_line",
    "plot_packing",
    "plot_phase",
    "query",
    "robustness",
    "run",
]


def __getattr__(name: str) -> Any:
    """The names of ``__all__``, from ``workflows.api`` when first used (PEP 562): it imports
    the engine (numba), which ``import workflows`` (and ``repose --help``) should not."""
    if name not in __all__:
        raise AttributeError(f"module 'workflows' has no attribute {name!r}")
    from . import api

    value = getattr(api, name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted([*globals(), *__all__])
