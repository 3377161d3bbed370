"""python-control adapters: the plant as a NonlinearIOSystem (against the circle arc of constant inputs) and
the iosystem controller (the built-in LQR reproduced; dynamic states against the closed form of their ODE)."""

import hashlib
import json
import math
import re
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import control
import numpy as np
import pc_systems
import pytest

from lanebench import controllers
from lanebench.compare import load_results, load_suite, metrics, run_suite, simulate
from lanebench.compare.metrics import SUMMARY_METRICS, TIMING
from lanebench.compare.provenance import fingerprint
from lanebench.compare.tables import numeric
from lanebench.compare.suite import SuiteError
from lanebench.controllers import Problem
from lanebench.controllers.iosystem import from_iosystem, realise
from lanebench.plants import Ellipse, Limits, Scenario, Unicycle
from lanebench.plants.errors import ConfigError
from lanebench.plants.frames import frame_error

SCENARIO = Scenario(reference=Ellipse(), lane_half_width=0.2, x0=(1.1, 0.2, 0.0), limits=Limits.symmetric(6.04, 6.04),
                    horizon=2.0, dt=1e-3)
METRIC_NAMES = [m for m in SUMMARY_METRICS if m not in TIMING]
K_FROZEN = np.reshape(pc_systems.lqr_gains(frozen=True)(0.0), (2, 3))


def arc(t, x0, v, w):
    """Closed form of the unicycle under constant (v, w): a circle arc of radius v / w."""
    x, y, th = x0
    return np.array([x + v / w * (np.sin(th + w * t) - math.sin(th)), y - v / w * (np.cos(th + w * t) - math.cos(th)),
                     th + w * t])


def test_plant_iosystem_follows_the_circle_arc_of_constant_inputs():
    plant = Unicycle.iosystem()
    assert (plant.input_labels, plant.state_labels, plant.output_labels) == (["v", "w"], ["x", "y", "theta"],
                                                                              ["x", "y", "theta"])
    x0, v, w = (0.3, -0.2, 0.7), 0.8, 1.3
    t = np.linspace(0.0, 3.0, 31)
    resp = control.input_output_response(plant, t, np.tile([[v], [w]], len(t)), x0,
                                         solve_ivp_kwargs={"rtol": 1e-11, "atol": 1e-12})
    np.testing.assert_allclose(resp.outputs, arc(t, x0, v, w), atol=1e-9)
    state = x0  # the plant's own RK4 steps agree with the same arc
    for _ in range(300):
        state = Unicycle.step(*state, v, w, 0.01)
    np.testing.assert_allclose(state, arc(3.0, x0, v, w)[:, None].ravel(), atol=1e-9)
    rng = np.random.default_rng(1)
    for x, u in zip(rng.normal(size=(5, 3)), rng.normal(size=(5, 2))):
        np.testing.assert_allclose(plant.dynamics(0.0, x, u), [u[0] * math.cos(x[2]), u[0] * math.sin(x[2]), u[1]])


def close(a: dict, b: dict, rel: float = 1e-9) -> list[str]:
    """The non-timing metrics on which two runs differ by more than ``rel`` (relative, 1e-12 absolute; NaN
    equals NaN: e.g. first_violation of a run that never left the lane)."""
    return [m for m in a if m not in TIMING and not (a[m] == b[m] or math.isnan(a[m]) and math.isnan(b[m])
                                                   or math.isclose(a[m], b[m], rel_tol=rel, abs_tol=1e-12))]


def test_a_static_statespace_of_the_frozen_gain_reproduces_the_frozen_lqr():
    builtin = simulate(controllers.make("lqr", schedule="frozen"), SCENARIO)
    adapted = simulate(from_iosystem(control.ss([], [], [], -K_FROZEN)), SCENARIO)
    assert builtin.status == adapted.status == "ok"
    assert np.abs(builtin.x - adapted.x).max() < 1e-12
    assert close(metrics(builtin, SCENARIO), metrics(adapted, SCENARIO)) == []


