"""NMPC tracker: discretisation, optimality at zero error, agreement with a tight IPOPT solve,
the terminal Riccati weight, heading branches and the failure paths."""

import math

import casadi as ca
import numpy as np
import pytest
import scipy.linalg
import scipy.optimize

from lanebench.compare.simulate import simulate
from lanebench.controllers import make
from lanebench.controllers.base import Problem
from lanebench.controllers.lqr import error_model
from lanebench.controllers.nmpc import (NMPC, _solver_build, discrete_model, interval_bulge, lane_distance_bound,
                                        shift_maps, transcribe)
from lanebench.plants import Circle, Ellipse, FigureEight, Lane, Limits, Scenario, Sine, Unicycle
from lanebench.plants.errors import ConfigError

PAPER = Scenario(Ellipse(), 0.2, (1.1, 0.2, 0.0), Limits.symmetric(6.04, 6.04))


def ready(scenario=PAPER, **params) -> NMPC:
    c = make("nmpc", **params)
    c.reset(Problem.from_scenario(scenario), seed=0)
    return c


@pytest.mark.parametrize("M", [1, 3])
def test_discrete_model_matches_plant_rk4(M):
    delta = 0.05
    F = discrete_model(delta, M)
    rng = np.random.default_rng(1)
    for _ in range(20):
        x = rng.uniform(-3, 3, 3)
        u = rng.uniform(-6, 6, 2)
        z = tuple(x)
        for _ in range(M):
            z = Unicycle.step(*z, *u, delta / M)
        np.testing.assert_allclose(np.array(F(x, u)).ravel(), z, rtol=0, atol=1e-12)


def test_shift_maps_by_hand():
    ocp = transcribe(3, 0.1, 1, np.eye(3), np.eye(2), [-1, -1], [1, 1], "soft", 0.1, lane_offset="paper")
    # w = x0 u0 s0 | x1 u1 s1 | x2 u2 s2 | x3 s3;  g = gap0 init lane0 | gap1 lane1 | gap2 lane2 | lane3
    iw, ig = shift_maps(ocp, 1)
    assert iw.tolist() == [6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 16, 17, 18, 19, 20, 15, 16, 21, 18, 19, 20, 21]
    assert ig.tolist() == [8, 9, 10, 0, 1, 2, 11, 12, 13, 14, 15, 16, 17, 13, 14, 15, 18, 19, 18, 19]
    iw, ig = shift_maps(ocp, 2)
    assert iw.tolist() == [12, 13, 14, 15, 16, 17, 18, 19, 20, 15, 16, 21, 18, 19, 20, 15, 16, 21, 18, 19, 20, 21]
    assert ig.tolist() == [13, 14, 15, 8, 9, 10, 16, 17, 13, 14, 15, 18, 19, 13, 14, 15, 18, 19, 18, 19]
    assert [m.tolist() for m in shift_maps(ocp, 0)] == [list(range(22)), list(range(20))]


def test_terminal_weight_is_the_care_solution_at_the_knots():
    c = ready(knots=16)
    ref = PAPER.reference
    for i in (0, 5, 11):
        t = i * ref.period / 16
        A, B = error_model(*ref.feedforward(t))
        S = scipy.linalg.solve_continuous_are(A, B, np.eye(3), np.eye(2))
        p6 = c.terminal_weight_at(t)
        np.testing.assert_allclose(p6, [S[0, 0], S[0, 1], S[0, 2], S[1, 1], S[1, 2], S[2, 2]], rtol=1e-8, atol=1e-10)


@pytest.mark.parametrize("solver", ["sqp", "ipopt", "fatrop"])
@pytest.mark.parametrize("lane", ["off", "soft"])
def test_zero_error_on_a_circle_gives_the_feedforward(solver, lane):
    circle = Circle(radius=1.0, omega=0.8)
    sc = Scenario(circle, 0.2, circle.state(0.0), Limits.symmetric(3.0, 3.0))
    c = ready(sc, solver=solver, lane=lane, tol=1e-9)
    t = 0.7
    u = c.update(t, circle.state(t))
    assert c.diagnostics()["failures"] == 0
    np.testing.assert_allclose(u, (0.8, 0.8), atol=1e-6)  # u_ss = (r omega, omega)


