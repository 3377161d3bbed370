"""Nonlinear MPC tracker built with CasADi ``nlpsol``: multiple shooting, RK4, warm-started.

Optimal control problem solved at each update time t (N intervals of length Delta):

  min  Delta sum_k<N [e_k' Q e_k + (u_k - u_ss,k)' R (u_k - u_ss,k)] + e_N' P_N e_N + rho sum_k<=N s_k
  s.t. x_0 = x(t),  x_{k+1} = F(x_k, u_k)                         (RK4, M substeps of Delta / M)
       u_min <= u_k <= u_max                                        (eq. 13)
       lane rows (below), with slack s_k >= 0 (lane "soft") or s_k = 0 (lane "hard")

- e_k = (R(th_d,k)'(p_k - p_d,k), 2 sin((th_k - th_d,k) / 2)): the reference-frame error of lqr.py with the
  heading entry in a smooth wrapped form, so that Q_33 e_3^2 = Q_33 2 (1 - cos e_th) and e_3 = e_th + O(e_th^3).
- The reference is time varying over the horizon: zeta_d(t + k Delta), u_ss(t + k Delta), its heading
  shifted by the 2 pi multiple that puts theta_d(t) within pi of the measured heading (the plant's branch).
- P_N: the continuous-time LQR Riccati solution of the linearised error model (lqr.error_model) at
  u_ss(t + N Delta), scheduled over one reference period and interpolated; the stage cost is Delta times
  the integrand, so P_N is the consistent cost-to-go.

Lane rows, ``lane_offset = "geometric"`` (default): a constraint on the distance to the path. For any path
point c with unit tangent t and normal n, and a point p with a = t'(p - c), b = n'(p - c),

  dist(p, path) <= |p - c(s + a)| <= |b| + kappa a^2 / 2                                   (L1)

(arc length a from c; kappa = 1 / min radius of curvature of the path). Row on x_k, k = 1..N, with the
frame (c_k, t_k) a parameter: |b_k| + kappa a_k^2 / 2 <= B_k - s_k (two smooth rows, one per side). The
frames are re-projected at every solve: stage 1 at the closest point of the measured p(t) (``Reference.foot``),
stages k >= 2 at one Gauss-Newton projection step of the previous plan's predicted p_{k+j} (shifted by j
intervals) from its previous frame; after a cold start the problem is solved a second time with the frames
of its own plan. Between samples (input u_k held for Delta) the signed distance d obeys
|d''| <= |v w| + v^2 kappa / (1 - kappa r_hw), so along the interval |d| exceeds its larger end value by at
most mu(u_k) = Delta^2 / 8 (kappa / (1 - kappa r_hw) v^2 + (v^2 + w^2) / 2); rows on every input:
mu(u_k) <= M_k - s_k with M_k = r_hw - max(B_k, B_{k+1}), B_0 = |d(p(t))|. Bounds: R = r_hw - lane_margin
(the margin covers model error, noise and disturbance, not (L1) or the inter-sample motion, which the rows
carry themselves); from a start in the margin band (|d(p(t))| > R) B_k = max(R, |d(p(t))| - r_k / 2), r_k the
distance the box can certainly move the robot inwards by stage k (turn in place onto the normal, then drive
along it), so that the start does not make the problem infeasible. With a hard lane, u = 0 in the box, an exact
model and no noise, the plan u_0 keeps the robot in the lane over [t, t + Delta] and stopping (u_k = 0) is
always feasible for stage 1 and the input rows. The lane must satisfy r_hw < min radius (Lane checks it) and
the closest-point map must be unique along each interval (not at a figure-eight's crossing, where the lane
is wider than r_hw anyway).

Lane rows, ``lane_offset = "paper"``: the paper-mode offset with respect to the predicted reference point,
e_lat,k = n(th_d,k)'(p_k - p_d,k), i.e. e_k[1], |e_lat,k| <= r_hw - lane_margin + s_k, linear in the
decision variables; a soft lane also softens x_0 to keep every stage alike, a hard lane acts on x_1..x_N.
This is not the distance to the path: a robot that lags the reference along a curve can leave the lane
while this offset sits at its bound. The metrics judge safety on the geometric lane regardless.

The NLP is built once per configuration and process (``solver_build``, cached: ``reset`` of a run with a
configuration seen before reuses it) with every time-varying quantity in one parameter vector
p = (x(t), zeta_d,0..N, u_ss,0..N-1, P_N upper triangle[, geometric lane: (c_k, t_k, B_k) for k = 1..N,
M_0..M_N-1]). Each update starts from the previous primal and dual solution shifted by
j = round((t - t_prev) / Delta) intervals (j = 1 at the default 20 Hz), or cold from the reference when there
is none or j >= N; all solver arguments are casadi DM.

Failure handling: a solve fails when ``stats()['success']`` is false (its ``return_status`` is counted),
when the parameter vector is not finite (status ``nan_parameter``, not sent to the solver), when the
solver raises (``exception``) or returns a non-finite point (``nonfinite_solution``). Then the last
successful plan is applied at its index floor((t - t_plan) / Delta) while that is below N, and after
that the fallback (``brake``: the input box's point nearest (0, 0); ``feedforward``: u_ss(t)); with a lane,
u_ss(t) is applied only if it passes the rows of stages 0 and 1 (mu(u_ss) <= M_0, |d(F(x, u_ss))| <= B_1,
exact closest point), else the brake (counted in ``fallback_brakes``). The warm start is reset to the
reference (u = u_ss, zero multipliers). A solver call longer than Delta [s] wall time counts as a deadline
miss. ``diagnostics()`` has the counts (solves, failures, plan_steps, fallbacks, fallback_brakes,
deadline_misses, lane_relaxed: updates with |d(p(t))| > R), ``status.<return_status>`` counts, the mean
iterations, the solver call's p50 and max [ms] and, for a soft lane, the largest slack [m].

Solvers: ``sqp`` = sqpmethod with qrqp, by default with a Gauss-Newton Hessian (the cost's squares
only: positive semidefinite, so qrqp never sees an indefinite QP; with the exact Hessian large lane
multipliers made sqpmethod diverge from cold starts); ``ipopt``; ``fatrop`` (exact Hessian, stage
structure detected automatically from the variable and constraint order). bench/bench_nmpc.py measures
them: sqp is the fastest that meets the 1e-4 accuracy test, hence the default.
"""

