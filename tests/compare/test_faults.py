"""Injected faults end as the right status or counted fallback, exactly as often as injected."""

import numpy as np
import pytest

from faults import Faulty, inject_solver_failures, injected
from lanebench import controllers
from lanebench.compare import simulate
from lanebench.compare.runner import run_suite
from lanebench.compare.suite import load_suite
from lanebench.plants import Ellipse, Limits, Scenario
from suite_text import suite_toml

RATES = (0.01, 0.05, 0.2)
SEEDS = 4
STEPS = 300


def test_a_sweep_with_failing_controllers_completes_with_the_right_statuses(tmp_path):
    rows = "".join(f'[[controllers]]\nid = "{fault}_{rate}"\nkind = "faults:Faulty"\nfault = "{fault}"\n'
                   f"rate = {rate}\nstall_s = 0.005\n"
                   for fault in ("raise", "nan", "stall") for rate in RATES if fault != "stall" or rate == 0.05)
    text = suite_toml("faults", '[[scenarios]]\nid = "e"\nreference = { kind = "ellipse" }\nx0 = [1.1, 0.1, 1.5708]\n',
                      seeds=SEEDS, horizon=STEPS * 1e-3)
    text = text[:text.index("[[controllers]]")] + rows
    (tmp_path / "faults.toml").write_text(text)
    records = run_suite(load_suite(str(tmp_path / "faults.toml")), tmp_path / "out", jobs=2)
    assert len(records) == 7 * SEEDS
    hit = 0
    for r in records:
        fault, rate = r["controller"]["fault"], r["controller"]["rate"]
        faults = injected(r["seed"], rate, STEPS)
        first = int(np.argmax(faults)) if faults.any() else None
        if fault == "stall" or first is None:
            assert r["status"] == "ok" and r["metrics"]["updates"] == STEPS
        else:
            hit += 1
            assert r["status"] == ("error" if fault == "raise" else "diverged")
            assert r["metrics"]["steps"] == first  # the run ends at the first injected update
            assert (f"injected fault at update {first}" in r["message"] if fault == "raise"
                    else f"(step {first})" in r["message"])
    assert hit >= 5 * SEEDS - 2  # nearly every faulty run was hit (1 % of 300 calls: p(no hit) = 5 %)


def test_stalls_appear_in_the_update_times_where_injected():
    scenario = Scenario(reference=Ellipse(), lane_half_width=0.2, x0=(1.1, 0.1, 1.5708),
                        limits=Limits.symmetric(6.04, 6.04), horizon=0.1, dt=1e-3)
    trace = simulate(Faulty(fault="stall", rate=0.2, stall_s=0.005), scenario, seed=3)
    faults = injected(3, 0.2, 100)
    assert trace.status == "ok" and faults.sum() > 5
    assert (trace.update_time[faults] >= 0.005).all()


PAPER = dict(reference=Ellipse(), lane_half_width=0.2, x0=(1.1, 0.2, 0.0), limits=Limits.symmetric(6.04, 6.04), dt=1e-3)


@pytest.mark.filterwarnings("ignore:cbf_qp. QP injected_failure")
@pytest.mark.parametrize("rate", RATES)
def test_osqp_failures_in_cbf_qp_are_counted_fallbacks(rate):
    ctrl = controllers.make("cbf_qp")
    inject_solver_failures(ctrl, rate)
    trace = simulate(ctrl, Scenario(horizon=0.5, **PAPER), seed=1)
    expected = int(ctrl.solver_faults[:500].sum())
    d = trace.diagnostics
    assert trace.status == "ok" and expected > 0
    assert d["fail_status"] == d["fallback_nominal_clipped"] == d["status_injected_failure"] == expected


@pytest.mark.parametrize("rate", RATES)
def test_casadi_failures_in_nmpc_are_counted(rate):
    ctrl = controllers.make("nmpc")
    inject_solver_failures(ctrl, rate)
    trace = simulate(ctrl, Scenario(horizon=5.0, **PAPER), seed=2)  # 100 solves at 20 Hz
    expected = int(ctrl.solver_faults[:100].sum())
    d = trace.diagnostics
    assert trace.status == "ok"
    assert d["failures"] == d["status.injected_failure"] == expected
    assert d["plan_steps"] + d["fallbacks"] == expected  # each failure bridged by the last plan or the fallback