def _tight_ipopt_first_control(c: NMPC, t, x) -> np.ndarray:
    """Solve the same transcription cold with IPOPT at tol 1e-10 (independent of warm starts)."""
    solver = ca.nlpsol("ref", "ipopt", c._ocp.nlp, {"print_time": False,
                                                     "ipopt": {"print_level": 0, "sb": "yes", "tol": 1e-10}})
    p = c._p.copy()  # the parameters of the last solve (the lane frames depend on the plan before it)
    x0, _, _ = c._cold_start(p)
    res = solver(x0=x0, p=p, lbx=c._ocp.lbx, ubx=c._ocp.ubx, lbg=c._ocp.lbg, ubg=c._ocp.ubg)
    assert solver.stats()["success"]
    return np.array(res["x"]).ravel()[3:5]


# every solver configuration that can be the default; IPOPT needs tol 1e-8 to meet 1e-4 on the soft lane
SOLVERS = [dict(solver="sqp"), dict(solver="sqp", hessian="exact"), dict(solver="fatrop"),
           dict(solver="ipopt", tol=1e-8)]


@pytest.mark.parametrize("params", SOLVERS, ids=lambda p: "-".join(map(str, p.values())))
@pytest.mark.parametrize("lane", ["off", "soft", "hard", "paper-soft"])
def test_first_control_agrees_with_tight_ipopt(params, lane):
    c = ready(lane=lane.rpartition("-")[2], lane_offset="paper" if lane.startswith("paper") else "geometric",
              **params)
    rng = np.random.default_rng(3)
    for t, x in [(0.0, PAPER.x0), (3.1, None), (7.9, None)]:
        if x is None:
            xd, yd, thd = PAPER.reference.state(t)
            x = (xd + rng.uniform(-0.1, 0.1), yd + rng.uniform(-0.1, 0.1), thd + rng.uniform(-0.5, 0.5))
        u = c.update(t, x)
        np.testing.assert_allclose(u, _tight_ipopt_first_control(c, t, x), atol=1e-4)
    assert c.diagnostics()["failures"] == 0


def test_heading_branch_of_the_plant_is_used():
    a, b = ready(), ready()
    t = 2 * PAPER.reference.period + 1.3  # reference heading is about 4 pi + ...: the plant may be on any branch
    xd, yd, thd = PAPER.reference.state(t)
    x = (xd + 0.05, yd - 0.03, thd + 0.2)
    u = a.update(t, x)
    u_shift = b.update(t, (x[0], x[1], x[2] - 6 * math.pi))
    np.testing.assert_allclose(u, u_shift, atol=1e-7)
    assert abs(b._p[5] - (thd - 6 * math.pi)) < 1e-9  # theta_d(t) in the parameters sits on the plant's branch


def test_paper_closed_loop_with_soft_lane_stays_in_lane():
    sc = Scenario(Ellipse(), 0.2, (1.1, 0.2, 0.0), Limits.symmetric(6.04, 6.04), horizon=4.0)
    trace = simulate(make("nmpc", lane="soft"), sc, seed=0)
    assert trace.status == "ok"
    assert trace.diagnostics["failures"] == 0 and trace.diagnostics["solves"] == 80  # 20 Hz over 4 s
    d = sc.lane.offsets(trace.x, trace.t, "geometric")
    assert np.abs(d).max() < 0.2


@pytest.mark.parametrize("fallback", ["brake", "feedforward"])
def test_max_iter_one_falls_back_every_time_and_counts(fallback):
    sc = Scenario(Ellipse(), 0.2, (1.1, 0.2, 0.0), Limits.symmetric(6.04, 6.04), horizon=0.5)
    trace = simulate(make("nmpc", solver="ipopt", max_iter=1, fallback=fallback), sc, seed=0)
    assert trace.status == "ok"
    diag = trace.diagnostics
    assert diag["solves"] == 10 and diag["failures"] == 10 and diag["fallbacks"] == 10
    assert diag["status.Maximum_Iterations_Exceeded"] == 10
    times = trace.t[:-1][trace.updated]
    expected = (np.zeros((10, 2)) if fallback == "brake" else sc.reference.feedforwards(times))
    np.testing.assert_allclose(trace.u_cmd[trace.updated], expected, atol=1e-12)


