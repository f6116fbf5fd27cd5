"""repose benchmarks: performance and accuracy measurements, run as ``repose bench NAME``.

Not part of the pipeline (``workflows``) and not imported by it except for the one CLI entry
(``bench.cli.add_bench_parser``). Each module measures one thing and registers in
``bench.cli.COMMANDS`` (its name and one-line help); ``bench.common`` holds the shared helpers
(provenance, timers, scenes, JSON output). Results and their write-ups live in ``benchmarks/``
at the repository root.

A benchmark module is imported only when its command is parsed (``bench.cli``), and imports
the engine and the pipeline inside the functions that use them: ``repose bench NAME --help``
should not wait for numba.
"""
