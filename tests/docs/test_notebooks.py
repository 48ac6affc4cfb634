"""Every jupytext notebook (a ``.md`` file whose YAML front matter has a ``jupytext:`` key) under
docs/ and examples/ executes from top to bottom in a fresh folder with a python3 kernel: a
tutorial whose cells no longer run fails here, not in a reader's hands."""

import os
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]

jupytext = pytest.importorskip("jupytext", reason="jupytext is not installed (the test extra)")
nbclient = pytest.importorskip("nbclient", reason="nbclient is not installed (the test extra)")
pytest.importorskip("ipykernel", reason="ipykernel is not installed (the test extra)")

FRONT_MATTER = re.compile(r"\A---\n(.*?)\n---\n", re.DOTALL)


def is_notebook(path):
    """True for a markdown file whose front matter declares jupytext (a notebook, not a page)."""
    head = FRONT_MATTER.match(path.read_text(encoding="utf-8"))
    return bool(head) and re.search(r"^jupytext:", head.group(1), re.MULTILINE) is not None


NOTEBOOKS = sorted(p for folder in ("docs", "examples") for p in (ROOT / folder).rglob("*.md")
                   if is_notebook(p))


def test_the_tutorial_is_a_notebook():
    assert ROOT / "docs" / "tutorial.md" in NOTEBOOKS
    assert not is_notebook(ROOT / "docs" / "guarantees.md")


@pytest.mark.slow
@pytest.mark.parametrize("path", NOTEBOOKS, ids=[str(p.relative_to(ROOT)) for p in NOTEBOOKS])
def test_notebook_executes(path, tmp_path, monkeypatch):
    # the kernel inherits the environment: it imports this checkout's generator
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join(filter(None, [str(ROOT), os.environ.get("PYTHONPATH")])))
    notebook = jupytext.read(path)
    assert notebook.metadata["kernelspec"]["language"] == "python"
    code = [c for c in notebook.cells if c.cell_type == "code"]
    assert code, f"{path.name}: no code cell"
    client = nbclient.NotebookClient(notebook, timeout=900, kernel_name="python3",
                                     resources={"metadata": {"path": str(tmp_path)}})
    client.execute()       # raises CellExecutionError naming the cell that failed
    errors = [o for c in code for o in c.get("outputs", []) if o.get("output_type") == "error"]
    assert not errors