def test_nan_parameter_uses_the_shifted_plan_then_the_fallback():
    c = ready(N=5)
    x = PAPER.x0
    c.update(0.0, x)
    plan = c._plan[1].copy()
    nan = (math.nan, x[1], x[2])
    for k in range(1, 5):
        np.testing.assert_array_equal(c.update(0.05 * k, nan), plan[k])
    np.testing.assert_allclose(c.update(0.25, nan), PAPER.reference.feedforward(0.25))
    diag = c.diagnostics()
    assert diag["status.nan_parameter"] == 5 and diag["plan_steps"] == 4 and diag["fallbacks"] == 1
    xd, yd, thd = PAPER.reference.state(0.3)
    c.update(0.3, (xd, yd, thd))  # recovers from a cold start
    assert c.diagnostics()["status.Solve_Succeeded"] == 2


@pytest.mark.parametrize("solver", ["sqp", "ipopt", "fatrop"])
def test_infeasible_hard_lane_is_a_counted_failure(solver):
    circle = Circle(radius=1.0, omega=0.3)
    x0 = (1.19, 0.0, math.pi / 2)  # 0.19 m outside the centreline, heading along it
    sc = Scenario(circle, 0.2, x0, Limits.symmetric(0.5, 0.5), horizon=0.3)
    # |e_lat| <= 0.05 on x_1 needs 0.14 m of lateral motion in 0.05 s at |v| <= 0.5 m/s: infeasible
    trace = simulate(make("nmpc", solver=solver, lane="hard", lane_offset="paper", lane_margin=0.15,
                          fallback="brake"), sc, seed=0)
    assert trace.status == "ok"
    diag = trace.diagnostics
    assert diag["failures"] == diag["solves"] == 6 and diag["fallbacks"] == 6
    assert not any(key.startswith("status.Solve_Succeeded") for key in diag)
    np.testing.assert_array_equal(trace.u_cmd[0], (0.0, 0.0))


def test_soft_lane_absorbs_the_infeasible_case_with_slack():
    circle = Circle(radius=1.0, omega=0.3)
    sc = Scenario(circle, 0.2, (1.19, 0.0, math.pi / 2), Limits.symmetric(0.5, 0.5), horizon=0.3)
    c = ready(sc, solver="ipopt", lane="soft", lane_offset="paper", lane_margin=0.15)
    c.update(0.0, sc.x0)
    assert c.diagnostics()["failures"] == 0
    # x_1 can close at most 0.025 m of the 0.14 m excess: the slack on x_1 is at least 0.115 m
    assert c.diagnostics()["slack_max"] > 0.115


def test_bad_config_is_rejected_by_name():
    with pytest.raises(ConfigError, match="solver"):
        make("nmpc", solver="snopt")
    with pytest.raises(ConfigError, match="horizn"):
        make("nmpc", horizn=3)
    with pytest.raises(ConfigError, match="delta"):
        make("nmpc", delta=0.0)
    with pytest.raises(ConfigError, match="hessian"):
        make("nmpc", solver="fatrop", hessian="gauss_newton")
    with pytest.raises(ConfigError, match="lane_margin"):
        ready(lane="soft", lane_margin=0.2)


def test_default_trigger_is_periodic_at_one_over_delta():
    assert make("nmpc").trigger.spec() == {"kind": "periodic", "rate_hz": 20.0}
    assert make("nmpc", delta=0.1).trigger.spec() == {"kind": "periodic", "rate_hz": 10.0}
    assert make("nmpc", trigger={"kind": "every_step"}).trigger.spec() == {"kind": "every_step"}


# --- geometric lane (distance to the path) ---------------------------------------------------------------

REFS = [Ellipse(), FigureEight(), Sine()]


def brute_distance(ref, P) -> np.ndarray:
    """Distance of each point of P to the path: the nearest of 200,000 path samples over [-2, 2] periods,
    refined by a bounded scalar search (scipy) within one sample spacing (no Newton, no k-d tree)."""
    s = np.linspace(-2 * ref.period, 2 * ref.period, 200_001)
    C, h = ref.path_frames(s)[0], s[1] - s[0]
    out = []
    for p in P:
        i = int(np.argmin(np.hypot(*(C - p).T)))
        res = scipy.optimize.minimize_scalar(lambda z: math.dist(ref.position(z), p), bounds=(s[i] - h, s[i] + h),
                                             method="bounded", options={"xatol": 1e-12})
        out.append(res.fun)
    return np.array(out)


