"""Startup imports only what is used: `lanebench list` and `lanebench run` up to the start of its worker pool
never import python-control, matplotlib, scipy.stats or pandas (their CPU time is measured by
bench/bench_startup.py, not here)."""

import json
import subprocess
import sys

HEAVY = ("control", "matplotlib", "matplotlib.pyplot", "scipy.signal", "scipy.stats", "pandas")

PROBE = """
import json, os, sys
import lanebench.compare.runner as runner
heavy = {heavy!r}
def probe(*args, **kwargs):
    print(json.dumps(sorted(m for m in heavy if m in sys.modules)), flush=True)
    os._exit(0)
runner._run_pool = probe
from lanebench.compare.cli import main
main(sys.argv[1:])
print(json.dumps(sorted(m for m in heavy if m in sys.modules)))
"""


def heavy_imported(*argv: str, cwd) -> list[str]:
    proc = subprocess.run([sys.executable, "-c", PROBE.format(heavy=HEAVY), *argv], capture_output=True, text=True,
                          cwd=cwd)
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout.strip().splitlines()[-1])


def test_list_imports_no_heavy_module(tmp_path):
    assert heavy_imported("list", cwd=tmp_path) == []


def test_run_parent_imports_no_heavy_module_before_the_pool(tmp_path):
    assert heavy_imported("run", "paper", "--out", str(tmp_path / "out"), "--jobs", "2", cwd=tmp_path) == []


def test_the_riccati_solve_still_uses_python_control():
    code = ("import sys; from lanebench.controllers.lqr import riccati; import numpy as np; "
            "print('control' in sys.modules); riccati(1.0, 0.5, np.eye(3), np.eye(2)); print('control' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    assert out == ["False", "True"]
