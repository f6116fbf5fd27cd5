"""The tutorial notebook (``docs/tutorial.ipynb``) runs from its first cell to its last.

Executed in a real Jupyter kernel (nbclient, ipykernel) in a fresh folder, as a reader would run
it: a cell that raises fails the test, and with it ``.ci/run``. About a minute on two cores (the
study runs on a LocalCluster; the Numba cache is warmed first).
"""

from __future__ import annotations

from pathlib import Path

import nbformat
from nbclient import NotebookClient
from study_helpers import REPO, cli_env

TUTORIAL = REPO / "docs" / "tutorial.ipynb"


def test_the_tutorial_runs(tmp_path: Path):
    nb = nbformat.read(TUTORIAL, as_version=4)
    assert not any(c.get("outputs") for c in nb.cells if c.cell_type == "code"), (
        "docs/tutorial.ipynb is committed without outputs (clear them before committing)")
    client = NotebookClient(nb, timeout=600, kernel_name="python3",
                            resources={"metadata": {"path": str(tmp_path)}})
    client.execute(env=cli_env())  # a failing cell raises CellExecutionError here
    outputs = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs]
    assert not [o for o in outputs if o.output_type == "error"]
    # the figures were drawn inline, and the archive was written where the reader is
    assert sum("image/png" in o.get("data", {}) for o in outputs) >= 1
    assert (tmp_path / "runs" / "tutorial.nc").is_file()
    text = "".join(o.get("text", "") for o in outputs if o.output_type == "stream")
    assert "model.k_gg = 20 — allowed: the [model] keys" in text
    assert "identical in results" in text