from __future__ import annotations

import functools
import math
import threading
import warnings
from collections import Counter
from dataclasses import dataclass
from time import perf_counter
from typing import Literal, Optional

import casadi as ca
import numpy as np

from lanebench.controllers.base import Controller, Problem
from lanebench.controllers.lqr import IDENTITY2, IDENTITY3, LQR, riccati_schedule
from lanebench.controllers.registry import register
from lanebench.plants.errors import ConfigError, check_number
from lanebench.plants.frames import nearest_turn, to_frame

_TRIU = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))  # P_N entries in the parameter vector


def discrete_model(delta: float, substeps: int) -> ca.Function:
    """F(x, u): the unicycle (eq. 2) integrated over delta [s] by ``substeps`` RK4 steps, u held."""
    x, u = ca.SX.sym("x", 3), ca.SX.sym("u", 2)

    def rhs(z):
        return ca.vertcat(u[0] * ca.cos(z[2]), u[0] * ca.sin(z[2]), u[1])

    h, z = delta / substeps, x
    for _ in range(substeps):
        k1 = rhs(z)
        k2 = rhs(z + 0.5 * h * k1)
        k3 = rhs(z + 0.5 * h * k2)
        k4 = rhs(z + h * k3)
        z = z + h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return ca.Function("F", [x, u], [z], ["x", "u"], ["x_next"])


def tracking_error(x, ref):
    """e = (along-track [m], cross-track = paper-mode lateral offset [m], 2 sin(e_th / 2)) of state x
    against ref = (x_d, y_d, th_d); casadi expressions (SX or MX)."""
    c, s = ca.cos(ref[2]), ca.sin(ref[2])
    dx, dy = x[0] - ref[0], x[1] - ref[1]
    return ca.vertcat(*to_frame(dx, dy, c, s), 2.0 * ca.sin(0.5 * (x[2] - ref[2])))


def terminal_weight(p6):
    """The symmetric 3x3 P_N from its upper triangle (6 entries, order ``_TRIU``)."""
    a, b, c, d, e, f = (p6[i] for i in range(6))
    return ca.vertcat(ca.horzcat(a, b, c), ca.horzcat(b, d, e), ca.horzcat(c, e, f))


@dataclass(frozen=True)
class OCP:
    """The transcribed problem: the NLP dict, its bounds and the meaning of every entry of w and g.

    w_labels[i] = (kind, component, stage) of w[i]: ("x", 0..2, 0..N), ("u", 0..1, 0..N-1) and, for a
    soft lane, ("s", 0, 0..N). Stage order: x_k, u_k, s_k, then x_N, s_N.
    g_labels: ("init", 0..2, 0) for x_0 - x(t); ("gap", 0..2, k) for x_{k+1} - F(x_k, u_k);
    ("lane", row, k) for the lane rows on x_k; ("arc", 0, k) for the inter-sample row on u_k (geometric).
    Stage order: gap_k, (init,) arc_k, lane_k, and lane_N last: the order fatrop's structure detection
    accepts (dynamics first, then the stage's path rows).
    Layout of p: x(t) (3), zeta_d,0..N (3 (N + 1)), u_ss,0..N-1 (2 N), P_N upper triangle (6); geometric
    lane: (c_x, c_y, t_x, t_y, B_k) for k = 1..N (5 N), then M_0..M_N-1 (N). ``lane_at`` is the offset of
    the lane block in p.
    """

    nlp: dict
    N: int
    w_labels: tuple
    g_labels: tuple
    lbx: np.ndarray
    ubx: np.ndarray
    lbg: np.ndarray
    ubg: np.ndarray
    gauss_newton: ca.Function  # sum of 2 J_r' W J_r over the cost's squares: a PSD Lagrangian Hessian
    np: int  # length of the parameter vector

    @property
    def nw(self) -> int:
        return len(self.w_labels)

    @property
    def lane_at(self) -> int:
        return 3 + 3 * (self.N + 1) + 2 * self.N + 6

    def where(self, kind: str) -> np.ndarray:
        """Positions in w of every entry of this kind, stage-major: shape (stages, components)."""
        rows = sorted((k, i, n) for n, (kd, i, k) in enumerate(self.w_labels) if kd == kind)
        stages = len({k for k, _, _ in rows})
        return np.array([n for _, _, n in rows]).reshape(stages, -1)