def test_a_mimo_transfer_function_is_realised_with_its_frequency_response():
    G = control.tf([[[1.0], [0.0], [-2.0, 0.5]], [[0.3, 0.0], [4.0], [1.0]]],
                   [[[0.1, 1.0], [1.0], [1.0, 3.0]], [[1.0, 2.0, 5.0], [0.2, 1.0], [1.0]]])
    ss = realise(G)
    assert (ss.ninputs, ss.noutputs, ss.nstates) == (3, 2, 5)
    for s in (0.0, 0.7j, 2.0 + 1.0j, 30j):
        direct = ss.C @ np.linalg.solve(s * np.eye(5) - ss.A, ss.B) + ss.D
        np.testing.assert_allclose(direct, G(s), rtol=1e-12, atol=1e-12)
    gains = control.tf([[[-k] for k in K_FROZEN[0]], [[-k] for k in K_FROZEN[1]]], [[[1.0]] * 3] * 2)
    builtin = simulate(controllers.make("lqr", schedule="frozen"), SCENARIO)
    assert np.abs(simulate(from_iosystem(gains), SCENARIO).u_cmd - builtin.u_cmd).max() < 1e-12


SUITE = """
name = "iosys"
seeds = 2
[scenario_defaults]
horizon = 2.0
limits = { v_max = 6.04, w_max = 6.04 }
lane_half_width = 0.2
noise_std = [0.005, 0.005, 0.005]
[[scenarios]]
id = "ellipse"
reference = { kind = "ellipse" }
x0 = [1.1, 0.2, 0.0]
"""
RATE_20HZ = 'trigger = { kind = "periodic", rate_hz = 20 }'
PAIRS = {  # iosystem row -> (its keys, the built-in row it reproduces, that row's keys)
    "pc_lqr": ('system = "pc_systems:scheduled_lqr"', "lqr", ""),
    "pc_lqr_20hz": (f'system = "pc_systems:scheduled_lqr"\nsystem_params = {{ reference = {{ kind = "ellipse" }} }}\n{RATE_20HZ}',
                    "lqr_20hz", RATE_20HZ),
    "pc_state_lqr": ('system = "pc_systems:state_lqr"\ninputs = "state"\nfeedforward = false', "lqr", ""),
}


def row(cid: str, kind: str, keys: str = "") -> str:
    return f'[[controllers]]\nid = "{cid}"\nkind = "{kind}"\n{keys}\n'


def suite(*rows: str) -> str:
    """SUITE with the built-in rows of PAIRS first, then ``rows``."""
    builtins = {b: keys for _, b, keys in PAIRS.values()}
    return SUITE + "".join(row(b, "lqr", keys) for b, keys in builtins.items()) + "".join(rows)


def test_suite_rows_of_the_scheduled_gain_reproduce_the_lqr_rows(tmp_path):
    """The default (scheduled) LQR as a NonlinearIOSystem whose output reads t, through a suite file:
    fed the error with the feedforward added, or fed the raw state and reference without it."""
    (tmp_path / "s.toml").write_text(suite(*(row(cid, "iosystem", keys) for cid, (keys, _, _) in PAIRS.items())))
    run_suite(load_suite(str(tmp_path / "s.toml")), tmp_path / "out", jobs=1)
    df = load_results(tmp_path / "out")
    assert set(df["status"]) == {"ok"} and len(df) == 10
    runs = {(c, s): dict(zip(METRIC_NAMES, values)) for c, s, *values in
            zip(df["controller"], df["seed"], *(numeric(df[m]) for m in METRIC_NAMES))}
    for cid, (_, builtin, _) in PAIRS.items():
        for seed in (0, 1):
            assert close(runs[builtin, seed], runs[cid, seed]) == [], (cid, seed)
    assert runs["pc_lqr_20hz", 0]["updates"] == 40 and runs["pc_lqr", 0]["updates"] == 2000


def zoh_lag(trace, tau: float, x0) -> np.ndarray:
    """x_c at every step of x_c' = (e - x_c) / tau with e held at its value at each step's start: the exact
    solution x_c[k+1] = a x_c[k] + (1 - a) e[k], a = exp(-dt / tau)."""
    a = math.exp(-SCENARIO.dt / tau)
    xc = [np.array(x0, dtype=float)]
    for x, ref in zip(trace.x[:-1], trace.x_ref[:-1]):
        xc.append(a * xc[-1] + (1 - a) * np.array(frame_error(x, ref)))
    return np.array(xc)


