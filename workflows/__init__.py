"""repose workflows: study files, grids, execution, archives, analyses, plots and the CLI.

Light at import: neither dask nor matplotlib (nor xarray) is imported here; each module imports
what it needs when it is used.

A study goes through the modules in this order::

    study.load_study(path, overrides)    TOML → typed, validated Study (every problem reported)
      grid                               axes → cases, each with its identity (identity)
    execute.run_study(study, archive)    dask: stages (cases.run_stage, packings) and cases
                                         (cases.run_case), persisted one by one (store)
      archive                            store → one xarray Dataset → netCDF (provenance)
    query / plots / robustness           read the archive

From Python, three lines::

    from workflows.query import query_archive
    df = query_archive("runs/quick.nc", where={"preparation": "lattice"}, mean_over=["seed"])
    print(df)
"""
