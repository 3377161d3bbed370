"""examples/quickstart.ipynb runs as written: its code cells, in order, in one namespace, in an empty folder,
with a non-interactive matplotlib backend (no Jupyter kernel: plain execution of the notebook's JSON)."""

import json
import subprocess
import sys
from pathlib import Path

import pandas as pd

NOTEBOOK = Path(__file__).resolve().parents[1] / "examples" / "quickstart.ipynb"
RUNNER = """
import json, sys
import matplotlib
matplotlib.use("Agg")
import matplotlib.pyplot as plt
cells = [c for c in json.load(open(sys.argv[1]))["cells"] if c["cell_type"] == "code"]
namespace = {"__name__": "__main__"}
for i, cell in enumerate(cells):
    exec(compile("".join(cell["source"]), f"quickstart.ipynb code cell {i}", "exec"), namespace)
print(json.dumps({"figures": len(plt.get_fignums()), "status": namespace["trace"].status}))
"""


def test_the_notebook_is_nbformat_4_without_outputs():
    nb = json.loads(NOTEBOOK.read_text())
    assert nb["nbformat"] == 4 and nb["metadata"]["kernelspec"]["language"] == "python"
    assert {c["cell_type"] for c in nb["cells"]} == {"markdown", "code"}
    assert len({c["id"] for c in nb["cells"]}) == len(nb["cells"])
    for cell in nb["cells"]:
        assert isinstance(cell["source"], list) and cell["metadata"] == {}
        if cell["cell_type"] == "code":
            assert cell["outputs"] == [] and cell["execution_count"] is None  # outputs are not committed


def test_the_notebook_runs(tmp_path):
    proc = subprocess.run([sys.executable, "-c", RUNNER, str(NOTEBOOK)], cwd=tmp_path, capture_output=True,
                          text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out == {"figures": 4, "status": "ok"}
    summary = pd.read_csv(tmp_path / "quickstart" / "results" / "summary.csv")
    assert sorted(summary["controller"].unique()) == ["filtered_lqr", "lqr", "lqr_20hz", "lqr_cbf_qp", "mine"]
    assert (summary.groupby("controller").size() == 2).all() and set(summary["status"]) == {"ok"}
    updates = summary.groupby("controller")["updates"].unique().to_dict()
    assert updates["lqr_20hz"] == [40] and updates["filtered_lqr"] == [2000]  # 20 Hz and every step over 2 s