def test_a_first_order_lag_state_follows_its_closed_form():
    tau, x0 = 0.05, (0.02, -0.01, 0.1)
    ctrl = from_iosystem(pc_systems.lagged_lqr(tau), x0=x0)
    trace = simulate(ctrl, SCENARIO)
    assert trace.status == "ok"
    xc = zoh_lag(trace, tau, x0)
    assert np.abs(ctrl.x_c - xc[-1]).max() < 1e-9  # RK4's local error here is about (dt / tau)^5 / 120 = 3e-11
    ff = SCENARIO.reference.feedforwards(trace.t[:-1])
    np.testing.assert_allclose(trace.u_cmd, ff - xc[:-1] @ K_FROZEN.T, atol=1e-9)  # u = u_ss - K x_c at each step
    assert ctrl.diagnostics()["final_state_norm"] == pytest.approx(np.linalg.norm(xc[-1]), abs=1e-9)
    # the same system as a suite row: x0 from the row, the state reset at every run
    again = controllers.make("iosystem", system="pc_systems:lagged_lqr", system_params={"tau": tau}, x0=list(x0))
    assert np.array_equal(simulate(again, SCENARIO).u_cmd, trace.u_cmd)


def test_the_closed_loop_converges_to_python_controls_own_continuous_loop():
    """Plant (Unicycle.iosystem), error, lagged LQR and feedforward interconnected in python-control and
    integrated by solve_ivp: the engine's loop (input held over each step) differs from it by O(dt)."""
    ref, tau = SCENARIO.reference, 0.05
    lag = pc_systems.lagged_lqr(tau)
    blocks = [Unicycle.iosystem(),
              control.nlsys(None, lambda t, x, u, p: np.array(frame_error(u, ref.state(t))),
                            inputs=["x", "y", "theta"], outputs=["e_x", "e_y", "e_th"], name="error"),
              control.ss(lag.A, lag.B, lag.C, lag.D, inputs=["e_x", "e_y", "e_th"], outputs=["dv", "dw"], name="C"),
              control.nlsys(None, lambda t, x, u, p: np.array(ref.feedforward(t)) + u, inputs=["dv", "dw"],
                            outputs=["v", "w"], name="feedforward")]
    loop = control.interconnect(blocks, inplist=[], outlist=["x", "y", "theta"])
    t = np.linspace(0.0, SCENARIO.horizon, 201)
    exact = np.asarray(control.input_output_response(loop, t, 0.0, X0=[*SCENARIO.x0, 0.0, 0.0, 0.0],
                                          solve_ivp_kwargs={"rtol": 1e-10, "atol": 1e-12, "max_step": 1e-2}).outputs).T
    errors = []
    for dt in (1e-3, 5e-4):
        trace = simulate(from_iosystem(lag), replace(SCENARIO, dt=dt))
        errors.append(np.abs(trace.x[::round(0.01 / dt)] - exact).max())
    assert errors[0] < 2e-3 and 1.8 < errors[0] / errors[1] < 2.2, errors  # first order in dt (8.8e-4, 4.4e-4 m)


def test_a_discrete_system_updates_its_state_at_its_own_sample_time():
    T, a, b = 0.01, 0.9, 0.1  # x_c[k+1] = a x_c[k] + b e_y[k], y = (0, -3 x_c - 2 e_y): a filtered steering gain
    sys = control.ss([[a]], [[0.0, b, 0.0]], [[0.0], [-3.0]], [[0.0, 0.0, 0.0], [0.0, -2.0, 0.0]], dt=T)
    ctrl = from_iosystem(sys)
    assert ctrl.resolved()["trigger"] == {"kind": "periodic", "rate_hz": 100.0}
    trace = simulate(ctrl, SCENARIO)
    every = round(T / SCENARIO.dt)
    steps = np.flatnonzero(trace.updated)
    assert steps.tolist() == list(range(0, SCENARIO.steps, every))
    xc = 0.0
    for k in steps:
        e_y = frame_error(trace.x[k], trace.x_ref[k])[1]
        v_d, w_d = SCENARIO.reference.feedforward(k * SCENARIO.dt)
        np.testing.assert_allclose(trace.u_cmd[k], (v_d, w_d - 3.0 * xc - 2.0 * e_y), atol=1e-12)
        xc = a * xc + b * e_y
    assert ctrl.x_c[0] == pytest.approx(xc, abs=1e-12)
    for bad in (0.0015, 0.0004):
        with pytest.raises(ConfigError, match=f"sample time {bad} s is not a whole multiple of dt = 0.001 s"):
            from_iosystem(control.ss([[a]], [[0.0, b, 0.0]], [[0.0], [-3.0]], np.zeros((2, 3)), dt=bad)).check(
                Problem.from_scenario(SCENARIO))