@pytest.mark.parametrize("ref", REFS, ids=lambda r: r.kind)
def test_distance_bound_is_never_below_the_brute_force_distance(ref):
    rng = np.random.default_rng(5)
    kappa = 1.0 / ref.min_radius()
    s_star = rng.uniform(-ref.period / 2, ref.period / 2, 60)
    c, tan = ref.path_frames(s_star)
    lat = rng.uniform(-0.25, 0.25, 60)
    P = c + lat[:, None] * np.column_stack([-tan[:, 1], tan[:, 0]]) + rng.uniform(-0.01, 0.01, (60, 2))
    exact = brute_distance(ref, P)
    for shift in (0.0, 0.05, 0.2):  # frames at, and away from, the foot point
        fc, ft = ref.path_frames(ref.closest(P) + shift)
        left, right = lane_distance_bound(P.T, np.column_stack([fc, ft]).T, kappa)
        bound = np.maximum(left, right)
        assert (bound >= exact - 1e-9).all()
        if shift == 0.0:  # at the exact foot, a = 0 and the bound is the distance
            np.testing.assert_allclose(bound, exact, atol=2e-6)


@pytest.mark.parametrize("ref", REFS, ids=lambda r: r.kind)
def test_interval_bulge_covers_the_motion_between_samples(ref):
    r_hw, delta = 0.15, 0.05
    kappa, rng = 1.0 / ref.min_radius(), np.random.default_rng(8)
    lane = Lane(ref, r_hw)
    worst = 0.0
    for _ in range(60):
        s = rng.uniform(0, ref.period)
        (c,), (tan,) = ref.path_frames([s])
        d = rng.uniform(-0.5, 0.5) * r_hw
        x = (c[0] - d * tan[1], c[1] + d * tan[0], math.atan2(tan[1], tan[0]) + rng.uniform(-0.1, 0.1))
        u = rng.uniform((0.5, -4.0), (2.0, 4.0))  # nearly along the path, turning: some arcs peak inside
        z, states = x, [x]
        for _ in range(200):  # the held input over delta, 0.25 ms steps
            z = Unicycle.step(*z, u[0], u[1], delta / 200)
            states.append(z)
        dist = np.abs(lane.offsets(np.array(states), np.zeros(201)))
        if dist.max() > r_hw or np.abs(np.diff(ref.closest(np.array(states)[:, :2]))).max() > 0.1 * ref.period:
            continue  # the bound holds within the lane and on one branch (not across a figure-eight's crossing)
        excess = dist.max() - max(dist[0], dist[-1])
        assert excess <= interval_bulge(u, delta, kappa, r_hw) + 1e-12
        worst = max(worst, excess)
    assert worst > 0  # some arcs do bulge: the test is not vacuous


def random_start(ref, rng, horizon):
    """A start inside the lane: lateral, along-track (lead or lag of up to 1.2 s) and heading errors."""
    r_hw = rng.uniform(0.08, 0.2)
    s0 = rng.uniform(-1.2, 1.2)
    (c,), (tan,) = ref.path_frames([s0])
    d = rng.uniform(-0.9, 0.9) * r_hw
    x0 = (c[0] - d * tan[1], c[1] + d * tan[0], math.atan2(tan[1], tan[0]) + rng.uniform(-0.3, 0.3))
    return Scenario(ref, r_hw, x0, Limits.symmetric(6.04, 6.04), horizon=horizon)


@pytest.mark.parametrize("ref", REFS, ids=lambda r: r.kind)
def test_hard_geometric_lane_keeps_random_starts_inside(ref):
    rng = np.random.default_rng(21)
    for _ in range(2):
        sc = random_start(ref, rng, 2.0)
        trace = simulate(make("nmpc", lane="hard"), sc, seed=0)
        assert trace.status == "ok"
        assert np.abs(sc.lane.offsets(trace.x, trace.t)).max() <= sc.lane_half_width
        diag = trace.diagnostics
        assert diag["solves"] == 40 and diag["failures"] == diag["plan_steps"] + diag["fallbacks"]


