"""Serial, process pool and a real Dask LocalCluster give identical summaries; --dask without dask exits 2."""

import pandas as pd
import pytest

from lanebench.compare import cli, runner
from lanebench.compare.runner import run_suite
from lanebench.compare.metrics import TIMING
from lanebench.compare.suite import load_suite
from suite_text import suite_toml

NOISY = "lane_half_width = 0.2\nnoise_std = [0.01, 0.01, 0.01]\ndisturbance = [0.1, 0.2]\n"

SUITE = suite_toml("exec", """
[[scenarios]]
id = "ellipse"
reference = { kind = "ellipse", r1 = 1.3, r2 = 1.0, omega = 0.8 }
sweep = { mode = "random", draws = 2, offset = [-0.8, 0.8], heading = [-0.3, 0.3], noise_scale = [0, 1], disturbance_scale = [-1, 1] }
[[scenarios]]
id = "eight"
reference = { kind = "figure_eight" }
sweep = { offset = [-0.5, 0.5] }
""", seed=11, horizon=0.4, defaults=NOISY)


def results_without_timing(out):
    summary = pd.read_csv(out / "summary.csv")
    return summary.drop(columns=sorted(TIMING)).sort_values("run_id").reset_index(drop=True)


@pytest.fixture(scope="module")
def suite_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("exec") / "exec.toml"
    path.write_text(SUITE)
    return path


def test_serial_pool_and_dask_agree(suite_file, tmp_path):
    pytest.importorskip("distributed")
    suite = load_suite(str(suite_file))
    n = len(suite.runs())
    serial = run_suite(suite, tmp_path / "serial", jobs=1)
    pool = run_suite(suite, tmp_path / "pool", jobs=2)
    dask = run_suite(suite, tmp_path / "dask", jobs=2, dask="local")
    assert len(serial) == len(pool) == len(dask) == n == 2 * (2 + 2)
    a = results_without_timing(tmp_path / "serial")
    assert a["status"].eq("ok").all()
    assert a["seed"].nunique() == n // 2  # paired: each seed is run by both controllers
    pd.testing.assert_frame_equal(a, results_without_timing(tmp_path / "pool"))
    pd.testing.assert_frame_equal(a, results_without_timing(tmp_path / "dask"))
    # and the traces themselves, not just the metrics
    import numpy as np
    from lanebench.compare.store import load_trace
    for rid in a["run_id"][:4]:
        for other in ("pool", "dask"):
            t1, t2 = load_trace(tmp_path / "serial", rid), load_trace(tmp_path / other, rid)
            for key in t1:
                np.testing.assert_array_equal(t1[key], t2[key])


def test_dask_missing_exits_2_with_install_hint(suite_file, tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(runner, "dask_available", lambda: False)
    code = cli.main(["run", str(suite_file), "--out", str(tmp_path / "x"), "--dask", "local"])
    assert code == 2
    err = capsys.readouterr().err
    assert "pip install" in err and "dask" in err
    assert not (tmp_path / "x" / "runs").exists()


def test_unreachable_scheduler_is_an_error(suite_file, tmp_path, monkeypatch):
    pytest.importorskip("distributed")
    monkeypatch.setattr(runner, "DASK_CONNECT_TIMEOUT", "1s")
    from lanebench.plants.errors import LanebenchError
    with pytest.raises(LanebenchError, match="cannot reach"):
        run_suite(load_suite(str(suite_file)), tmp_path / "y", dask="tcp://127.0.0.1:9")