def test_the_system_module_is_part_of_the_code_fingerprint():
    ctrl = controllers.make("iosystem", system="pc_systems:frozen_lqr")
    own, system = fingerprint(ctrl)["controller"]
    assert own["class"] == "lanebench.controllers.iosystem:IOSystem"
    assert system["class"] == "pc_systems:frozen_lqr"
    assert system["source_sha256"] == hashlib.sha256(Path(pc_systems.__file__).read_bytes()).hexdigest()


@pytest.mark.parametrize("keys, field, reason", [
    ('system = "pc_systems:nothing"', "system", "cannot be loaded: AttributeError"),
    ('system = "no_such_module_xyz:f"', "system", "cannot be loaded: ModuleNotFoundError"),
    ('system = "pc_systems"', "system", 'must be "module:name"'),
    ('system = "pc_systems:raises"', "system", "raised RuntimeError: no controller today"),
    ('system = "pc_systems:ELLIPSE"', "system", "is not a python-control system"),
    ('system = "pc_systems:TWO_INPUTS"', "system", "has 2 inputs and 2 outputs"),
    ('system = "pc_systems:TWO_INPUTS"\nsystem_params = { k = 1 }', "system_params", "is a system, not a function"),
    ('system = "pc_systems:frozen_lqr"\ninputs = "state"', "system", 'inputs = "state" needs 8 inputs'),
    ('system = "pc_systems:lagged_lqr"\nsystem_params = { tau = 0.1 }\nx0 = [0.0]', "x0", "must have one entry per state of the system (3)"),
    ('system = "pc_systems:lagged_lqr"', "system", "raised TypeError"),
    ('inputs = "error"', "system", "required"),
])
def test_a_bad_iosystem_row_is_one_line_naming_the_field(tmp_path, keys, field, reason):
    (tmp_path / "bad.toml").write_text(suite(row("pc", "iosystem", keys)))
    with pytest.raises(SuiteError) as info:
        load_suite(str(tmp_path / "bad.toml"))
    message = str(info.value)
    assert "\n" not in message and str(tmp_path / "bad.toml") in message
    assert f"controllers[2] (id \"pc\").{field}'" in message and reason in message, message


README = (Path(__file__).resolve().parents[2] / "README.md").read_text()
BLOCKS = re.findall(r"^```(?:python|toml)\n(.*?)^```", README, re.S | re.M)


def lanebench(*args, cwd):
    return subprocess.run([sys.executable, "-m", "lanebench", *map(str, args)], capture_output=True, text=True,
                          cwd=cwd, timeout=300)


def test_readme_system_module_and_suite_run_in_a_process_pool_and_rerun_when_the_module_changes(tmp_path):
    module = next(b for b in BLOCKS if b.startswith("# my_systems.py"))
    suite = next(b for b in BLOCKS if b.startswith("# iosys.toml"))
    proj, cwd = tmp_path / "proj", tmp_path / "elsewhere"
    proj.mkdir()
    cwd.mkdir()
    (proj / "my_systems.py").write_text(module)
    (proj / "iosys.toml").write_text(suite)
    proc = lanebench("run", proj / "iosys.toml", "--out", cwd / "out", "--jobs", "2", cwd=cwd)
    assert proc.returncode == 0, proc.stderr
    assert "| ellipse | filtered_lqr | 1 | 0 |" in proc.stdout
    rec = next(r for r in (json.loads(p.read_text()) for p in (cwd / "out" / "runs").glob("*.json"))
               if r["controller_id"] == "filtered_lqr")
    assert rec["status"] == "ok" and rec["controller"]["system"] == "my_systems:filtered_lqr"
    assert rec["metrics"]["updates"] == 2000
    system = rec["fingerprint"]["controller"][1]
    assert system["class"] == "my_systems:filtered_lqr"
    assert system["source_sha256"] == hashlib.sha256((proj / "my_systems.py").read_bytes()).hexdigest()
    (proj / "my_systems.py").write_text(module + "\n# retuned\n")
    proc = lanebench("run", proj / "iosys.toml", "--out", cwd / "out", "--jobs", "1", cwd=cwd)
    assert proc.returncode == 0, proc.stderr
    assert "rerunning 1 finished run" in proc.stderr and "source of my_systems changed" in proc.stderr, proc.stderr