def test_start_in_the_margin_band_is_feasible_and_counted():
    circle = Circle(radius=1.0, omega=0.3)
    x0 = (1.19, 0.0, math.pi / 2)  # 0.19 m from the path, beyond r_hw - margin = 0.05 m, heading along it
    sc = Scenario(circle, 0.2, x0, Limits.symmetric(0.5, 0.5), horizon=1.0)
    trace = simulate(make("nmpc", lane="hard", lane_margin=0.15), sc, seed=0)
    assert trace.status == "ok"
    diag = trace.diagnostics
    assert diag["failures"] == 0 and diag["lane_relaxed"] >= 1
    assert np.abs(sc.lane.offsets(trace.x, trace.t)).max() <= 0.2
    # the paper-offset row bounds the same-instant offset: the same start is infeasible there (test above)


def test_feedforward_fallback_is_applied_only_when_it_keeps_the_lane():
    circle = Circle(radius=1.0, omega=1.0)
    c = ready(Scenario(circle, 0.1, (1.0, 0.0, math.pi / 2), Limits.symmetric(3.0, 3.0)), lane="hard",
              solver="ipopt", max_iter=1)
    u_ss = circle.feedforward(0.0)
    assert c.certified((1.0, 0.0, math.pi / 2), u_ss)  # on the path, heading along it
    x_out = (1.095, 0.0, 0.0)  # 5 mm inside the edge, heading straight out: u_ss leaves the lane
    assert not c.certified(x_out, u_ss)
    np.testing.assert_array_equal(c.update(0.0, x_out), (0.0, 0.0))  # max_iter = 1 fails: brake
    diag = c.diagnostics()
    assert diag["fallbacks"] == 1 and diag["fallback_uncertified"] == 1
    # the certificate against brute force: holding u_ss from x_out ends 0.1 m - 5 mm + ... outside
    z = x_out
    for _ in range(50):
        z = Unicycle.step(*z, *u_ss, 1e-3)
    assert brute_distance(circle, [z[:2]])[0] > 0.1


TIMING = ("solve_ms_p50", "solve_ms_max", "deadline_misses")


@pytest.mark.parametrize("params", [{"lane": "soft", "lane_offset": "paper"}, {"lane": "hard"},
                                    {"solver": "ipopt", "lane": "soft", "lane_offset": "paper"}, {"solver": "fatrop"}])
def test_a_cached_build_runs_as_a_fresh_one(params):
    """Runs of one configuration share its transcription and solver (one build per process): a run after another
    of the same configuration from another start equals, bit for bit, the same run with everything built fresh,
    and so does that other run; nothing of a run (warm start, parameters, frames, solver memory) reaches the next."""
    a, b = (Scenario(Ellipse(), 0.2, x0, Limits.symmetric(6.04, 6.04), horizon=1.0)
            for x0 in ((1.1, 0.2, 0.0), (1.35, -0.1, 1.9)))

    def run(scenario, fresh):
        if fresh:
            _solver_build.cache_clear()
        c = make("nmpc", **params)
        trace = simulate(c, scenario, seed=0)
        assert trace.status == "ok", trace.message
        return c, trace

    first, fresh_a = run(a, fresh=True)
    second, then_b = run(b, fresh=False)
    third, then_a = run(a, fresh=False)
    assert first._solver is second._solver is third._solver and _solver_build.cache_info().hits == 2
    _, fresh_b = run(b, fresh=True)
    for now, ref in ((then_a, fresh_a), (then_b, fresh_b)):
        for field in ("x", "u", "updated"):
            assert np.array_equal(getattr(now, field), getattr(ref, field)), field
        assert ({k: v for k, v in now.diagnostics.items() if k not in TIMING}
                == {k: v for k, v in ref.diagnostics.items() if k not in TIMING})
    assert not np.array_equal(fresh_a.x, fresh_b.x)


def test_the_build_is_keyed_on_what_defines_it():
    """Another value of any build input (a config field, the input box, the lane width) gets another build."""
    base = ready()
    assert ready()._solver is base._solver
    others = [ready(N=10), ready(tol=1e-7), ready(lane="soft"), ready(lane="hard"), ready(hessian="exact"),
              ready(Scenario(Ellipse(), 0.2, (1.1, 0.2, 0.0), Limits.symmetric(6.0, 6.04))),
              ready(Scenario(Ellipse(), 0.15, (1.2, 0.0, 1.6), Limits.symmetric(6.04, 6.04)), lane="hard")]
    assert len({id(c._solver) for c in [base, *others]}) == len(others) + 1
