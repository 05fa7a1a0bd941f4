"""The loss notebook (experiments/losses.ipynb) runs top to bottom on its recorded batch."""

from pathlib import Path

import nbformat
from nbclient import NotebookClient

EXPERIMENTS = Path(__file__).resolve().parents[1] / "experiments"


def test_losses_notebook_executes():
    nb = nbformat.read(EXPERIMENTS / "losses.ipynb", as_version=4)
    NotebookClient(nb, timeout=180, kernel_name="python3", resources={"metadata": {"path": str(EXPERIMENTS)}}).execute()
    outputs = [o for cell in nb.cells if cell.cell_type == "code" for o in cell.get("outputs", [])]
    assert not [o for o in outputs if o.output_type == "error"]
    text = "".join(o.get("text", "") for o in outputs if o.output_type == "stream")
    assert "states are critical" in text
    assert "SMILe weights" in text and "DART covariance" in text and "triangular steer offsets" in text
    assert "PPO heads" in text and all(head in text for head in ("normal", "tanh_normal", "truncated_normal", "beta"))
