"""et_adp: every number checked against something independent (finite differences, scipy
quadrature, closed forms, a hand-evaluated eq. 36) and the paper's rows run through the CLI."""

from __future__ import annotations

import csv
import math
import subprocess
import sys

import numpy as np
import pytest
from scipy.integrate import quad

from lanebench import controllers
from lanebench.compare.simulate import simulate
from lanebench.compare.suite import load_suite
from lanebench.controllers.base import Problem
from lanebench.controllers.adp_basis import BASES
from lanebench.controllers.et_adp import EtADP
from lanebench.plants import Scenario
from lanebench.plants.cost import actuator_cost, actuator_penalty
from lanebench.plants.errors import ConfigError

basis_values = BASES["frame_poly"].values  # the 23 monomials of frame_poly and world_poly


@pytest.fixture(scope="module")
def scenario():
    return Scenario.from_spec(load_suite("paper").scenarios[0][1])


def _ready(scenario, seed=0, **params) -> EtADP:
    ctrl = controllers.make("et_adp", **params)
    ctrl.reset(Problem.from_scenario(scenario), seed=seed)
    return ctrl


def _states(n, rng, t_max=20.0):
    """Random (t, x) near the reference, inside and outside the lane."""
    from lanebench.plants import Ellipse
    ref = Ellipse()
    out = []
    for _ in range(n):
        t = float(rng.uniform(0, t_max))
        xd, yd, thd = ref.state(t)
        out.append((t, (xd + rng.uniform(-0.15, 0.15), yd + rng.uniform(-0.15, 0.15), thd + rng.uniform(-1.5, 1.5))))
    return out


@pytest.mark.parametrize("name,size", [("frame_poly", 23), ("world_poly", 23), ("even_poly", 23), ("quadratic", 6)])
def test_basis_terms_zero_at_origin(name, size):
    basis = BASES[name]
    assert basis.size == len(set(basis.exponents)) == size
    assert basis.values(0.0, 0.0, 0.0) == [0.0] * size
    assert all(sum(e) >= 2 for e in basis.exponents)
    a, b, c = 0.3, -0.7, 1.1
    assert basis.values(a, b, c) == pytest.approx([a ** p * b ** q * c ** r for p, q, r in basis.exponents], rel=1e-14)
    assert basis.grad_monomials(a, b, c) == pytest.approx([a ** p * b ** q * c ** r for p, q, r in basis.grad_exponents],
                                                          rel=1e-14)
    D = basis.D
    assert np.all((D @ np.ones(size)).reshape(3, -1) @ np.array(basis.grad_monomials(0.0, 0.0, 0.0)) == 0.0)


def test_even_basis_terms():
    """even_poly: the 6 degree-2 and 15 degree-4 monomials (C(3+d-1, d)), a^2 b^2 c^2 and c^6, each even."""
    basis = BASES["even_poly"]
    by_degree = {d: sorted(e for e in basis.exponents if sum(e) == d) for d in (2, 4, 6)}
    assert [len(by_degree[d]) for d in (2, 4, 6)] == [math.comb(4, 2), math.comb(6, 4), 2]
    assert by_degree[4] == sorted((p, q, 4 - p - q) for p in range(5) for q in range(5 - p))
    assert by_degree[6] == [(0, 0, 6), (2, 2, 2)]
    rng = np.random.default_rng(7)
    for _ in range(20):
        z = rng.uniform(-1.5, 1.5, 3)
        assert basis.values(*(-z)) == pytest.approx(basis.values(*z), rel=1e-14)
        assert basis.values(*z) != pytest.approx(BASES["frame_poly"].values(*z))


@pytest.mark.parametrize("name", list(BASES))
def test_basis_gradient_matches_finite_differences(name):
    basis = BASES[name]
    rng = np.random.default_rng(1)
    for _ in range(20):
        W = rng.normal(size=basis.size)
        z = rng.uniform(-1.5, 1.5, 3)
        grad = (basis.D @ W).reshape(3, -1) @ np.array(basis.grad_monomials(*z))
        fd = []
        for i in range(3):
            dz = np.zeros(3)
            dz[i] = 1e-6
            fd.append((W @ basis.values(*(z + dz)) - W @ basis.values(*(z - dz))) / 2e-6)
        np.testing.assert_allclose(grad, fd, rtol=1e-7, atol=1e-7)