def lane_distance_bound(p, frame, kappa: float):
    """(|b| + kappa a^2 / 2 as its two sides (b + q, -b + q)) of eq. (L1) for the point p against the path
    frame (c_x, c_y, t_x, t_y); works on floats, numpy arrays and casadi expressions."""
    dx, dy = p[0] - frame[0], p[1] - frame[1]
    a, b = to_frame(dx, dy, frame[2], frame[3])
    q = 0.5 * kappa * a * a
    return b + q, q - b


def interval_bulge(u, delta: float, kappa: float, r_hw: float):
    """mu(u) [m]: the most |d| can exceed its larger end value over one interval delta [s] with u held."""
    return delta * delta / 8.0 * ((kappa / (1.0 - kappa * r_hw) + 0.5) * u[0] * u[0] + 0.5 * u[1] * u[1])


def transcribe(N: int, delta: float, substeps: int, Q, R, lower, upper, lane: str = "off",
               bound: float = math.inf, slack_weight: float = 1e3, lane_offset: str = "geometric",
               kappa: float = 0.0, r_hw: float = math.inf) -> OCP:
    """Multiple-shooting transcription (module docstring). lower/upper: input box [m/s, rad/s];
    lane: off | soft | hard; bound: r_hw - margin [m] (paper offset; the geometric bounds are parameters);
    slack_weight: rho of the L1 slack [1/m]; lane_offset: geometric | paper; kappa: the path's maximum
    curvature [1/m] and r_hw: the lane half-width [m] (geometric)."""
    F = discrete_model(delta, substeps)
    Q, R = ca.DM(np.asarray(Q, dtype=float)), ca.DM(np.asarray(R, dtype=float))
    soft = lane == "soft"
    geometric = lane != "off" and lane_offset == "geometric"
    o_lane = 3 + 3 * (N + 1) + 2 * N + 6
    p = ca.SX.sym("p", o_lane + (6 * N if geometric else 0))
    ref = [p[3 + 3 * k:6 + 3 * k] for k in range(N + 1)]
    o = 3 + 3 * (N + 1)
    w, w_labels, lbx, ubx = [], [], [], []
    g, g_labels, lbg, ubg = [], [], [], []
    J, squares = [], []  # cost terms; (r, W) with r' W r in the cost, for the Gauss-Newton Hessian

    def var(kind, k, n, lo, hi):
        v = ca.SX.sym(f"{kind}{k}", n)
        w.append(v)
        w_labels.extend((kind, i, k) for i in range(n))
        lbx.extend(lo)
        ubx.extend(hi)
        return v

    def row(kind, k, expr, lo, hi):
        g.append(expr)
        g_labels.extend((kind, i, k) for i in range(expr.numel()))
        lbg.extend(lo)
        ubg.extend(hi)

    def lane_rows(k, x, u, s):
        if soft:
            J.append(slack_weight * s)
        slack = s if soft else 0.0
        if geometric:
            if u is not None:  # inter-sample row on u_k: mu(u_k) <= M_k
                M_k = p[o_lane + 5 * N + k]
                row("arc", k, M_k - interval_bulge(u, delta, kappa, r_hw) + slack, [0.0], [math.inf])
            if k > 0:  # distance row on x_k: |b_k| + kappa a_k^2 / 2 <= B_k
                lp = p[o_lane + 5 * (k - 1):o_lane + 5 * k]
                left, right = lane_distance_bound(x, lp[0:4], kappa)
                row("lane", k, ca.vertcat(lp[4] - left + slack, lp[4] - right + slack), [0.0, 0.0],
                    [math.inf, math.inf])
            return
        e_lat = tracking_error(x, ref[k])[1]  # linear in x: theta_d,k is a parameter
        if soft:
            row("lane", k, ca.vertcat(e_lat - s, e_lat + s), [-math.inf, -bound], [bound, math.inf])
        elif lane == "hard" and k > 0:  # x_0 is measured: a hard row on it could only be infeasible
            row("lane", k, e_lat, [-bound], [bound])

    free, zero = ([-math.inf] * 3, [math.inf] * 3), [0.0] * 3
    x = var("x", 0, 3, *free)
    for k in range(N):
        u = var("u", k, 2, list(lower), list(upper))
        s = var("s", k, 1, [0.0], [math.inf]) if soft else None
        e, du = tracking_error(x, ref[k]), u - p[o + 2 * k:o + 2 * k + 2]
        J.append(delta * (ca.bilin(Q, e, e) + ca.bilin(R, du, du)))
        squares += [(e, delta * Q), (du, delta * R)]
        x_next = var("x", k + 1, 3, *free)
        row("gap", k, x_next - F(x, u), zero, zero)
        if k == 0:
            row("init", 0, x - p[0:3], zero, zero)
        lane_rows(k, x, u, s)
        x = x_next
    lane_rows(N, x, None, var("s", N, 1, [0.0], [math.inf]) if soft else None)
    e, P_N = tracking_error(x, ref[N]), terminal_weight(p[o + 2 * N:o + 2 * N + 6])
    J.append(ca.bilin(P_N, e, e))
    squares.append((e, P_N))
    w, g = ca.vertcat(*w), ca.vertcat(*g)
    lam_f, lam_g = ca.SX.sym("lam_f"), ca.SX.sym("lam_g", g.numel())
    H = ca.SX(w.numel(), w.numel())
    for r, W in squares:
        Jr = ca.jacobian(r, w)
        H += 2.0 * Jr.T @ W @ Jr
    # geometric lane rows are concave (g >= 0): their curvature weighted by min(lam, 0) is PSD, and without
    # it sqpmethod stalls whenever the robot presses against the lane edge
    H = lam_f * H
    curved = [n for n, (kind, _, _) in enumerate(g_labels) if geometric and kind in ("lane", "arc")]
    if curved:
        H += ca.hessian(ca.dot(ca.fmin(lam_g[curved], 0.0), g[curved]), w)[0]
    gauss_newton = ca.Function("nlp_hess_l", [w, p, lam_f, lam_g], [H],
                               ["x", "p", "lam_f", "lam_g"], ["hess_gamma_x_x"])
    return OCP({"x": w, "p": p, "f": sum(J), "g": g}, N, tuple(w_labels), tuple(g_labels),
               np.array(lbx), np.array(ubx), np.array(lbg), np.array(ubg), gauss_newton, p.numel())


