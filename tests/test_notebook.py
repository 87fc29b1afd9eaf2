"""`notebooks/reproduce_paper.ipynb`: stored without outputs, and runs at its small budget.

The run executes every cell in a fresh kernel (nbclient) with FULL = False, as stored: a tiny
training of both scenarios (most of its ~2 minutes on 2 quiet cores is XLA compiling the
training loop), Figure 2, Table 1, the learning curves and the throughput table.
"""

from __future__ import annotations

import json
from pathlib import Path

import nbformat
from nbclient import NotebookClient

NOTEBOOK = Path(__file__).resolve().parents[1] / "notebooks" / "reproduce_paper.ipynb"


def read_notebook():
    return nbformat.read(NOTEBOOK, as_version=4)


def test_stored_without_outputs_at_small_budget():
    notebook = read_notebook()
    code = [cell for cell in notebook.cells if cell.cell_type == "code"]
    assert all(not cell.outputs and cell.execution_count is None for cell in code)
    assert "FULL = False" in code[0].source


def test_runs_at_small_budget(tmp_path, monkeypatch):
    monkeypatch.setenv("JAXMERGE_NOTEBOOK_OUT", str(tmp_path))  # the kernel inherits it
    notebook = read_notebook()
    NotebookClient(notebook, timeout=600, kernel_name="python3",
                   resources={"metadata": {"path": str(NOTEBOOK.parent)}}).execute()
    markdown = [output["data"]["text/markdown"] for cell in notebook.cells
                if cell.cell_type == "code" for output in cell.outputs
                if "text/markdown" in output.get("data", {})]
    table = next(text for text in markdown if text.startswith("### Table 1"))
    assert "small budget" in table and "| IDLE | N/A |" in table
    assert "2.725 ± 0.087" in table  # the paper's IDLE reward with sharing, beside ours
    assert any("highway-env reference" in text for text in markdown)
    images = [output for cell in notebook.cells if cell.cell_type == "code"
              for output in cell.outputs if "image/png" in output.get("data", {})]
    assert len(images) == 2  # the learning curves and Figure 2
    config = json.loads((tmp_path / "training" / "config.json").read_text())
    assert [run["sharing"] for run in config["runs"]] == [True, False]
    assert (tmp_path / "figure2.png").stat().st_size > 10_000