@pytest.mark.parametrize("basis", ["frame_poly", "world_poly", "even_poly", "quadratic"])
@pytest.mark.parametrize("cbf,lane_mode,repair", [(False, "paper", {}), (True, "paper", {}), (True, "geometric", {}),
                                                  (True, "paper", {"lookahead": 0.05, "schedule": "held"}),
                                                  (True, "geometric", {"lookahead": 0.05, "schedule": "quadratic"})])
def test_policy_gradient_matches_finite_differences_of_value(scenario, basis, cbf, lane_mode, repair):
    """G'(z) grad V_hat inside the policy equals the directional derivatives of V_hat along v and w
    (with a look-ahead barrier, V_hat depends on the heading through p_l: the w channel)."""
    ctrl = _ready(scenario, seed=3, basis=basis, cbf=cbf, lane_mode=lane_mode, **repair)
    ubar, eps = np.array(ctrl.ubar), 1e-6
    for t, x in _states(15, np.random.default_rng(2)):
        x = np.array(x)
        ctrl._s_closest = None  # random states are far apart: no warm start
        along = np.array([math.cos(x[2]), math.sin(x[2]), 0.0])
        turn = np.array([0.0, 0.0, 1.0])
        gv = (ctrl.value(t, x + eps * along) - ctrl.value(t, x - eps * along)) / (2 * eps)
        gw = (ctrl.value(t, x + eps * turn) - ctrl.value(t, x - eps * turn)) / (2 * eps)
        v_d, w_d = scenario.reference.feedforward(t)
        expect = -ubar * np.tanh(np.array([gv, gw]) / (2 * ubar)) + [v_d, w_d]
        np.testing.assert_allclose(ctrl.policy(t, x), expect, rtol=1e-6, atol=1e-7)


def test_geometric_lane_offset_matches_the_lane(scenario):
    ctrl = _ready(scenario, cbf=True, lane_mode="geometric")
    for t, x in _states(30, np.random.default_rng(4)):
        obs = ctrl._observe(t, x)
        d = scenario.lane.offset(x[:2], t, "geometric")
        ctrl._s_closest = None  # random points are far apart: no warm start
        assert obs[12] == pytest.approx(0.2 - abs(d), abs=1e-9)


@pytest.mark.parametrize("ubar,r", [(5.0, 1.0), (2.0, 0.5)])
def test_actuator_cost_matches_quadrature(ubar, r):
    for u in (-0.999 * ubar, -1.3, 0.0, 0.4, 0.9 * ubar):
        ref, _ = quad(lambda s: 2 * ubar * r * math.atanh(s / ubar), 0.0, u)
        assert actuator_cost(u, ubar, r) == pytest.approx(ref, rel=1e-9, abs=1e-12)
    ref, _ = quad(lambda s: 2 * ubar * r * math.atanh(s / ubar), 0.0, ubar, limit=200)
    assert actuator_cost(ubar, ubar, r) == pytest.approx(ref, rel=1e-7)           # finite at the bound
    assert actuator_cost(ubar, ubar, r) == pytest.approx(2 * math.log(2) * r * ubar ** 2)
    u = np.array([[1.2, -3.3]])
    assert actuator_cost(1.2, ubar, r) + actuator_cost(-3.3, ubar, r) == pytest.approx(
        float(actuator_penalty(u, (ubar, ubar), (r, r))[0]), rel=1e-12) if ubar > 3.3 else True


def test_policy_never_exceeds_ubar(scenario):
    rng = np.random.default_rng(5)
    ctrl = _ready(scenario, cbf=True, initial_weights=list(rng.normal(0, 1e4, 23)))
    for t, x in _states(200, rng):
        v, w = ctrl.policy(t, x)
        v_d, w_d = scenario.reference.feedforward(t)
        # u_mm = -ubar tanh(.) is within ubar exactly; recovering it as u - u_ss costs one rounding
        assert abs(v - v_d) <= ctrl.ubar[0] + 1e-12 and abs(w - w_d) <= ctrl.ubar[1] + 1e-12
    trace = simulate(controllers.make("et_adp", cbf=True, probing="input", probing_dist="uniform"), scenario, seed=1)
    assert trace.status == "ok"
    uss = scenario.reference.feedforwards(trace.t[:-1])
    k = np.flatnonzero(trace.updated)
    assert np.all(np.abs(trace.u_cmd[k] - uss[k]) <= np.array(scenario.mismatch_bound()) + 1e-12)


