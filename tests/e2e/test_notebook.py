"""examples/notebook.md (jupytext markdown) runs from top to bottom in a python3 kernel: every
cell, its asserts included (to_control against frozen, the LFT against closed_loop, Li2's
disturbance rejection)."""

from __future__ import annotations

import os

import pytest
from testkit import ROOT

NOTEBOOK = ROOT / "examples" / "notebook.md"


def test_the_notebook_is_jupytext_markdown_with_a_python3_kernel():
    head = NOTEBOOK.read_text().split("---\n")[1]
    assert "jupytext:" in head and "format_name: markdown" in head
    assert "name: python3" in head


@pytest.mark.slow
def test_the_example_notebook_runs(tmp_path):
    jupytext = pytest.importorskip("jupytext")
    nbclient = pytest.importorskip("nbclient")
    pytest.importorskip("ipykernel")
    notebook = jupytext.read(NOTEBOOK)
    assert notebook.metadata["kernelspec"]["name"] == "python3"
    # the kernel imports generator from this checkout whether or not it is installed
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(
        [str(ROOT), *filter(None, [os.environ.get("PYTHONPATH")])])}
    client = nbclient.NotebookClient(notebook, timeout=600, kernel_name="python3",
                                     resources={"metadata": {"path": str(ROOT / "examples")}})
    old = dict(os.environ)
    os.environ.update(env)
    try:
        client.execute()
    finally:
        os.environ.clear()
        os.environ.update(old)
    errors = [o for c in notebook.cells if c.cell_type == "code" for o in c.get("outputs", [])
              if o.get("output_type") == "error"]
    assert not errors
    # the figures were drawn: the last code cells show a matplotlib figure each
    images = [o for c in notebook.cells if c.cell_type == "code" for o in c.get("outputs", [])
              if "image/png" in o.get("data", {})]
    assert len(images) >= 2
