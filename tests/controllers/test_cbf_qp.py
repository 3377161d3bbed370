"""CBF-QP safety filter: QP vs closed-form projection, barriers vs geometry and finite differences,
closed-loop lane keeping, failure paths."""

import math
import warnings
from dataclasses import dataclass

import numpy as np
import pytest
import scipy.sparse as sp
from hypothesis import example, HealthCheck, assume, given, settings
from hypothesis import strategies as st
from scipy.optimize import brentq

from lanebench import controllers
from lanebench.compare.metrics import metrics
from lanebench.compare.simulate import simulate
from lanebench.compare.suite import load_suite
from lanebench.controllers.base import Problem
from lanebench.controllers.cbf_qp import OSQPCore, QPDataError, QpsolversCore
from lanebench.controllers.registry import _REGISTERED
from lanebench.controllers.triggers import SafetyEvent
from lanebench.plants import Circle, ConfigError, Ellipse, FigureEight, Limits, Scenario, Sine

PAPER = Scenario.from_spec(load_suite("paper").scenarios[0][1])


def projection(u_nom, a, b, lo, hi, H, rho, rho1):
    """Closed form of min ||u - u_nom||^2_H + rho d^2 + rho1 d s.t. a'u + d >= b, box, d >= 0
    (d = 0 when rho = 0): the W-weighted projection of z0 = (u_nom, -rho1 / (2 rho)) onto one
    half-space intersected with a box, W = diag(H, rho). KKT: z(mu) = clip(z0 + mu W^-1 a~),
    with mu >= 0 the root of the non-decreasing a~'z(mu) = b. Returns z = (v, w, d) or None
    when infeasible."""
    if rho > 0:
        z0, w = np.array([*u_nom, -rho1 / (2 * rho)]), np.array([*H, rho])
        at, zlo, zhi = np.array([*a, 1.0]), np.array([*lo, 0.0]), np.array([*hi, np.inf])
    else:
        z0, w, at = np.array(u_nom, float), np.array(H, float), np.array(a, float)
        zlo, zhi = np.array(lo, float), np.array(hi, float)
    z = lambda mu: np.clip(z0 + mu * at / w, zlo, zhi)  # noqa: E731
    phi = lambda mu: at @ z(mu) - b  # noqa: E731
    if phi(0.0) >= 0:
        sol = z(0.0)
    else:
        top = 1.0
        while phi(top) < 0 and top < 1e12:
            top *= 4.0
        if phi(top) < 0:
            return None
        sol = z(brentq(phi, 0.0, top, xtol=1e-14, rtol=1e-15))
    return (sol[0], sol[1], sol[2] if rho > 0 else 0.0)


def sup_row(a, lo, hi):
    """max of a'u over the box."""
    return sum(ai * (h if ai > 0 else l) for ai, l, h in zip(a, lo, hi))


coef = st.one_of(st.just(0.0), st.floats(-2.0, 2.0))
qp_case = st.fixed_dictionaries({
    "lo": st.tuples(st.floats(-6, 1), st.floats(-6, 1)),
    "span": st.tuples(st.floats(0.2, 8), st.floats(0.2, 8)),
    "H": st.tuples(st.floats(0.2, 5), st.floats(0.2, 5)),
    "slack": st.sampled_from([(0.0, 0.0), (10.0, 1.0), (100.0, 10.0), (100.0, 100.0)]),
    "rows": st.lists(st.tuples(st.tuples(st.floats(-8, 8), st.floats(-8, 8)), st.tuples(coef, coef),
                               st.floats(-5, 5)), min_size=1, max_size=6),
})