def _quadratic(P):
    """World-poly weights with W'Phi = e'Pe (the six degree-2 monomials come first)."""
    P = np.asarray(P)
    w = [P[0, 0], 2 * P[0, 1], 2 * P[0, 2], P[1, 1], 2 * P[1, 2], P[2, 2]]
    return w + [0.0] * 17


P_KNOWN = np.array([[2.0, 0.3, 0.1], [0.3, 1.5, 0.4], [0.1, 0.4, 0.8]])


def _closed_form(scenario, t, x, ubar=(5.0, 5.0)):
    """u = -ubar tanh(g(x)' 2 P e / (2 ubar)) + u_ss(t): the policy of eq. 25 for V = e'Pe, R = I."""
    xd, yd, thd = scenario.reference.state(t)
    e = np.array([x[0] - xd, x[1] - yd, math.remainder(x[2] - thd, 2 * math.pi)])
    g = np.array([[math.cos(x[2]), 0.0], [math.sin(x[2]), 0.0], [0.0, 1.0]])
    ubar = np.array(ubar)
    return -ubar * np.tanh(g.T @ (2 * P_KNOWN @ e) / (2 * ubar)) + scenario.reference.feedforward(t), g.T @ (2 * P_KNOWN @ e)


LEARNING_OFF = dict(cbf=False, basis="world_poly", alpha_1=0.0, alpha_2=0.0, initial_weights=_quadratic(P_KNOWN))