def make_solver(ocp: OCP, solver: str, max_iter: int, tol: float, hessian: str = "exact") -> ca.Function:
    """casadi nlpsol for the OCP: sqp (sqpmethod + qrqp), ipopt or fatrop, silent, never raising on failure;
    hessian: exact | gauss_newton (the constraint curvature and the cost's second-order residual terms dropped)."""
    common = {"print_time": False, "error_on_fail": False}
    if hessian == "gauss_newton":  # sqpmethod takes the full symmetric matrix, IPOPT its upper triangle
        H, args = ocp.gauss_newton, ocp.gauss_newton.sx_in()
        common["hess_lag"] = H if solver == "sqp" else ca.Function(
            H.name(), args, [ca.triu(H(*args))], H.name_in(), H.name_out())
    if solver == "sqp":
        opts = {**common, "qpsol": "qrqp", "max_iter": max_iter, "tol_pr": tol, "tol_du": tol,
                "print_header": False, "print_iteration": False, "print_status": False,
                "qpsol_options": {"print_iter": False, "print_header": False, "error_on_fail": False}}
        return ca.nlpsol("nmpc", "sqpmethod", ocp.nlp, opts)
    if solver == "ipopt":
        opts = {**common, "ipopt": {"print_level": 0, "sb": "yes", "max_iter": max_iter, "tol": tol,
                                    "warm_start_init_point": "yes"}}
        return ca.nlpsol("nmpc", "ipopt", ocp.nlp, opts)
    if solver == "fatrop":
        opts = {**common, "structure_detection": "auto", "equality": (ocp.lbg == ocp.ubg).tolist(),
                "fatrop": {"print_level": 0, "max_iter": max_iter, "tol": tol}}
        return ca.nlpsol("nmpc", "fatrop", ocp.nlp, opts)
    raise ConfigError("solver", solver, "must be one of 'sqp', 'ipopt', 'fatrop'")


