"""The README's "Python API" section runs as written: its ```python blocks, in order, in an empty folder."""

import re
import subprocess
import sys
from pathlib import Path

import pandas as pd

README = Path(__file__).resolve().parents[1] / "README.md"


def api_blocks() -> list[str]:
    text = README.read_text()
    section = re.search(r"^## Python API\n(.*?)(?=^## )", text, re.S | re.M)
    assert section, "README has no '## Python API' section"
    return re.findall(r"^```python\n(.*?)^```", section.group(1), re.S | re.M)


def test_readme_python_api_snippets_run(tmp_path):
    blocks = api_blocks()
    assert len(blocks) >= 3
    proc = subprocess.run([sys.executable, "-c", "\n".join(blocks)], cwd=tmp_path, capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, proc.stderr
    summary = pd.read_csv(tmp_path / "results" / "small" / "summary.csv")
    assert sorted(summary["controller"]) == ["lqr"] * 3 + ["lqr_20hz"] * 3
    assert set(summary["status"]) == {"ok"}
    # 20 Hz over 0.5 s: 10 updates (k = 0 and every 50 steps); every step: 500
    assert summary.groupby("controller")["updates"].unique().to_dict() == {"lqr": [500], "lqr_20hz": [10]}

