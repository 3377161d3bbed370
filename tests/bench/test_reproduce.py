"""bench/reproduce.py: its tables are read from stored runs (a small folder built here)."""

import importlib.util
import json
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy import stats as sps

from lanebench.compare.runner import run_suite
from lanebench.compare.store import read_runs
from lanebench.compare.suite import load_suite

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def reproduce():
    spec = importlib.util.spec_from_file_location("reproduce", ROOT / "bench" / "reproduce.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules["reproduce"] = module  # dataclasses look their module up there
    spec.loader.exec_module(module)
    yield module
    del sys.modules["reproduce"]


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    """The paper suite's et_adp rows, 3 seeds, cut to 0.4 s, run into a folder."""
    text = (ROOT / "bench" / "suites" / "paper.toml").read_text().replace("horizon = 20.0", "horizon = 0.4")
    path = tmp_path_factory.mktemp("suite") / "paper.toml"
    path.write_text(text)
    out = tmp_path_factory.mktemp("runs")
    rows = ("et_adp", "et_adp_cbf", "adp_periodic", "et_adp_repaired")
    run_suite(load_suite(str(path), seeds=3), out, jobs=1, only=rows)
    return out


def _records(folder):
    return [json.loads(p.read_text()) for p in sorted((folder / "runs").glob("*.json"))]


def _expected_row(records, cid):
    """The paper-table cells of one row, computed here from the JSON files with numpy and scipy."""
    rs = sorted((r for r in records if r["controller_id"] == cid), key=lambda r: r["seed"])
    ev = np.array([r["diagnostics"]["events"] for r in rs], dtype=float)
    q1, q2, q3 = np.percentile(ev, [25, 50, 75])
    k, n = sum(bool(r["metrics"]["violated"]) for r in rs), len(rs)
    ci = sps.binomtest(k, n).proportion_ci(method="wilson")
    return (f"{int(rs[0]['diagnostics']['events'])}, {'left' if rs[0]['metrics']['violated'] else 'kept'}",
            (q2, q1, q3),
            f"{k}/{n} ({100 * k / n:.0f} %, [{100 * ci.low:.0f}, {100 * ci.high:.0f}] %)")


def _cells(table, label):
    line = next(ln for ln in table.splitlines() if ln.startswith(f"| {label} |"))
    return [c.strip() for c in line.strip("|").split("|")]


def test_paper_table_is_read_from_the_stored_runs(reproduce, folder):
    records = _records(folder)
    table = reproduce.paper_table(reproduce.frame(read_runs(folder)))
    for cid in reproduce.PAPER_ROWS:
        cells = _cells(table, reproduce.LABEL[cid])
        seed0, events, rate = _expected_row(records, cid)
        assert cells[4] == seed0 and cells[7] == rate
        med, iqr = cells[5].split(" ", 1)
        got = [float(med)] + [float(v) for v in iqr.strip("[]").split("–")]
        assert got == pytest.approx(events, rel=5e-3)   # printed to 3 significant digits (integers above 100)
        lo, hi = (float(v) for v in cells[6].strip("[]").split(","))
        assert lo <= float(cells[5].split()[0]) <= hi


def test_a_changed_stored_run_changes_the_table(reproduce, folder, tmp_path):
    """Edit one stored record (seed 0 of et_adp_cbf: 12345 events, left the lane): the table follows it."""
    import shutil
    copy = tmp_path / "copy"
    shutil.copytree(folder, copy)
    path = next(p for p in (copy / "runs").glob("*.json")
                if (r := json.loads(p.read_text()))["controller_id"] == "et_adp_cbf" and r["seed"] == 0)
    record = json.loads(path.read_text())
    record["diagnostics"]["events"] = 12345
    record["metrics"]["violated"] = True
    path.write_text(json.dumps(record))
    cells = _cells(reproduce.paper_table(reproduce.frame(read_runs(copy))), reproduce.LABEL["et_adp_cbf"])
    records = _records(copy)
    assert cells[4] == "12345, left"
    assert cells[7] == _expected_row(records, "et_adp_cbf")[2] and cells[7].startswith("1/3")