def shift_maps(ocp: OCP, j: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Index maps (into w, into g) that shift a solution by j intervals (0 <= j < N) for a warm start.

    Every entry of stage k takes the same entry of stage min(k + j, last stage of its kind); for j > 0
    the multipliers of x_0 = x(t) take those of gap j - 1 (both constrain the state that becomes x_0).
    """
    def remap(labels):
        pos = {label: n for n, label in enumerate(labels)}
        last = {}
        for kind, _, k in labels:
            last[kind] = max(last.get(kind, k), k)
        return np.array([pos[("gap", i, j - 1)] if kind == "init" and j else pos[(kind, i, min(k + j, last[kind]))]
                         for kind, i, k in labels], dtype=int)
    return remap(ocp.w_labels), remap(ocp.g_labels)


@dataclass(frozen=True)
class Build:
    """What ``reset`` builds from a configuration: the transcription, the nlpsol, its bound arguments (DM)
    and the warm-start shift Functions by j (filled on first use). All of it is a pure function of the
    configuration: nothing in it changes with a run (warm starts, parameters, plans and counts live on the
    controller), so one Build serves any number of runs."""

    ocp: OCP
    solver: ca.Function
    args: dict
    shifts: dict


def solver_build(cfg, limits, bound: float, kappa: float, r_hw: float) -> Build:
    """The Build of NMPC config ``cfg`` for the input box ``limits``, the lane bound r_hw - margin [m], the
    path's maximum curvature kappa [1/m] and the half-width r_hw [m].

    Cached per process and thread (a bounded LRU) on everything that defines it: the transcription's and the
    solver's arguments. A sweep then transcribes and builds each configuration once per worker, not once per
    run (35-38 ms each). Per thread because ``stats()`` of a casadi Function reads its last call's memory,
    which two threads calling one Function would share."""
    as_key = lambda M: tuple(tuple(float(v) for v in row) for row in M)  # noqa: E731
    hessian = cfg.hessian or ("gauss_newton" if cfg.solver == "sqp" else "exact")
    return _solver_build(threading.get_ident(), cfg.N, float(cfg.delta), cfg.substeps, as_key(cfg.Q), as_key(cfg.R),
                         (float(limits.v_min), float(limits.w_min)), (float(limits.v_max), float(limits.w_max)),
                         cfg.lane, float(bound), float(cfg.slack_weight), cfg.lane_offset, float(kappa), float(r_hw),
                         cfg.solver, cfg.max_iter, float(cfg.tol), hessian)


@functools.lru_cache(maxsize=16)  # bounded: a falsifier or sweep over lane widths makes new keys without end
def _solver_build(thread: int, N, delta, substeps, Q, R, lower, upper, lane, bound, slack_weight, lane_offset, kappa,
                  r_hw, solver, max_iter, tol, hessian) -> Build:
    ocp = transcribe(N, delta, substeps, Q, R, lower, upper, lane, bound, slack_weight, lane_offset, kappa, r_hw)
    args = {"lbx": ca.DM(ocp.lbx), "ubx": ca.DM(ocp.ubx), "lbg": ca.DM(ocp.lbg), "ubg": ca.DM(ocp.ubg)}
    return Build(ocp, make_solver(ocp, solver, max_iter, tol, hessian), args, {})


@register("nmpc")
class NMPC(Controller):
    """CasADi NMPC tracker (module docstring); periodic at 1 / delta unless another trigger is given."""

    @dataclass(frozen=True)
    class Config:
        """N: intervals; delta: interval [s]; substeps: RK4 steps per interval (M); Q, R: weights (3x3 PSD,
        2x2 PD); lane: off | soft (L1 slack) | hard; lane_offset: geometric (distance to the path) |
        paper (offset from the reference point of the same instant); lane_margin: tightening of r_hw [m];
        slack_weight: rho [1/m]; solver: sqp | ipopt | fatrop; hessian: exact | gauss_newton, None = the
        solver's default (sqp: gauss_newton, ipopt and fatrop: exact);
        max_iter, tol: solver limits;
        fallback: brake | feedforward once the last plan is used up; knots: P_N schedule points per period."""

        N: int = 20
        delta: float = 0.05
        substeps: int = 1
        Q: tuple[tuple[float, ...], ...] = IDENTITY3
        R: tuple[tuple[float, ...], ...] = IDENTITY2
        lane: Literal["off", "soft", "hard"] = "off"
        lane_offset: Literal["geometric", "paper"] = "geometric"
        lane_margin: float = 0.02
        slack_weight: float = 1000.0
        solver: Literal["sqp", "ipopt", "fatrop"] = "sqp"
        hessian: Optional[Literal["exact", "gauss_newton"]] = None
        max_iter: int = 50
        tol: float = 1e-6
        fallback: Literal["brake", "feedforward"] = "feedforward"
        knots: int = 64

        def __post_init__(self):
            LQR.Config(Q=self.Q, R=self.R)  # the weights are checked exactly as the LQR's are
            for name, least in (("N", 1), ("substeps", 1), ("max_iter", 1), ("knots", 2)):
                if getattr(self, name) < least:
                    raise ConfigError(name, getattr(self, name), f"must be at least {least}")
            for name in ("delta", "slack_weight", "tol"):
                check_number(name, getattr(self, name), "positive")
            if self.solver == "fatrop" and self.hessian == "gauss_newton":
                raise ConfigError("hessian", self.hessian, "fatrop takes the exact Hessian only")
            check_number("lane_margin", self.lane_margin, "non-negative", "m")

    def default_trigger(self) -> dict:
        """Periodic at the shooting interval: one solve per 1 / delta [Hz]."""
        return {"kind": "periodic", "rate_hz": 1.0 / self.config.delta}

    def check(self, problem: Problem) -> None:
        """delta must be a whole number of plant steps dt (else the periodic solve, rounded to whole steps,
        would not fall on the shooting grid); with a lane constraint, r_hw - lane_margin must be above 0."""
        steps = self.config.delta / problem.dt
        if abs(steps - round(steps)) > 1e-9 * max(1.0, steps) or round(steps) < 1:
            raise ConfigError("delta", self.config.delta, f"must be a whole multiple of dt = {problem.dt} s "
                              f"(e.g. {max(1, round(steps)) * problem.dt:g})")
        if self.config.lane != "off" and problem.lane.half_width - self.config.lane_margin <= 0:
            raise ConfigError("lane_margin", self.config.lane_margin,
                              f"must be below the lane half-width r_hw = {problem.lane.half_width} m")

    def reset(self, problem: Problem, *, seed: int) -> None:
        super().reset(problem, seed=seed)
        cfg = self.config
        bound = problem.lane.half_width - cfg.lane_margin
        lim = problem.limits
        self._r_hw, self._bound = problem.lane.half_width, bound
        self._kappa = 1.0 / problem.reference.min_radius()  # 0 for a straight path
        self._geometric = cfg.lane != "off" and cfg.lane_offset == "geometric"
        build = solver_build(cfg, lim, bound, self._kappa, self._r_hw)
        self._ocp = ocp = build.ocp
        self._solver, self._args, self._shifts = build.solver, build.args, build.shifts
        self._terminal_schedule(problem.reference)
        self._p = np.zeros(ocp.np)
        self._offsets = cfg.delta * np.arange(cfg.N + 1)
        self._u_index = ocp.where("u").ravel()
        self._s_index = ocp.where("s")[1:].ravel() if cfg.lane == "soft" else None  # predicted states only
        self._brake = lim.clip(0.0, 0.0)
        self._plan = None  # (t_plan [s], (N, 2) inputs) of the last successful solve
        self._warm = None  # (t [s], (w, lam_x, lam_g) as DM) of the last successful solve
        self._x_index = ocp.where("x")
        self._plan_xy = None  # (N + 1, 2) predicted positions of the last successful solve
        self._frames_s = self._frames_next = None  # path parameters of the lane frames, stages 0..N
        self._s0 = None  # closest-point hint [s] of the measured position
        self._relaxed = False  # whether the last parameters had |d(p(t))| > r_hw - margin
        N = cfg.N
        self._frames_view = self._p[ocp.lane_at:ocp.lane_at + 5 * N].reshape(N, 5) if self._geometric else None
        m = np.arange(2, N + 1)[None, :] + np.arange(N)[:, None]  # source stage of stage k at shift j
        self._over, self._src = np.maximum(m - N, 0), np.minimum(m, N)

        self._status: Counter = Counter()
        self._counts = dict.fromkeys(("solves", "failures", "plan_steps", "fallbacks", "fallback_uncertified",
                                      "deadline_misses", "lane_relaxed", "iterations"), 0)
        self._slack_max = 0.0
        self._solve_times: list[float] = []

    def _terminal_schedule(self, ref) -> None:
        """P_N at ``knots`` points of one reference period (continuous-time Riccati, python-control)."""
        cfg = self.config
        _, self._P_schedule = riccati_schedule(ref, np.array(cfg.Q), np.array(cfg.R), cfg.knots)

    def terminal_weight_at(self, t: float) -> np.ndarray:
        """Upper triangle of P_N at time t [s], interpolated linearly in the reference phase."""
        P = self._P_schedule(t)
        return np.array([P[3 * i + j] for i, j in _TRIU])

    def parameters(self, t: float, x) -> np.ndarray:
        """The parameter vector p at time t [s] for measured state x (layout in ``OCP``).

        Headings come from the path tangents at t + k Delta (s = t), unwrapped along the horizon (valid
        while |w_d| Delta < pi) and shifted as a whole onto the 2 pi branch within pi of x[2]."""
        ref = self.problem.reference
        N, p = self.config.N, self._p
        times = t + self._offsets
        pos, tan = ref.path_frames(times)
        heading = np.arctan2(tan[:, 1], tan[:, 0])
        turn = np.diff(heading)
        heading[1:] = heading[0] + np.cumsum(turn + nearest_turn(turn, 0.0))
        heading += nearest_turn(heading[0], x[2])
        p[0:3] = x
        zeta = p[3:6 + 3 * N].reshape(N + 1, 3)
        zeta[:, :2], zeta[:, 2] = pos, heading
        p[6 + 3 * N:6 + 5 * N] = ref.feedforwards(times[:-1]).ravel()
        p[6 + 5 * N:6 + 5 * N + 6] = self.terminal_weight_at(times[-1])
        if self._geometric:
            self._speeds = p[6 + 3 * N + 2:6 + 5 * N:2]  # v_d at t + k Delta, k = 1..N-1: stages 2..N
            self._lane_parameters(t, x, p[self._ocp.lane_at:])
        return p

    def _shift_index(self, t: float) -> int:
        """Intervals j since the last successful solve, -1 without one."""
        return -1 if self._warm is None else int((t - self._warm[0]) / self.config.delta + 0.5)

    def _foot(self, x) -> tuple[float, float, float, float, float]:
        """Closest path point of the position of x: (s*, c_x, c_y, t_x, t_y), warm-started."""
        s, cx, cy, tx, ty, _ = self.problem.reference.foot(x[0], x[1], self._s0, self._r_hw)
        self._s0 = s
        return s, cx, cy, tx, ty

    def _inward_reach(self, th: float, nx: float, ny: float) -> np.ndarray:
        """Distance [m] the box can certainly move the robot along the inward normal (nx, ny) by stage k = 1..N:
        turn in place onto +-(nx, ny) at the smaller |w| bound, then drive straight (forwards, or backwards if
        the box allows v < 0) at the corresponding |v| bound; the normal line keeps d exact."""
        lim = self.problem.limits
        along = math.cos(th) * nx + math.sin(th) * ny
        turn = math.acos(max(-1.0, min(1.0, along)))
        options = [(turn, lim.v_max)] if lim.v_max > 0 else []
        if lim.v_min < 0:
            options.append((math.pi - turn, -lim.v_min))
        w = min(-lim.w_min, lim.w_max)
        if not options or w <= 0:
            return np.zeros(self.config.N)
        return np.max([speed * np.maximum(0.0, self._offsets[1:] - angle / w) for angle, speed in options], axis=0)

    def _lane_parameters(self, t: float, x, out: np.ndarray) -> None:
        """The geometric lane block of p (layout in ``OCP``): frames, bounds B_k and M_k (module docstring)."""
        N, ref = self.config.N, self.problem.reference
        if not math.isfinite(x[0] + x[1]):
            out[:] = math.nan
            return
        s0, cx, cy, tx, ty = self._foot(x)
        d_signed = to_frame(x[0] - cx, x[1] - cy, tx, ty)[1]
        d0 = abs(d_signed)
        j = self._shift_index(t)
        if 0 <= j < N and self._plan_xy is not None:  # stages 2..N from the previous plan's stages k + j
            over, src = self._over[j], self._src[j]
            X, S = self._plan_xy, self._frames_s
            P = X[src] + over[:, None] * (X[N] - X[N - 1])
            hint = S[src] + over * (S[N] - S[N - 1])
            c, tan = ref.path_frames(hint)
        else:  # cold: frames along the path from the measured position's foot at the reference's pace
            hint = s0 + self._offsets[2:]
            c, tan = ref.path_frames(hint)
            P = c
        # one Gauss-Newton step s += t'(P - c) / |c'(s)|, |c'| taken as v_d of the stage's time (any s gives a
        # valid frame: the step only moves it towards the foot point)
        s = hint + ((P - c) * tan).sum(axis=1) / self._speeds
        c, tan = ref.path_frames(s)
        frames = self._frames_view
        frames[0, :4] = cx, cy, tx, ty
        frames[1:, 0:2], frames[1:, 2:4] = c, tan
        R = self._bound
        self._relaxed = d0 > R
        B = frames[:, 4]
        if d0 > R:  # a start in the margin band: B_k follows half of what the box can reach inwards
            nx, ny = (ty, -tx) if d_signed > 0 else (-ty, tx)  # inward normal
            B[:] = np.maximum(R, d0 - 0.5 * self._inward_reach(x[2], nx, ny))
        else:
            B[:] = R
        out[5 * N] = self._r_hw - max(d0, B[0])
        out[5 * N + 1:] = self._r_hw - B[:-1]  # B is non-increasing along the horizon
        np.maximum(out[5 * N:], 0.0, out=out[5 * N:])
        self._frames_next = np.concatenate(((s0, s0), s))

    def _shift(self, j: int) -> ca.Function:
        """casadi Function (w, lam_x, lam_g) -> the same shifted by j intervals (built on first use)."""
        if j not in self._shifts:
            iw, ig = (m.tolist() for m in shift_maps(self._ocp, j))
            ocp = self._ocp
            w, lam_x, lam_g = ca.SX.sym("w", ocp.nw), ca.SX.sym("lam_x", ocp.nw), ca.SX.sym("lam_g", len(ocp.lbg))
            self._shifts[j] = ca.Function(f"shift{j}", [w, lam_x, lam_g], [w[iw], lam_x[iw], lam_g[ig]])
        return self._shifts[j]

    def _cold_start(self, p: np.ndarray) -> tuple:
        """Initial guess from the reference: x_0 = x(t), x_k = zeta_d,k (k > 0), u_k = u_ss,k, s_k = 0,
        zero multipliers. With the geometric lane the reference is read along the path from the measured
        position's foot s*: x_k = zeta_d(s* + k Delta) (heading on the measured branch), u_k = u_ss(s* + k Delta),
        the guess the cold lane frames are built on."""
        ocp, N = self._ocp, self.config.N
        w = np.zeros(ocp.nw)
        states = ocp.where("x")
        if self._geometric:
            s = self._s0 + self._offsets
            zeta = self.problem.reference.states(s)
            zeta[:, 2] += nearest_turn(zeta[0, 2], p[2])
            w[states.ravel()] = zeta.ravel()
            w[self._u_index] = self.problem.reference.feedforwards(s[:-1]).ravel()
        else:
            w[states.ravel()] = p[3:6 + 3 * N]
            w[self._u_index] = p[6 + 3 * N:6 + 5 * N]
        w[states[0]] = p[0:3]
        return ca.DM(w), ca.DM.zeros(ocp.nw), ca.DM.zeros(len(ocp.lbg))

    def solve(self, t: float, x):
        """One update's NLP solve: (status, plan as an (N, 2) array or None, wall time [s]). With the geometric
        lane a successful cold solve is repeated once with the frames re-projected from its own plan."""
        cold = not 0 <= self._shift_index(t) < self.config.N
        status, plan, elapsed = self._solve_once(t, x)
        if cold and plan is not None and self._geometric:
            again, better, more = self._solve_once(t, x)
            elapsed += more
            if better is not None:
                status, plan = again, better
        return status, plan, elapsed

    def _solve_once(self, t: float, x):
        p = self.parameters(t, x)
        if not np.isfinite(p).all():
            return "nan_parameter", None, 0.0
        j = self._shift_index(t)
        if 0 <= j < self.config.N:
            x0, lam_x0, lam_g0 = self._shift(j).call(list(self._warm[1]))
        else:
            x0, lam_x0, lam_g0 = self._cold_start(p)
        t0 = perf_counter()
        try:
            res = self._solver(x0=x0, p=ca.DM(p), lam_x0=lam_x0, lam_g0=lam_g0, **self._args)
        except RuntimeError as exc:  # casadi raises on ill-posed input; a failure, never a crash
            warnings.warn(f"nmpc: {self.config.solver} raised at t = {t:.6g} s: {str(exc).splitlines()[-1]}",
                          RuntimeWarning, stacklevel=2)
            return "exception", None, perf_counter() - t0
        elapsed = perf_counter() - t0
        stats = self._solver.stats()
        self._counts["iterations"] += stats.get("iter_count", 0)
        if not stats["success"]:
            return str(stats["return_status"]), None, elapsed
        w = np.array(res["x"].nonzeros())
        if not np.isfinite(w).all():
            return "nonfinite_solution", None, elapsed
        if self._s_index is not None:
            self._slack_max = max(self._slack_max, float(w[self._s_index].max()))
        self._warm = (t, (res["x"], res["lam_x"], res["lam_g"]))
        self._plan_xy, self._frames_s = w[self._x_index[:, :2]], self._frames_next
        return str(stats["return_status"]), w[self._u_index].reshape(-1, 2), elapsed

    def update(self, t, x):
        status, plan, elapsed = self.solve(t, x)
        c = self._counts
        c["solves"] += 1
        c["deadline_misses"] += elapsed > self.config.delta
        c["lane_relaxed"] += self._relaxed
        if status != "nan_parameter":
            self._solve_times.append(elapsed)
        self._status[status] += 1
        if plan is not None:
            self._plan = (t, plan)
            return tuple(plan[0].tolist())
        c["failures"] += 1
        self._warm = None
        if self._plan is not None:
            j = int((t - self._plan[0]) / self.config.delta + 1e-9)
            if j < self.config.N:
                c["plan_steps"] += 1
                return tuple(self._plan[1][j].tolist())
        c["fallbacks"] += 1
        if self.config.fallback == "feedforward":
            u = self.problem.limits.clip(*self.problem.reference.feedforward(t))
            if self.config.lane == "off" or self.certified(x, u):
                return u
            c["fallback_uncertified"] += 1
        return self._brake

    def certified(self, x, u) -> bool:
        """Whether holding u (in the box) for Delta from x passes the geometric rows of stages 0 and 1:
        mu(u) <= M_0 and the exact distance of F(x, u) at most B_1 = max(r_hw - margin, |d(x)|)."""
        if not all(math.isfinite(float(v)) for v in (*x, *u)):
            return False
        _, cx, cy, tx, ty = self._foot(x)
        B_1 = max(self._bound, abs(to_frame(x[0] - cx, x[1] - cy, tx, ty)[1]))
        if interval_bulge(u, self.config.delta, self._kappa, self._r_hw) > self._r_hw - B_1:
            return False
        z, M = tuple(x), self.config.substeps
        for _ in range(M):
            z = self.problem.model.step(*z, u[0], u[1], self.config.delta / M)
        d1 = self.problem.lane.offset(z[:2], 0.0, "geometric")
        return abs(d1) <= B_1

    def diagnostics(self) -> dict[str, float]:
        c = self._counts
        out = {key: float(value) for key, value in c.items() if key != "iterations"}
        out["iterations_mean"] = c["iterations"] / c["solves"] if c["solves"] else math.nan
        times = np.array(self._solve_times) * 1e3
        out["solve_ms_p50"] = float(np.median(times)) if len(times) else math.nan
        out["solve_ms_max"] = float(times.max()) if len(times) else math.nan
        if self.config.lane == "soft":
            out["slack_max"] = self._slack_max
        out.update({f"status.{key}": float(n) for key, n in self._status.items()})
        return out
