"""repose workflows: study files, grids, execution, archives, analyses, plots and the CLI.

Light at import: neither dask nor matplotlib is imported here.
"""
