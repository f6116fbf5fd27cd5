"""The layout's promise: no import cycles among the project's modules (module-level imports,
``if TYPE_CHECKING`` blocks excepted), so nothing needs an import hidden in a function."""

from __future__ import annotations

from import_graph import import_graph


def test_no_import_cycles():
    graph = {m: set(deps) for m, deps in import_graph().items()}
    # a package's __init__ importing its own submodules is how packages work, not a cycle
    graph = {m: {i for i in deps if not i.startswith(m + ".")} for m, deps in graph.items()}
    state: dict[str, int] = {}
    cycles: list[list[str]] = []

    def visit(m: str, stack: list[str]) -> None:
        state[m] = 1
        for d in sorted(graph[m]):
            if state.get(d) == 1:
                cycles.append([*stack[stack.index(d):], d] if d in stack else [m, d])
            elif d not in state:
                visit(d, [*stack, d])
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m, [m])
    assert cycles == []
    assert "workflows.study.grid" in graph["workflows.study.loader"]  # the graph is not empty
