"""app.ipynb runs headless (nbclient) and stays thin."""

from __future__ import annotations

import json

import pytest
from conftest import REPO

pytestmark = pytest.mark.slow


def test_notebook_executes_without_errors():
    nbformat = pytest.importorskip("nbformat")
    nbclient = pytest.importorskip("nbclient")
    nb = nbformat.read(REPO / "app.ipynb", as_version=4)
    nbclient.NotebookClient(
        nb, timeout=300, kernel_name="python3", resources={"metadata": {"path": str(REPO)}}
    ).execute()
    outputs = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])]
    assert not [o for o in outputs if o.get("output_type") == "error"]
    widgets = [
        o for o in outputs if "application/vnd.jupyter.widget-view+json" in o.get("data", {})
    ]
    assert len(widgets) == 8  # one per panel, the share bar and the setup line


def test_notebook_is_thin_and_committed_without_outputs():
    nb = json.loads((REPO / "app.ipynb").read_text())
    code = [c for c in nb["cells"] if c["cell_type"] == "code"]
    assert all(not c["outputs"] for c in code)
    for cell in code:
        lines = [ln for ln in "".join(cell["source"]).splitlines() if ln.strip()]
        assert len(lines) <= 3, lines
        assert not any(ln.lstrip().startswith(("def ", "class ", "for ", "if ")) for ln in lines)


def test_notebook_row_counts_are_the_bundled_data():
    """The data section's sentence names the bundled subsets' sizes: they must be the data's."""
    import re

    from avpviz.dataset import bundled_dataset

    nb = json.loads((REPO / "app.ipynb").read_text())
    text = " ".join("".join(c["source"]) for c in nb["cells"] if c["cell_type"] == "markdown")
    sentence = re.search(
        r"([\d,]+) normal samples and two attack\s+subsets \(([\d,]+) samples while driving, "
        r"([\d,]+) with the car",
        text,
    )
    assert sentence is not None, "the data section no longer names the subsets' sizes"
    written = [int(n.replace(",", "")) for n in sentence.groups()]
    ds = bundled_dataset()
    assert written == [ds[name].rows for name in ("sim-normal", "sim-attack-1", "sim-attack-2")]
