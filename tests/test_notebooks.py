"""The research notebooks in ``experiments/`` run end to end at their smallest size.

Each notebook has one cell tagged ``parameters`` (papermill style); the test appends ``SIZE = "tiny"``
and ``OUT = <a temporary folder>`` to that cell's source, executes the notebook in a fresh
``python3`` kernel (this interpreter's ipykernel) with this process's environment — so the kernel
shares the test render cache ``DIFFTRANS_CACHE`` and the JAX compilation cache set up in
``conftest.py`` — and fails on any cell error, including the checks each notebook ends with.
The four notebooks together take about 1.5–2 minutes on 2 CPU cores with empty caches (under a
minute and a half with warm ones).
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import pytest

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")
nbclient_exceptions = pytest.importorskip("nbclient.exceptions")
pytest.importorskip("ipykernel")

ROOT = Path(__file__).resolve().parents[1]
NB_DIR = ROOT / "experiments"
NOTEBOOKS = ("claim_table.ipynb", "speed_vs_accuracy.ipynb", "failure_modes.ipynb",
             "fit_your_own_mesh.ipynb")
CELL_TIMEOUT_S = 600
# a generous ceiling for one notebook at SIZE "tiny" (cold caches take ~20-45 s each here): a tiny
# preset that grows past it is no longer tiny
NOTEBOOK_BUDGET_S = 300


def _read(name: str):
    return nbformat.read(NB_DIR / name, as_version=4)


def _parameters_cell(nb):
    cells = [c for c in nb.cells if "parameters" in c.get("metadata", {}).get("tags", [])]
    assert len(cells) == 1, f"expected exactly one cell tagged 'parameters', found {len(cells)}"
    return cells[0]


def inject_parameters(nb, **params):
    """Rewrite the tagged cell: its own assignments, then the overrides (they win)."""
    cell = _parameters_cell(nb)
    lines = [f"{k} = {v!r}" for k, v in params.items()]
    cell.source = cell.source.rstrip() + "\n\n# injected by tests/test_notebooks.py\n" + "\n".join(lines) + "\n"
    return nb


@pytest.mark.parametrize("name", NOTEBOOKS)
def test_notebook_is_clean(name):
    """Stored without outputs, for the python3 kernel, with a parameters cell offering SIZE tiny."""
    nb = _read(name)
    nbformat.validate(nb)
    assert nb.metadata.get("kernelspec", {}).get("name") == "python3"
    for i, cell in enumerate(nb.cells):
        if cell.cell_type == "code":
            assert not cell.outputs, f"cell {i} has stored outputs; clear them before saving"
            assert cell.execution_count is None, f"cell {i} has an execution count"
    params = _parameters_cell(nb)
    assert nb.cells.index(params) <= 2, "the parameters cell should come first (after the title)"
    assert "SIZE" in params.source and "OUT" in params.source
    assert any('"tiny"' in c.source for c in nb.cells if c.cell_type == "code"), "no tiny preset"


@pytest.mark.slow
@pytest.mark.parametrize("name", NOTEBOOKS)
def test_notebook_runs_tiny(name, tmp_path):
    nb = inject_parameters(_read(name), SIZE="tiny", OUT=str(tmp_path / "out"))
    cwd = tmp_path / "cwd"  # the kernel's working directory: it must stay empty
    cwd.mkdir()
    client = nbclient.NotebookClient(nb, kernel_name="python3", timeout=CELL_TIMEOUT_S,
                                     allow_errors=False, resources={"metadata": {"path": str(cwd)}})
    t0 = time.perf_counter()
    try:
        client.execute(env=dict(os.environ))
    except nbclient_exceptions.CellExecutionError as exc:  # the cell's traceback is in the message
        pytest.fail(f"{name}: a cell failed:\n{exc}", pytrace=False)
    seconds = time.perf_counter() - t0
    print(f"{name}: executed in {seconds:.1f} s")
    assert seconds < NOTEBOOK_BUDGET_S, f"{name} took {seconds:.0f} s at SIZE tiny"
    errors = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs if o.output_type == "error"]
    assert not errors, errors
    out = tmp_path / "out"
    assert out.is_dir() and any(out.rglob("*.png")), f"{name} wrote no figure under OUT"
    # every output went under OUT: nothing was written relative to the working directory
    assert not any(cwd.iterdir()), sorted(p.name for p in cwd.iterdir())
