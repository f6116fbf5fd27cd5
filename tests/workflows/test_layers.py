"""The layout's other promise: imports point down the stages only (ARCHITECTURE.md, Layers).

engine ← study (and the protocol registry) ← execution ← archive ← analysis ←
plots / report / export ← bench ← cli. A module may import its own layer and any layer below;
an import upward is allowed only as one of ``EXCEPTIONS``, each with its reason. Every import
counts: module level, inside functions (the CLI's start-up imports) and under
``if TYPE_CHECKING`` (a type is a dependency too).
"""

from __future__ import annotations

import shutil
from pathlib import Path

from import_graph import import_graph, package_names

# bottom to top; a module belongs to the layer of the longest prefix that names it
LAYERS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("engine", ("engine",)),
    ("study", ("workflows.study", "workflows.protocols")),
    # outputs: the guarded writer, over execution's store and errors (run_study writes the
    # archive and its figure through it; the output stages write theirs)
    ("execution", ("workflows.execution", "workflows.outputs")),
    ("archive", ("workflows.archive",)),
    ("analysis", ("workflows.analysis",)),
    ("output", ("workflows.plots", "workflows.report", "workflows.export")),
    ("bench", ("bench",)),
    ("cli", ("workflows.cli",)),
)
# A package whose __init__ imports nothing of the project (``workflows`` and the stage
# packages: docstrings) is below every layer: ``from ..archive import dataset`` runs
# archive/__init__, which depends on nothing. One that imports (``engine``, ``workflows.cli``)
# is in the layer its name gives.
BELOW = -1

# (importer, imported): why the upward import is right. An exception grants that one module,
# not what it imports: the imported module's own imports, transitively, stay at or below the
# importer's layer, except modules that another exception grants at or below it (checked).
EXCEPTIONS: dict[tuple[str, str], str] = {
    ("workflows.protocols", "workflows.analysis.structure"):
        "the registry names the structure variables every case may archive (STRUCTURE_ATTRS); "
        "structure is a numpy/scipy leaf over engine.surface",
    ("workflows.execution.tasks", "workflows.analysis.structure"):
        "the worker analyses each case's packing where it has it (outputs.structure, a case "
        "output), rather than shipping packings back to be analysed",
    ("workflows.execution.execute", "workflows.archive.dataset"):
        "a run ends with its archive, also when it is stopped (README, What survives what): "
        "run_study writes it through archive.dataset, which itself reads only "
        "execution.records and study",
}


def layer_of(module: str, graph: dict[str, dict[str, int]], packages: set[str]) -> int:
    """Index in ``LAYERS`` of the layer holding ``module`` (``BELOW`` for an empty package)."""
    if module in packages and not graph[module]:
        return BELOW
    best, index = "", None
    for i, (_, prefixes) in enumerate(LAYERS):
        for p in prefixes:
            if (module == p or module.startswith(p + ".")) and len(p) > len(best):
                best, index = p, i
    if index is None:
        raise AssertionError(f"{module} is in no layer: add it to LAYERS in {__file__}")
    return index


def _reach(graph: dict[str, dict[str, int]], start: str) -> set[str]:
    seen: set[str] = set()
    todo = [start]
    while todo:
        for d in graph[todo.pop()]:
            if d not in seen:
                seen.add(d)
                todo.append(d)
    return seen


def violations(graph: dict[str, dict[str, int]], packages: set[str]) -> list[str]:
    """Every import that points up the layers and is not an exception, one line each."""
    def layer(m: str) -> int:
        return layer_of(m, graph, packages)

    def name(i: int) -> str:
        return LAYERS[i][0] if i != BELOW else "below the layers"

    granted: dict[str, int] = {}  # module → lowest layer an exception grants it to
    for m, d in EXCEPTIONS:
        granted[d] = min(granted.get(d, layer(m)), layer(m))
    out: list[str] = []
    for m, deps in sorted(graph.items()):
        for d, line in sorted(deps.items()):
            lm, ld = layer(m), layer(d)
            if ld <= lm or d.startswith(m + "."):  # down, sideways, or a package's own module
                continue
            if (m, d) not in EXCEPTIONS:
                out.append(f"{m} (line {line}, layer {name(lm)}) imports {d} (layer {name(ld)})")
                continue
            for r in sorted(_reach(graph, d)):
                if layer(r) > lm and granted.get(r, len(LAYERS)) > lm:
                    out.append(f"{m} imports {d} (an exception), which reaches {r} "
                               f"(layer {name(layer(r))}), above {name(lm)}")
    return out


def test_imports_point_down_the_layers():
    graph, packages = import_graph(nested=True), package_names()
    assert violations(graph, packages) == []
    # the graph is the real one (nested imports included): the CLI reaches its stages in
    # functions, and every module is in a layer (layer_of raises otherwise)
    assert "workflows.plots.figures" in graph["workflows.cli.main"]
    assert {layer_of(m, graph, packages) for m in graph} == {BELOW, *range(len(LAYERS))}


def test_every_exception_is_used():
    graph, packages = import_graph(nested=True), package_names()
    stale = [e for e in EXCEPTIONS if e[1] not in graph.get(e[0], {})]
    assert stale == [], "exceptions no import needs any more: remove them"
    assert all(layer_of(d, graph, packages) > layer_of(m, graph, packages)
               for m, d in EXCEPTIONS), "an exception that points sideways or down"


def test_a_planted_upward_import_is_caught(tmp_path: Path):
    """The check is not vacuous: a copy of the source with study importing a plot fails it,
    and so does an exception's target that starts importing upward."""
    root = Path(__file__).resolve().parents[2]
    for p in ("engine", "workflows", "bench"):
        shutil.copytree(root / p, tmp_path / p, ignore=shutil.ignore_patterns("__pycache__"))
    grid = tmp_path / "workflows" / "study" / "grid.py"
    grid.write_text(grid.read_text(encoding="utf-8") + "\n\ndef _f():\n"
                    "    from ..plots import figures  # noqa: F401\n", encoding="utf-8")
    structure = tmp_path / "workflows" / "analysis" / "structure.py"
    structure.write_text(structure.read_text(encoding="utf-8")
                         + "\nfrom ..archive import query  # noqa: E402, F401\n",
                         encoding="utf-8")
    found = violations(import_graph(tmp_path, nested=True), package_names(tmp_path))
    assert any(v.startswith("workflows.study.grid (line") and "workflows.plots.figures" in v
               for v in found), found
    assert any("workflows.analysis.structure (an exception), which reaches "
               "workflows.archive.query" in v for v in found), found
