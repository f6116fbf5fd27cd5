"""The project's import graph, read from the source with ``ast`` (nothing is imported).

Shared by the cycle test (module-level imports) and the layer test (every import, those inside
functions and ``if TYPE_CHECKING`` blocks too).
"""

from __future__ import annotations

import ast
from pathlib import Path

from study_helpers import REPO

PACKAGES = ("engine", "workflows", "bench")


def module_name(path: Path, root: Path = REPO) -> str:
    """Dotted name of a source file under ``root`` (a package's ``__init__`` is the package)."""
    parts = list(path.relative_to(root).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imports(path: Path, name: str, *, nested: bool = False) -> dict[str, int]:
    """Project modules the file imports, each with the line of its first import.

    ``nested=False``: module-level statements only (not under ``if TYPE_CHECKING`` or in a
    function). ``from a import b`` counts as importing ``a`` and ``a.b`` (``b`` may be a module).
    """
    package = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
    out: dict[str, int] = {}
    tree = ast.parse(path.read_text(encoding="utf-8"))
    for node in ast.walk(tree) if nested else tree.body:
        names: list[str] = []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                up = package.split(".")
                base = ".".join(up[:len(up) - node.level + 1] + ([base] if base else []))
            names = [base, *(f"{base}.{a.name}" for a in node.names)]
        for m in names:
            if m.split(".")[0] in PACKAGES:
                out.setdefault(m, node.lineno)
    return out


def module_files(root: Path = REPO) -> dict[str, Path]:
    """Every module of the project's packages under ``root``, by dotted name."""
    files = [f for p in PACKAGES for f in (root / p).rglob("*.py")]
    return {module_name(f, root): f for f in files}


def package_names(root: Path = REPO) -> set[str]:
    """The modules that are packages (an ``__init__.py``)."""
    return {m for m, f in module_files(root).items() if f.name == "__init__.py"}


def import_graph(root: Path = REPO, *, nested: bool = False) -> dict[str, dict[str, int]]:
    """Module → {project module it imports: line}, itself and names that are not modules left
    out."""
    modules = module_files(root)
    return {m: {i: line for i, line in imports(f, m, nested=nested).items()
                if i in modules and i != m}
            for m, f in modules.items()}