@pytest.mark.parametrize("core", [OSQPCore, QpsolversCore])
@settings(max_examples=60, derandomize=True, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(case=qp_case)
@example(case={"lo": (0.0, 0.5), "span": (1.0, 1.0), "H": (1.0, 1.0), "slack": (100.0, 100.0),  # ADMM's rho collapsed
               "rows": [((0.0, 0.0), (0.0, 0.0), 0.0), ((0.0, 0.0), (0.0, -0.875), 0.0)]})
def test_every_solved_qp_is_the_closed_form_projection(core, case):
    lo = case["lo"]
    hi = (lo[0] + case["span"][0], lo[1] + case["span"][1])
    rho, rho1 = case["slack"]
    # the cold-started cross-check path runs at tighter tolerances: at 1e-6 its unpolished ADMM
    # answer can sit 2e-4 from the optimum (seen with H = (1, 0.25) and an active box edge)
    kw = {"backend": "osqp", "eps_abs": 1e-8, "eps_rel": 1e-8} if core is QpsolversCore else {}
    qp = core(case["H"], lo, hi, rho, rho1, 1e-5, **kw)
    for u_nom, a, b in case["rows"]:  # one instance, warm-started updates in sequence
        if rho == 0:
            assume(abs(sup_row(a, lo, hi) - b) > 1e-3)  # not at the edge of feasibility
        expected = projection(u_nom, a, b, lo, hi, case["H"], rho, rho1)
        status, z, _ = qp.solve(u_nom, a, b)
        if expected is None:
            assert z is None and status != "solved"
        else:
            assert status in ("solved", "skipped"), status
            assert np.allclose(z, expected, atol=1e-4, rtol=0), (z, expected)
            if status == "skipped":  # the projection at mu = 0: clip(u_nom), delta = 0, exactly
                assert np.array_equal(z, expected), (z, expected)


def _osqp_reference(u_nom, a, b, lo, hi, H, rho, rho1):
    """The filter's QP built here from dense matrices and solved cold by OSQP's public API at 1e-10:
    (v, w, delta) or None if not solved."""
    import osqp

    P = sp.csc_matrix(np.diag([2.0 * H[0], 2.0 * H[1], 2.0 * rho if rho > 0 else 2.0]))
    A = sp.csc_matrix(np.array([[a[0], a[1], 1.0], [1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0]]))
    prob = osqp.OSQP()
    prob.setup(P, np.array([-2.0 * H[0] * u_nom[0], -2.0 * H[1] * u_nom[1], rho1 if rho > 0 else 0.0]), A,
               np.array([b, lo[0], lo[1], 0.0]), np.array([np.inf, hi[0], hi[1], np.inf if rho > 0 else 0.0]),
               eps_abs=1e-10, eps_rel=1e-10, max_iter=200000, polishing=True, verbose=False)
    res = prob.solve(raise_error=False)
    return tuple(res.x) if res.info.status == "solved" else None


def _kkt_optimal_at_zero_slack(z, u_nom, a, b, lo, hi, H, rho1) -> bool:
    """KKT conditions of the QP at z = (v, w, 0) with a zero CBF multiplier: feasible, and the objective's
    gradient (2 H (u - u_nom), rho_1) in the box's and delta >= 0's inward normal cone. Convex QP: KKT is
    optimality."""
    u = z[:2]
    if not (z[2] == 0.0 and a[0] * u[0] + a[1] * u[1] >= b):
        return False
    for ui, ni, Hi, l, h in zip(u, u_nom, H, lo, hi):
        g = 2.0 * Hi * (ui - ni)
        if not (l <= ui <= h and (g == 0.0 or (ui == l and g > 0) or (ui == h and g < 0))):
            return False
    return rho1 >= 0.0


@pytest.mark.parametrize("barrier,slack", [("lookahead", (100.0, 100.0)), ("lookahead", (0.0, 0.0)),
                                           ("lookahead", (10.0, 1.0)), ("paper", (100.0, 100.0))])
def test_skipped_qps_are_the_optimum_on_random_states(barrier, slack):
    """400 random states about the paper's ellipse (lateral offset up to 1.5 r_hw, heading error up to 1 rad),
    nominal inputs uniform in twice the box, CBF rows from the filter's own barrier: every QP answered without
    OSQP satisfies the KKT conditions at delta = 0 and equals a cold OSQP solve of the same QP built here at
    1e-10; every QP sent to OSQP agrees with it too. Both kinds occur."""
    rho, rho1 = slack
    f, scenario = _filter(Ellipse(), 0.2, barrier=barrier, slack_weight=rho, slack_linear=rho1)
    ref, lim, lam = scenario.reference, scenario.limits, f.config.lam
    lo, hi, H = (lim.v_min, lim.w_min), (lim.v_max, lim.w_max), f.config.H
    rng = np.random.default_rng(14)
    kinds = {"skipped": 0, "solved": 0}
    for _ in range(400):
        t = rng.uniform(0.0, ref.period)
        xd, yd, thd = ref.state(t)
        off = rng.uniform(-0.3, 0.3)
        x = (xd - off * math.sin(thd), yd + off * math.cos(thd), thd + rng.uniform(-1.0, 1.0))
        u_nom = tuple(rng.uniform(-12.0, 12.0, 2))
        h, a_v, a_w, dh0 = f.barrier(t, x)
        a, b = (a_v, a_w), -lam * h - dh0
        status, z, _ = f._qp.solve(u_nom, a, b)
        expected = _osqp_reference(u_nom, a, b, lo, hi, H, rho, rho1)
        if expected is None:  # a hard row the box cannot meet
            assert status != "skipped" and z is None
            continue
        kinds[status] += 1
        if status == "skipped":
            assert _kkt_optimal_at_zero_slack(z, u_nom, a, b, lo, hi, H, rho1), (z, u_nom, a, b)
            assert np.allclose(z, expected, atol=1e-7, rtol=0), (z, expected)
        else:
            assert status == "solved" and np.allclose(z, expected, atol=1e-4, rtol=0), (status, z, expected)
    assert min(kinds.values()) >= 40, kinds


@pytest.mark.parametrize("trigger", [None, {"kind": "safety_event", "margin": 0.05, "sigma": 0.1, "eps": 0.02}])
def test_skipping_leaves_the_closed_loop_as_with_every_qp_solved(trigger, monkeypatch):
    """The first 2 s of the paper scenario (the row is active in 594 of 2000 updates), every step and
    event-triggered: the same update steps, states and inputs within 1e-9 with and without the shortcut, the
    same modified count; diagnostics add up (solves = skipped + status_solved)."""
    scenario = Scenario.from_spec({**load_suite("paper").scenarios[0][1], "horizon": 2.0})
    params = {"trigger": trigger} if trigger else {}
    skip = simulate(controllers.make("cbf_qp", **params), scenario, seed=0)
    monkeypatch.setattr(OSQPCore, "shortcut", False)
    every = simulate(controllers.make("cbf_qp", **params), scenario, seed=0)
    assert skip.status == every.status == "ok"
    assert np.array_equal(skip.updated, every.updated)
    assert np.allclose(skip.x, every.x, atol=1e-9, rtol=0) and np.allclose(skip.u, every.u, atol=1e-9, rtol=0)
    d, e = skip.diagnostics, every.diagnostics
    assert e["skipped"] == 0 and e["status_solved"] == e["solves"]
    assert 0 < d["skipped"] < d["solves"] and d["skipped"] + d["status_solved"] == d["solves"] == e["solves"]
    assert d["modified"] == e["modified"] == d["status_solved"]  # every QP sent to OSQP needed the row here


def test_the_direct_osqp_calls_match_the_public_wrapper_bit_for_bit():
    """OSQPCore calls OSQP's extension solver directly; the public ``OSQP.update`` + ``solve`` on the same
    problem, warm-started over the same 300 instances, gives the same x, status and iterations, bit for bit."""
    import osqp

    H, lo, hi, rho, rho1 = (1.0, 2.0), (-1.0, -3.0), (2.0, 3.0), 100.0, 100.0
    core = OSQPCore(H, lo, hi, rho, rho1, 1e-5)
    P = sp.csc_matrix((np.array([2.0, 4.0, 200.0]), np.array([0, 1, 2]), np.array([0, 1, 2, 3])), shape=(3, 3))
    Ax = np.array([0.0, 1.0, 0.0, 1.0, 1.0, 1.0])
    A = sp.csc_matrix((Ax.copy(), np.array([0, 1, 0, 2, 0, 3]), np.array([0, 2, 4, 6])), shape=(4, 3))
    l, u = np.array([-np.inf, -1.0, -3.0, 0.0]), np.array([np.inf, 2.0, 3.0, np.inf])
    prob = osqp.OSQP()
    prob.setup(P, np.array([0.0, 0.0, rho1]), A, l, u, warm_starting=True, polishing=True, verbose=False,
               eps_abs=1e-6, eps_rel=1e-6, max_iter=4000, adaptive_rho_interval=25)
    rng = np.random.default_rng(3)
    iterations = []
    for _ in range(300):
        u_nom, a, b = rng.uniform(-4, 4, 2), rng.uniform(-1, 1, 2), rng.uniform(-2, 6)
        status, z, iters = core._solve(u_nom, a, b)
        Ax[0], Ax[2], l[0] = a[0], a[1], b
        prob.update(q=np.array([-2.0 * H[0] * u_nom[0], -2.0 * H[1] * u_nom[1], rho1]), Ax=Ax, l=l)
        res = prob.solve(raise_error=False)
        assert status == res.info.status and iters == res.info.iter
        assert status != "solved" or z == tuple(res.x)
        iterations.append(iters)
    assert len(set(iterations)) > 5  # warm starts differ from instance to instance


def test_a_zero_in_the_cbf_row_keeps_its_slot_in_later_updates():
    qp = OSQPCore((1.0, 1.0), (-2.0, -2.0), (2.0, 2.0), 0.0, 0.0, 1e-5)
    for u_nom, a, b in [((0.0, 0.0), (0.0, 1.0), 1.0), ((0.0, 0.0), (1.0, 0.0), 1.5), ((1.0, 1.0), (0.5, -1.0), 1.0)]:
        status, z, _ = qp.solve(u_nom, a, b)
        assert status == "solved"
        assert np.allclose(z, projection(u_nom, a, b, (-2, -2), (2, 2), (1, 1), 0.0, 0.0), atol=1e-6)


def test_nan_or_inf_in_the_qp_data_names_the_term():
    qp = OSQPCore((1.0, 1.0), (-2.0, -2.0), (2.0, 2.0), 100.0, 100.0, 1e-5)
    for args, term in [(((math.nan, 0.0), (1.0, 0.0), 0.0), "u_nom"), (((0.0, 0.0), (1.0, math.inf), 0.0), "L_g h"),
                       (((0.0, 0.0), (1.0, 0.0), -math.inf), "CBF bound")]:
        with pytest.raises(QPDataError, match=term):
            qp.solve(*args)


class _Lying(OSQPCore):
    """A backend that reports solved with a given answer: the checks must catch it."""

    answer = (0.0, 0.0, 0.0)

    def _solve(self, u_nom, a, b):
        return "solved", self.answer, 1


@pytest.mark.parametrize("answer", [(2.1, 0.0, 0.0), (0.0, -2.1, 0.0), (0.0, 0.0, -0.01), (math.nan, 0.0, 0.0),
                                    (0.5, 0.0, 0.0)])
def test_a_solved_status_with_a_bad_point_is_rejected(answer):
    qp = _Lying((1.0, 1.0), (-2.0, -2.0), (2.0, 2.0), 100.0, 100.0, 1e-5)
    qp.answer = answer
    status, z, _ = qp.solve((0.0, 0.0), (1.0, 0.0), 1.0)  # (0.5, 0, 0) breaks the row v >= 1
    assert status == "check_failed" and z is None


# --- barriers -----------------------------------------------------------------------------------
class Hold(controllers.Controller):
    """A nominal that costs nothing to reset (the barrier tests build hundreds of filters)."""

    @dataclass(frozen=True)
    class Config:
        v: float = 0.3

    def update(self, t, x):
        return (self.config.v, 0.1)


@pytest.fixture(scope="module", autouse=True)
def hold_nominal():
    controllers.register("hold_test")(Hold)
    yield
    _REGISTERED.pop("hold_test")


def _filter(reference, r_hw, **params):
    scenario = Scenario(reference=reference, lane_half_width=r_hw, x0=(*reference.position(0.0), 0.0),
                        limits=Limits.symmetric(6.0, 6.0), allow_outside_start=True)
    f = controllers.make("cbf_qp", **{"nominal": "hold_test", **params})
    f.reset(Problem.from_scenario(scenario), seed=0)
    return f, scenario


REFS = [Ellipse(), Circle(radius=0.8), FigureEight(), Sine()]


@settings(max_examples=200, deadline=None)
@given(k=st.integers(0, 3), s=st.floats(0, 1), off=st.floats(-0.45, 0.45), th=st.floats(-math.pi, math.pi),
       r_hw=st.floats(0.05, 0.25), frac=st.floats(0.05, 0.95))
def test_lookahead_barrier_nonnegative_implies_inside_the_geometric_lane(k, s, off, th, r_hw, frac):
    ref = REFS[k]
    f, scenario = _filter(ref, r_hw, lookahead=frac * r_hw)
    s *= ref.period
    (cx, cy), (tx, ty) = ref.position(s), ref.tangent(s)
    p = (cx - ty * off, cy + tx * off)
    h = f.barrier(0.0, (*p, th))[0]
    if h >= 0:
        assert abs(scenario.lane.offset(p, 0.0, "geometric")) <= r_hw + 1e-9


def _fd_lie(f, t, x, eps=1e-6):
    """Central differences of h along g's columns (v: (cos, sin, 0), w: (0, 0, 1)) and along t."""
    h = lambda t_, x_: f.barrier(t_, x_)[0]  # noqa: E731
    c, s = math.cos(x[2]), math.sin(x[2])
    dv = (h(t, (x[0] + eps * c, x[1] + eps * s, x[2])) - h(t, (x[0] - eps * c, x[1] - eps * s, x[2]))) / (2 * eps)
    dw = (h(t, (x[0], x[1], x[2] + eps)) - h(t, (x[0], x[1], x[2] - eps))) / (2 * eps)
    dt = (h(t + eps, x) - h(t - eps, x)) / (2 * eps)
    return dv, dw, dt


@pytest.mark.parametrize("barrier", ["lookahead", "paper"])
@pytest.mark.parametrize("ref", REFS, ids=lambda r: r.kind)
def test_barrier_derivatives_match_finite_differences(barrier, ref):
    f, _ = _filter(ref, 0.2, barrier=barrier, lookahead=0.08)
    rng = np.random.default_rng(1)
    for _ in range(40):
        t = rng.uniform(0, ref.period)
        (cx, cy), (tx, ty) = ref.position(t), ref.tangent(t)
        off = rng.uniform(0.01, 0.15) * rng.choice([-1, 1])
        x = (cx - ty * off + rng.normal(0, 0.03), cy + tx * off + rng.normal(0, 0.03),
             math.atan2(ty, tx) + rng.normal(0, 0.5))
        h, lv, lw, dh0 = f.barrier(t, x)
        if abs(h - (0.2 - (0.08 if barrier == "lookahead" else 0.0))) < 1e-4:  # |d| ~ 0: h has a kink there
            continue
        dv, dw, dt = _fd_lie(f, t, x)
        assert np.allclose([lv, lw, dh0], [dv, dw, dt], atol=1e-5), (x, (lv, lw, dh0), (dv, dw, dt))


@pytest.fixture(scope="module")
def paper_filter():
    return _filter(Ellipse(), 0.2, barrier="paper")[0]


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(t=st.floats(0, 20), dx=st.floats(-0.3, 0.3), dy=st.floats(-0.3, 0.3), th=st.floats(-math.pi, math.pi))
def test_paper_barrier_lgh_has_no_w_component(paper_filter, t, dx, dy, th):
    """The documented limitation: h = r_hw - |e_lat| has relative degree 2 in w."""
    xd, yd, _ = Ellipse().state(t)
    assert paper_filter.barrier(t, (xd + dx, yd + dy, th))[2] == 0.0


def test_local_projection_agrees_with_the_global_closest_point():
    """Warm-started Newton along a trajectory in the lane gives the global closest point's offset
    (ellipse, sine); on the figure-eight it is never below it (the other branch at the crossing)."""
    rng = np.random.default_rng(2)
    for ref in (Ellipse(), Sine(), FigureEight()):
        f, scenario = _filter(ref, 0.2, lookahead=0.05)
        for t in np.linspace(0, ref.period, 400):
            (cx, cy), (tx, ty) = ref.position(t), ref.tangent(t)
            off = 0.1 * math.sin(3 * t) + rng.normal(0, 0.005)
            x = (cx - ty * off, cy + tx * off, math.atan2(ty, tx) + 0.3 * math.cos(2 * t))
            h = f.barrier(0.0, x)[0]
            p_l = (x[0] + 0.05 * math.cos(x[2]), x[1] + 0.05 * math.sin(x[2]))
            d_global = abs(scenario.lane.offset(p_l, 0.0, "geometric"))
            if ref.kind == "figure_eight":
                assert 0.15 - h >= d_global - 1e-9
            else:
                assert 0.15 - h == pytest.approx(d_global, abs=1e-9)
        if ref.kind != "figure_eight":
            assert f.diagnostics()["global_projections"] == 1  # only the first, without a hint


# --- closed loop --------------------------------------------------------------------------------
def _run(scenario, **params):
    ctrl = controllers.make("cbf_qp", **params)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # any fallback would warn
        trace = simulate(ctrl, scenario, seed=0)
    assert trace.status == "ok", trace.message
    return trace, metrics(trace, scenario)


def test_lookahead_filter_keeps_lqr_in_the_lane_on_the_paper_scenario():
    bare = metrics(simulate(controllers.make("lqr"), PAPER, seed=0), PAPER)
    assert bare["violated"]  # the nominal alone leaves the lane
    trace, m = _run(PAPER)
    assert not m["violated"] and m["min_margin"] > 0
    d = trace.diagnostics
    assert d["modified"] > 0 and d["skipped"] + d["status_solved"] == d["solves"] == PAPER.steps


def test_lookahead_filter_keeps_lqr_in_a_narrow_lane_on_a_figure_eight():
    scenario = Scenario(reference=FigureEight(), lane_half_width=0.08, x0=(0.02, 0.0, 0.3),
                        limits=Limits.symmetric(3.0, 3.0), horizon=12.0)
    bare = metrics(simulate(controllers.make("lqr"), scenario, seed=0), scenario)
    assert bare["violated"]
    for lookahead in (0.05, 0.02):  # the default, and one with little authority on w
        trace, m = _run(scenario, lookahead=lookahead)
        assert not m["violated"] and m["min_margin"] > 0
        assert trace.diagnostics["fallback_nominal_clipped"] == 0


def test_qpsolvers_route_gives_the_same_inputs():
    scenario = Scenario.from_spec({**load_suite("paper").scenarios[0][1], "horizon": 1.0})
    a, _ = _run(scenario)
    b, _ = _run(scenario, solver="qpsolvers:osqp")
    assert np.allclose(a.u_cmd, b.u_cmd, atol=1e-4)


# --- failures -----------------------------------------------------------------------------------
@pytest.mark.parametrize("fallback", ["nominal_clipped", "brake", "previous"])
def test_infeasible_row_gives_the_fallback_and_a_count(fallback):
    """Paper barrier, hard row, heading aligned with the reference and the robot outside the lane:
    L_g h = (0, 0) and b = -lam h > 0, so no input satisfies the row."""
    f, _ = _filter(Ellipse(), 0.2, barrier="paper", slack_weight=0.0, fallback=fallback)
    t = 1.0
    xd, yd, thd = Ellipse().state(t)
    inside = (xd, yd, thd + 0.3)  # on the centreline: feasible
    first = f.filter_input(t, inside, (0.7, 0.4))
    assert f.diagnostics()["skipped"] + f.diagnostics()["status_solved"] == 1
    outside = (xd - 0.3 * math.sin(thd), yd + 0.3 * math.cos(thd), thd)
    h, lv, lw, dh0 = f.barrier(t, outside)
    assert h < 0 and lv == 0 and lw == 0
    with pytest.warns(RuntimeWarning, match="primal infeasible"):
        u = f.filter_input(t, outside, (9.0, -0.5))
    expected = {"nominal_clipped": (6.0, -0.5), "brake": (0.0, 0.0), "previous": tuple(first)}[fallback]
    assert tuple(u) == expected
    d = f.diagnostics()
    assert d["fail_status"] == 1 and d[f"fallback_{fallback}"] == 1 and d["status_primal_infeasible"] == 1


def test_nan_state_or_nominal_gives_the_fallback_never_nan():
    f, _ = _filter(Ellipse(), 0.2)
    with pytest.warns(RuntimeWarning, match="u_nom"):
        u = f.filter_input(0.0, (1.3, 0.0, 1.5), (math.nan, 0.0))
    assert tuple(u) == (0.0, 0.0)  # nominal_clipped has no number to clip: brake
    u = f.filter_input(0.0, (math.nan, 0.0, 1.5), (0.5, 0.0))  # warned once per cause and run
    assert tuple(u) == (0.5, 0.0)
    d = f.diagnostics()
    assert d["fail_nonfinite"] == 2 and d["fallback_brake"] == 1 and d["fallback_nominal_clipped"] == 1


# --- composition and config ---------------------------------------------------------------------
def test_any_registered_nominal_is_wrapped_reset_with_the_seed_and_advanced():
    log = {}

    @controllers.register("constant_probe")
    class Probe(Hold):
        def reset(self, problem, *, seed):
            super().reset(problem, seed=seed)
            log["seed"], log["advanced"] = seed, 0

        def advance(self, t, x, u_applied, dt):
            log["advanced"] += 1

    try:
        f = controllers.make("cbf_qp", nominal="constant_probe", nominal_params={"v": 0.4})
        assert f.resolved()["nominal_params"] == {"v": 0.4}
        scenario = Scenario.from_spec({**load_suite("paper").scenarios[0][1], "horizon": 0.05})
        trace = simulate(f, scenario, seed=11)
        assert log == {"seed": 11, "advanced": scenario.steps}
        assert np.allclose(trace.u_cmd[1:], [0.4, 0.1], atol=1e-6)  # row inactive: clip(u_nom) = u_nom
    finally:
        _REGISTERED.pop("constant_probe")


def test_entry_point_plugin_as_nominal():
    if "kanayama" not in controllers.available():
        pytest.skip("example plugin not installed (pip install ./examples/kanayama_plugin)")
    f = controllers.make("cbf_qp", nominal="kanayama")
    assert f.resolved()["nominal_params"] == {"k_x": 2.0, "k_y": 8.0, "k_th": 4.0}
    trace, m = _run(Scenario.from_spec({**load_suite("paper").scenarios[0][1], "horizon": 2.0}), nominal="kanayama")
    assert not m["violated"]


@pytest.mark.parametrize("params, field", [
    ({"nominal": "lqx"}, "nominal"),
    ({"nominal_params": {"Qx": 1}}, "nominal_params.Qx"),
    ({"nominal_params": {"trigger": {"kind": "every_step"}}}, "nominal_params.trigger"),
    ({"solver": "qpsolvers:no_such"}, "solver"),
    ({"solver": "cvxopt"}, "solver"),
    ({"H": [1.0, -1.0]}, "H"),
    ({"lam": 0.0}, "lam"),
    ({"slack_weight": -1.0}, "slack_weight"),
    ({"barrier": "geometric"}, "barrier"),
])
def test_bad_config_names_the_field(params, field):
    with pytest.raises(ConfigError) as err:
        controllers.make("cbf_qp", **params)
    assert err.value.field == field


def test_lookahead_must_be_below_the_half_width():
    with pytest.raises(ConfigError) as err:
        _filter(Ellipse(), 0.2, lookahead=0.2)
    assert err.value.field == "lookahead"


def test_paper_suite_has_both_rows():
    rows = dict(load_suite("paper").controllers)
    assert rows["lqr_cbf_qp"]["barrier"] == "lookahead" and rows["lqr_cbf_qp_paper"]["barrier"] == "paper"
    assert rows["lqr_cbf_qp"]["kind"] == rows["lqr_cbf_qp_paper"]["kind"] == "cbf_qp"


# --- start classification -----------------------------------------------------------------------------------

def _h_lookahead_brute(ref, r_hw, l, x):
    """r_hw - l - dist(p_l, path) from 200,000 path samples over two periods (no projection code)."""
    s = np.linspace(-ref.period, ref.period, 200_001)
    C = ref.path_frames(s)[0]
    p_l = np.array([x[0] + l * math.cos(x[2]), x[1] + l * math.sin(x[2])])
    return r_hw - l - np.hypot(*(C - p_l).T).min()


def _first_update(start, x0, r_hw=0.2, lookahead=0.1):
    sc = Scenario(reference=Ellipse(), lane_half_width=r_hw, x0=x0, limits=Limits.symmetric(6.04, 6.04), horizon=0.01)
    c = controllers.make("cbf_qp", lookahead=lookahead, start=start)
    c.reset(Problem.from_scenario(sc), seed=0)
    c.update(0.0, x0)
    return c.diagnostics()


# (1.15, 0, 0) is 0.15 m inside the ellipse's vertex (1.3, 0), heading outwards: its look-ahead point at l = 0.1 is
# 0.05 m from the path, h_l = 0.2 - 0.1 - 0.05 > 0. (1.12, 0, pi) is 0.18 m inside, heading to the centre: the
# look-ahead point is 0.28 m from the path, h_l(0) < 0 although the robot is in the lane.
CERTIFIED = (1.15, 0.0, 0.0)
OUTSIDE_C = (1.12, 0.0, math.pi)


def test_start_classification_against_brute_force():
    ref = Ellipse()
    assert _h_lookahead_brute(ref, 0.2, 0.1, CERTIFIED) > 0 and _h_lookahead_brute(ref, 0.2, 0.1, OUTSIDE_C) < 0
    d = _first_update("fixed", CERTIFIED)
    assert d["start_certified"] == 1.0 and d["lookahead_used"] == 0.1
    assert d["start_h"] == pytest.approx(_h_lookahead_brute(ref, 0.2, 0.1, CERTIFIED), abs=1e-6)
    d = _first_update("fixed", OUTSIDE_C)
    assert d["start_certified"] == 0.0 and d["lookahead_used"] == 0.1
    assert d["start_h"] == pytest.approx(_h_lookahead_brute(ref, 0.2, 0.1, OUTSIDE_C), abs=1e-6)


def test_shrink_picks_the_largest_grid_lookahead_with_a_nonnegative_start():
    ref = Ellipse()
    d = _first_update("shrink", OUTSIDE_C)
    l = d["lookahead_used"]
    assert d["start_certified"] == 1.0 and 0 < l < 0.1
    assert d["start_h"] == pytest.approx(_h_lookahead_brute(ref, 0.2, l, OUTSIDE_C), abs=1e-6) and d["start_h"] >= 0
    # the next grid point up (l + 0.1/64) is not certified: l is the largest on the grid
    assert _h_lookahead_brute(ref, 0.2, l + 0.1 / 64, OUTSIDE_C) < 0
    assert _first_update("shrink", CERTIFIED)["lookahead_used"] == 0.1  # a certified start keeps l


def test_start_outside_the_lane_is_reported_not_certified():
    sc = Scenario(reference=Ellipse(), lane_half_width=0.2, x0=(1.55, 0.0, 0.0), limits=Limits.symmetric(6.04, 6.04),
                  horizon=0.01, allow_outside_start=True)
    c = controllers.make("cbf_qp", lookahead=0.1)
    c.reset(Problem.from_scenario(sc), seed=0)
    c.update(0.0, sc.x0)
    d = c.diagnostics()
    assert d["start_certified"] == 0.0 and d["start_h"] < 0 and d["lookahead_used"] == 0.1


# --- event-triggered filter (trigger safety_event) ----------------------------------------------------------

class Straight(controllers.Controller):
    """Nominal (1 m/s, 0): drives straight on."""

    def update(self, t, x):
        return (1.0, 0.0)


def test_safety_event_inter_event_times_match_the_hand_computed_sequence():
    # Straight lane y = 0 (a sine of zero amplitude), r_hw = 0.2, l = 0.05, robot at y = 0.1 heading phi = 0.5 rad
    # to the edge; the nominal drives straight on at 1 m/s, w is made expensive (H_w = 1e8): the filter scales v
    # only. With the row tightened by eps_m, the event input gives psi(t_k) = eps_m, i.e. v sin(phi) = lam h_k - eps_m;
    # held, h falls linearly and psi(t) = eps_m - lam (lam h_k - eps_m)(t - t_k): the next event is the first step
    # with psi <= 0, after ceil(eps_m / (lam (lam h_k - eps_m) dt)) steps, and h drops by (lam h_k - eps_m) per second.
    controllers.register("straight_test")(Straight)
    try:
        lam, eps_m, l, phi, dt = 5.0, 0.04, 0.05, 0.5, 1e-3
        sc = Scenario(reference=Sine(amplitude=0.0), lane_half_width=0.2, x0=(0.0, 0.1, phi), horizon=0.6,
                      limits=Limits.symmetric(6.0, 6.0))
        f = controllers.make("cbf_qp", nominal="straight_test", lookahead=l, lam=lam, H=[1.0, 1e8],
                             trigger={"kind": "safety_event", "margin": eps_m, "sigma": 0.0, "eps": 10.0})
        trace = simulate(f, sc, seed=0)
        assert trace.status == "ok"
        events = np.flatnonzero(trace.updated)
        h, k, expected = 0.2 - l - (0.1 + l * math.sin(phi)), 0, [0]
        while lam * h - eps_m > 0:
            n = math.ceil(eps_m / (lam * (lam * h - eps_m) * dt))
            h -= (lam * h - eps_m) * n * dt
            k += n
            expected.append(k)
        # the last event sees lam h < eps_m: the filter reverses (v < 0), psi grows, no further event
        assert events.tolist() == [e for e in expected if e < sc.steps]
        gaps = np.diff(events) * dt
        assert gaps.min() == pytest.approx(math.ceil(eps_m / (lam * (lam * (0.2 - l - 0.1 - l * math.sin(phi)) - eps_m)
                                                              * dt)) * dt)
    finally:
        _REGISTERED.pop("straight_test")


def test_safety_event_needs_a_filter():
    with pytest.raises(ConfigError, match="needs a safety filter's CBF condition"):
        controllers.make("lqr", trigger={"kind": "safety_event"})
    assert isinstance(controllers.make("cbf_qp", trigger={"kind": "safety_event"}).trigger, SafetyEvent)


@pytest.mark.parametrize("suite", ["paper", "robustness"])
def test_suites_have_the_event_triggered_filter_row(suite):
    row = dict(load_suite(suite).controllers)["lqr_cbf_qp_et"]
    assert row["kind"] == "cbf_qp" and row["nominal"] == "lqr" and row["trigger"]["kind"] == "safety_event"
