"""The store's layout has one home: ``Store`` names every path under a store's root; no module
of workflows/ or bench/ joins a store folder's name onto a path itself."""

from __future__ import annotations

import ast

from study_helpers import REPO

from workflows.execution import store as store_module
from workflows.execution.store import Store, default_store

FOLDERS = {store_module.CASES_DIR, store_module.PACKINGS_DIR, store_module.LOCKS_DIR,
           store_module.CORRUPT_DIR}


def _joins(path: str) -> list[tuple[int, str]]:
    """(line, name) of every ``x / "name"`` with a store folder's name in a module."""
    tree = ast.parse((REPO / path).read_text(encoding="utf-8"))
    return [(n.lineno, n.right.value) for n in ast.walk(tree)
            if isinstance(n, ast.BinOp) and isinstance(n.op, ast.Div)
            and isinstance(n.right, ast.Constant) and n.right.value in FOLDERS]


def test_no_store_path_outside_store() -> None:
    found = {}
    for package in ("workflows", "bench"):
        for f in sorted((REPO / package).rglob("*.py")):
            rel = str(f.relative_to(REPO))
            if rel == "workflows/execution/store.py":
                continue
            hits = [(line, name) for line, name in _joins(rel)
                    if not (rel == "bench/theta.py" and name == "packings")]  # its own cache
            if hits:
                found[rel] = hits
    assert found == {}, f"store paths spelled outside Store: {found}"


def test_layout(tmp_path) -> None:
    st = Store.at(tmp_path / "s")
    assert not st.exists() and not (tmp_path / "s").exists()  # looking makes nothing
    assert st.record_files() == [] and st.packing_files() == [] and st.done_ids() == set()
    st = Store(tmp_path / "s")
    assert st.exists() and st.locks_dir.is_dir() and st.packings_dir.is_dir()
    assert st.path("a") == st.cases_dir / "a.json"
    assert st.packing_path("b") == st.packings_dir / "b.nc"
    assert st.lock_path("c").parent == st.locks_dir
    (st.cases_dir / ".a.json.1.tmp").write_text("{}")
    st.path("a").write_text("{}")
    assert st.record_files() == [st.path("a")] and st.done_ids() == {"a"}
    assert st.set_aside("a") is not None and list(st.corrupt_dir.glob("a.*.json"))
    assert default_store(tmp_path / "x.nc") == (tmp_path / "store").resolve()