def test_learning_off_known_quadratic_value_gives_closed_form_policy(scenario):
    ctrl = _ready(scenario, **LEARNING_OFF)
    for t, x in _states(50, np.random.default_rng(6)):
        np.testing.assert_allclose(ctrl.policy(t, x), _closed_form(scenario, t, x)[0], rtol=1e-12, atol=1e-12)
    trace = simulate(controllers.make("et_adp", **LEARNING_OFF), scenario, seed=0)
    assert trace.status == "ok"
    for k in np.flatnonzero(trace.updated)[:: max(1, trace.updated.sum() // 25)]:
        np.testing.assert_allclose(trace.u_cmd[k], _closed_form(scenario, trace.t[k], trace.x[k])[0], atol=1e-12)
    assert trace.diagnostics["weight_norm"] == pytest.approx(np.linalg.norm(_quadratic(P_KNOWN)), rel=1e-15)


@pytest.mark.parametrize("threshold_G", ["current", "event"])
@pytest.mark.parametrize("alpha", [5.0, 0.6])   # gamma^2 dominates / the state-dependent term dominates
def test_trigger_fires_exactly_where_eq36_says(scenario, threshold_G, alpha):
    ctrl = _ready(scenario, alpha=alpha, threshold_G=threshold_G, **LEARNING_OFF)
    t0, x0 = 0.0, (1.1, 0.2, 0.0)
    u0 = ctrl.sample(t0, x0)
    np.testing.assert_allclose(u0, _closed_form(scenario, t0, x0)[0], atol=1e-12)
    _, grad0 = _closed_form(scenario, t0, x0)
    p_es = 2 * P_KNOWN @ np.array([1.1 - 1.3, 0.2, math.remainder(0.0 - math.pi / 2, 2 * math.pi)])
    rng = np.random.default_rng(7)
    fired, expected = [], []
    x = np.array(x0)
    for k in range(1, 41):
        t = k * 1e-3
        x = x + rng.normal(0, 2e-3, 3)
        th_G = x[2] if threshold_G == "current" else x0[2]
        G = np.array([[math.cos(th_G), 0.0], [math.sin(th_G), 0.0], [0.0, 1.0]])
        bound = max(ctrl.config.gamma ** 2, float(np.sum((G.T @ p_es) ** 2)) / (4 * alpha ** 4))
        u_now, _ = _closed_form(scenario, t, x)
        direction = rng.normal(size=2)
        direction /= np.linalg.norm(direction)
        scale = [0.5, 1 - 1e-7, 1 + 1e-7, 2.0][k % 4]
        u_held = tuple(u_now + math.sqrt(scale * bound) * direction)
        fired.append(ctrl.due(t, tuple(x), u_held))
        expected.append(float(np.sum((np.array(u_held) - u_now) ** 2)) >= bound)
        ctrl.advance(t, tuple(x), u_held, 1e-3)
    assert fired == expected
    assert any(fired) and not all(fired)


class _PoisonedWeights(EtADP):
    """Makes one critic weight NaN after step K (as a corrupted update would)."""

    K = 1234

    def advance(self, t, x, u_applied, dt):
        super().advance(t, x, u_applied, dt)
        if round(t / dt) == self.K:
            self.W[5] = math.nan
            self._M[:, :] = math.nan


class _PoisonedInput(EtADP):
    def update(self, t, x):
        u = super().update(t, x)
        return (math.nan, u[1]) if t >= 0.5 else u


def test_nan_weight_ends_run_diverged_at_the_next_step(scenario):
    trace = simulate(_PoisonedWeights(cbf=True), scenario, seed=0)
    assert trace.status == "diverged"
    assert trace.steps == _PoisonedWeights.K + 1
    assert "non-finite input" in trace.message


def test_nan_input_ends_run_diverged_at_that_step(scenario):
    trace = simulate(_PoisonedInput(cbf=True), scenario, seed=0)
    assert trace.status == "diverged"
    first_update_after = int(np.ceil(0.5 / scenario.dt - 1e-9))
    assert trace.steps >= first_update_after and trace.updated[first_update_after - 1:].sum() == 0


def test_unguarded_barrier_outside_the_lane_diverges_and_the_guard_keeps_it_finite(scenario):
    """h_cbf < 0 at x0 (paper mode): B = inf enters the first Bellman residual. Without the guard the
    second event sees delta = inf and the run ends diverged there; with the clamp it stays finite."""
    from dataclasses import replace
    outside = replace(scenario, x0=(1.05, 0.0, math.pi / 2), allow_outside_start=True)
    bare = simulate(controllers.make("et_adp", barrier_guard="none"), outside, seed=0)
    assert bare.status == "diverged" and bare.updated.sum() == 1 and "non-finite input" in bare.message
    guarded = simulate(controllers.make("et_adp", barrier_guard="clamp"), outside, seed=0)
    assert guarded.status == "ok" and guarded.diagnostics["guard_barrier_steps"] > 0


def test_config_errors_name_the_field():
    with pytest.raises(ConfigError, match="initial_weights"):
        controllers.make("et_adp", initial_weights=[0.0] * 5)
    with pytest.raises(ConfigError, match="trigger"):
        controllers.make("et_adp", trigger={"kind": "every_step"})
    with pytest.raises(ConfigError, match="alpha"):
        controllers.make("et_adp", alpha=0.0)
    with pytest.raises(ConfigError, match="probing"):
        controllers.make("et_adp", probing="sometimes")
    spec = controllers.make("et_adp", event_rule="trigger", trigger={"kind": "every_step"}).resolved()
    assert controllers.make(spec.pop("kind"), **spec).resolved()["trigger"] == {"kind": "every_step"}


def test_determinism_and_seeded_weights(scenario):
    a = simulate(controllers.make("et_adp"), scenario, seed=4)
    b = simulate(controllers.make("et_adp"), scenario, seed=4)
    c = simulate(controllers.make("et_adp"), scenario, seed=5)
    assert np.array_equal(a.x, b.x) and not np.array_equal(a.x, c.x)


def test_paper_rows_through_the_cli(tmp_path, record_property):
    """Both paper rows run through `lanebench run`; counts and lane metrics are recorded, not asserted."""
    out = tmp_path / "tmp"
    proc = subprocess.run([sys.executable, "-m", "lanebench", "run", "paper", "--only", "et_adp", "et_adp_cbf",
                           "--out", str(out), "--jobs", "1"], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    rows = {r["controller"]: r for r in csv.DictReader(open(out / "summary.csv"))}
    assert set(rows) == {"et_adp", "et_adp_cbf"}
    for cid, row in rows.items():
        assert row["status"] == "ok"
        assert 1 <= int(float(row["updates"])) <= 20000
        for key in ("updates", "violated", "time_outside", "max_excursion", "min_margin"):
            record_property(f"{cid}.{key}", row[key])


class _Recorder(EtADP):
    """Keeps W(t_k^+) after every event."""

    def _event(self, t, obs):
        u = super()._event(t, obs)
        self.history.append((t, self.W.copy()))
        return u

    def reset(self, problem, *, seed):
        super().reset(problem, seed=seed)
        self.history = []


def test_critic_jump_and_flow_follow_eqs_34_35(scenario):
    """Replay the first events from the trace with numpy: the integral Bellman residual over each
    interval (rectangle rule), the jump of eq. 34 and the constant-rate flow of eq. 35."""
    cfg = dict(cbf=False, basis="world_poly", probing="none")
    ctrl = _Recorder(**cfg)
    trace = simulate(ctrl, scenario, seed=2)
    hist = ctrl.history
    a1, a2, alpha, dt = 0.004, 0.08, 5.0, scenario.dt
    ks = np.flatnonzero(trace.updated)[:30]
    E = np.column_stack([trace.x[:, 0] - trace.x_ref[:, 0], trace.x[:, 1] - trace.x_ref[:, 1],
                         np.remainder(trace.x[:, 2] - trace.x_ref[:, 2] + np.pi, 2 * np.pi) - np.pi])
    uss = scenario.reference.feedforwards(trace.t[:-1])

    def grad(W, e):  # d(W'Phi)/de by central differences
        return np.array([(W @ basis_values(*(e + h)) - W @ basis_values(*(e - h))) / 2e-6
                         for h in np.eye(3) * 1e-6])

    W = hist[0][1]
    Wdot = np.zeros(23)
    for n in range(1, len(ks)):
        k0, k1 = ks[n - 1], ks[n]
        W_minus = W + (k1 - k0) * dt * Wdot
        p = grad(W, E[k0])                               # gradient held since t_{k-1} (weights of t_{k-1}^+)
        umm = trace.u_cmd[k0] - uss[k0]
        Ru = float(actuator_penalty(umm[None, :], (5.0, 5.0))[0])
        I = 0.0
        for j in range(k0, k1):
            e, th = E[j], trace.x[j, 2]
            gp = np.array([math.cos(th) * p[0] + math.sin(th) * p[1], p[2]])
            I += (e @ e + Ru - gp @ gp / (4 * alpha ** 2)) * dt
        dphi = np.array(basis_values(*E[k1])) - np.array(basis_values(*E[k0]))
        delta = I + W_minus @ dphi
        gain = delta / (1 + dphi @ dphi) ** 2
        W = W_minus - a2 * gain * dphi
        Wdot = -a1 * gain * dphi
        t_k, W_ctrl = hist[n]
        assert t_k == pytest.approx(trace.t[k1])
        np.testing.assert_allclose(W_ctrl, W, rtol=1e-6, atol=1e-9)
    assert np.linalg.norm(W - hist[0][1]) > 1e-3  # the replayed updates are far above the tolerance


def test_ablation_suite_varies_every_open_choice():
    suite = load_suite("paper-ablations")
    assert len(suite.seeds) == 10
    defaults = controllers.make("et_adp").resolved()
    varied = set()
    for cid, spec in suite.controllers:
        assert spec["kind"] == "et_adp"
        diff = {k for k in defaults if spec.get(k) != defaults[k]}
        assert len(diff - {"cbf"} - ({"alpha_1", "alpha_2"} if diff >= {"alpha_1", "alpha_2"} else set())) <= 1, \
            (cid, diff)  # one choice at a time (learning off = both gains; cbf = false rows repeat one)
        varied |= diff
    assert {"basis", "probing", "probing_dist", "hold_feedforward", "hold_weights", "threshold_G", "lane_mode",
            "barrier_guard", "h_min", "cbf", "alpha_1", "alpha_2"} <= varied
