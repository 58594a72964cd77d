"""The tutorials in notebooks/: committed without outputs, and each runs top to bottom.

Executing them needs nbclient, nbformat and ipykernel (the `test` extra); the run uses the
interpreter running pytest as its kernel, from the repository root.
"""

from __future__ import annotations

import os
import sys
import time

import pytest

nbformat = pytest.importorskip("nbformat")

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
NB_DIR = os.path.join(ROOT, "notebooks")
NOTEBOOKS = sorted(f for f in os.listdir(NB_DIR) if f.endswith(".ipynb")) if os.path.isdir(NB_DIR) else []
EXPECTED = {"01_ds_modulation.ipynb", "02_functional_api.ipynb", "03_pushing.ipynb"}
# Per cell: the slowest cell (the pushing reproduction, compiling MJX) takes ~1 min on a
# shared 2-core CPU; the cap is a hang guard, not a timing.
CELL_TIMEOUT = 600  # s


def _read(name):
    return nbformat.read(os.path.join(NB_DIR, name), as_version=4)


def test_the_three_tutorials_exist():
    assert EXPECTED <= set(NOTEBOOKS), sorted(NOTEBOOKS)


@pytest.mark.parametrize("name", NOTEBOOKS)
def test_committed_notebook_is_stripped(name):
    nb = _read(name)
    nbformat.validate(nb)
    dirty = [i for i, c in enumerate(nb.cells) if c.cell_type == "code"
             and (c.get("outputs") or c.get("execution_count") is not None)]
    assert not dirty, f"{name}: cells {dirty} carry outputs or execution counts; strip them before committing"


@pytest.mark.parametrize("name", NOTEBOOKS)
def test_notebook_ends_by_saying_what_it_shows(name):
    nb = _read(name)
    assert nb.cells[-1].cell_type == "markdown" and "what this shows" in nb.cells[-1].source.lower()
    assert nb.cells[-2].cell_type == "code"  # the final figure, right before the words


@pytest.mark.slow
@pytest.mark.parametrize("name", NOTEBOOKS)
def test_notebook_runs(name):
    nbclient = pytest.importorskip("nbclient")
    pytest.importorskip("ipykernel")
    nb = _read(name)
    client = nbclient.NotebookClient(nb, timeout=CELL_TIMEOUT, kernel_name="python3",
                                     resources={"metadata": {"path": ROOT}})
    t0 = time.perf_counter()
    client.execute()  # raises CellExecutionError on the first failing cell
    wall = time.perf_counter() - t0
    sys.stdout.write(f"\n{name}: executed in {wall:.0f} s\n")
    errors = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])
              if o.get("output_type") == "error"]
    assert not errors
    last_code = [c for c in nb.cells if c.cell_type == "code"][-1]
    assert any("image/png" in o.get("data", {}) for o in last_code.outputs), \
        f"{name}: the last code cell should draw the closing figure"
