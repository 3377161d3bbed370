"""Nonlinear MPC tracker built with CasADi ``nlpsol``: multiple shooting, RK4, warm-started.

Optimal control problem solved at each update time t (N intervals of length Delta):

  min  Delta sum_k<N [e_k' Q e_k + (u_k - u_ss,k)' R (u_k - u_ss,k)] + e_N' P_N e_N + rho sum_k<=N s_k
  s.t. x_0 = x(t),  x_{k+1} = F(x_k, u_k)                         (RK4, M substeps of Delta / M)
       u_min <= u_k <= u_max                                        (eq. 13)
       |e_lat(x_k, k)| <= r_hw - margin + s_k, s_k >= 0, k = 1..N  (lane "soft"; "hard": s_k = 0)

- e_k = (R(th_d,k)'(p_k - p_d,k), 2 sin((th_k - th_d,k) / 2)): the reference-frame error of lqr.py with the
  heading entry in a smooth wrapped form, so that Q_33 e_3^2 = Q_33 2 (1 - cos e_th) and e_3 = e_th + O(e_th^3).
- The reference is time varying over the horizon: zeta_d(t + k Delta), u_ss(t + k Delta), its heading
  shifted by the 2 pi multiple that puts theta_d(t) within pi of the measured heading (the plant's branch).
- P_N: the continuous-time LQR Riccati solution of the linearised error model (lqr.error_model) at
  u_ss(t + N Delta), scheduled over one reference period and interpolated; the stage cost is Delta times
  the integrand, so P_N is the consistent cost-to-go.
- Lane offset in the NLP is the paper-mode offset with respect to the predicted reference point:
  e_lat,k = n(th_d,k)'(p_k - p_d,k), i.e. e_k[1], linear in the decision variables (th_d,k is a
  parameter), so its multipliers add nothing to the Lagrangian Hessian. The constraint acts on every
  predicted state x_1..x_N; a soft lane also softens x_0 (measured: its slack is a constant cost) to keep
  every stage alike. The metrics judge safety on the geometric lane regardless.

The NLP is built once per ``reset`` with every time-varying quantity in one parameter vector
p = (x(t), zeta_d,0..N, u_ss,0..N-1, P_N upper triangle). Each update starts from the previous primal
and dual solution shifted by j = round((t - t_prev) / Delta) intervals (j = 1 at the default 20 Hz), or
cold from the reference when there is none or j >= N; all solver arguments are casadi DM.

Failure handling: a solve fails when ``stats()['success']`` is false (its ``return_status`` is counted),
when the parameter vector is not finite (status ``nan_parameter``, not sent to the solver), when the
solver raises (``exception``) or returns a non-finite point (``nonfinite_solution``). Then the last
successful plan is applied at its index floor((t - t_plan) / Delta) while that is below N, and after
that the fallback (``brake``: the input box's point nearest (0, 0); ``feedforward``: u_ss(t)); the warm
start is reset to the reference (u = u_ss, zero multipliers). A solver call longer than Delta [s] wall
time counts as a deadline miss. ``diagnostics()`` has the counts (solves, failures, plan_steps,
fallbacks, deadline_misses), ``status.<return_status>`` counts, the mean iterations, the solver call's
p50 and max [ms] and, for a soft lane, the largest slack on a predicted state [m].

Solvers: ``sqp`` = sqpmethod with qrqp, by default with a Gauss-Newton Hessian (the cost's squares
only: positive semidefinite, so qrqp never sees an indefinite QP; with the exact Hessian large lane
multipliers made sqpmethod diverge from cold starts); ``ipopt``; ``fatrop`` (exact Hessian, stage
structure detected automatically from the variable and constraint order). bench/bench_nmpc.py measures
them: sqp is the fastest that meets the 1e-4 accuracy test, hence the default.
"""

from __future__ import annotations

import math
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
    ("lane", row, k) for the lane rows on x_k. Stage order: gap_k, (init,) lane_k, and lane_N last:
    the order fatrop's structure detection accepts (dynamics first, then the stage's path rows).
    Layout of p: x(t) (3), zeta_d,0..N (3 (N + 1)), u_ss,0..N-1 (2 N), P_N upper triangle (6).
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

    @property
    def nw(self) -> int:
        return len(self.w_labels)

    @property
    def np(self) -> int:
        return 3 + 3 * (self.N + 1) + 2 * self.N + 6

    def where(self, kind: str) -> np.ndarray:
        """Positions in w of every entry of this kind, stage-major: shape (stages, components)."""
        rows = sorted((k, i, n) for n, (kd, i, k) in enumerate(self.w_labels) if kd == kind)
        stages = len({k for k, _, _ in rows})
        return np.array([n for _, _, n in rows]).reshape(stages, -1)


def transcribe(N: int, delta: float, substeps: int, Q, R, lower, upper, lane: str = "off",
               bound: float = math.inf, slack_weight: float = 1e3) -> OCP:
    """Multiple-shooting transcription (module docstring). lower/upper: input box [m/s, rad/s];
    lane: off | soft | hard; bound: r_hw - margin [m]; slack_weight: rho of the L1 slack [1/m]."""
    F = discrete_model(delta, substeps)
    Q, R = ca.DM(np.asarray(Q, dtype=float)), ca.DM(np.asarray(R, dtype=float))
    soft = lane == "soft"
    p = ca.SX.sym("p", 3 + 3 * (N + 1) + 2 * N + 6)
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

    def lane_rows(k, x, s):
        e_lat = tracking_error(x, ref[k])[1]  # linear in x: theta_d,k is a parameter
        if soft:
            row("lane", k, ca.vertcat(e_lat - s, e_lat + s), [-math.inf, -bound], [bound, math.inf])
            J.append(slack_weight * s)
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
        lane_rows(k, x, s)
        x = x_next
    lane_rows(N, x, var("s", N, 1, [0.0], [math.inf]) if soft else None)
    e, P_N = tracking_error(x, ref[N]), terminal_weight(p[o + 2 * N:o + 2 * N + 6])
    J.append(ca.bilin(P_N, e, e))
    squares.append((e, P_N))
    w, g = ca.vertcat(*w), ca.vertcat(*g)
    lam_f, lam_g = ca.SX.sym("lam_f"), ca.SX.sym("lam_g", g.numel())
    H = ca.SX(w.numel(), w.numel())
    for r, W in squares:
        Jr = ca.jacobian(r, w)
        H += 2.0 * Jr.T @ W @ Jr
    gauss_newton = ca.Function("nlp_hess_l", [w, p, lam_f, lam_g], [lam_f * H],
                               ["x", "p", "lam_f", "lam_g"], ["hess_gamma_x_x"])
    return OCP({"x": w, "p": p, "f": sum(J), "g": g}, N, tuple(w_labels), tuple(g_labels),
               np.array(lbx), np.array(ubx), np.array(lbg), np.array(ubg), gauss_newton)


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


@register("nmpc")
class NMPC(Controller):
    """CasADi NMPC tracker (module docstring); periodic at 1 / delta unless another trigger is given."""

    @dataclass(frozen=True)
    class Config:
        """N: intervals; delta: interval [s]; substeps: RK4 steps per interval (M); Q, R: weights (3x3 PSD,
        2x2 PD); lane: off | soft (L1 slack) | hard; lane_margin: tightening of r_hw [m];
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

    def reset(self, problem: Problem, *, seed: int) -> None:
        super().reset(problem, seed=seed)
        cfg = self.config
        bound = problem.lane.half_width - cfg.lane_margin
        if cfg.lane != "off" and bound <= 0:
            raise ConfigError("lane_margin", cfg.lane_margin,
                              f"must be below the lane half-width {problem.lane.half_width} m")
        lim = problem.limits
        self._ocp = ocp = transcribe(cfg.N, cfg.delta, cfg.substeps, cfg.Q, cfg.R, lim.lower, lim.upper,
                                     cfg.lane, bound, cfg.slack_weight)
        hessian = cfg.hessian or ("gauss_newton" if cfg.solver == "sqp" else "exact")
        self._solver = make_solver(ocp, cfg.solver, cfg.max_iter, cfg.tol, hessian)
        self._args = {"lbx": ca.DM(ocp.lbx), "ubx": ca.DM(ocp.ubx), "lbg": ca.DM(ocp.lbg), "ubg": ca.DM(ocp.ubg)}
        self._shifts: dict[int, ca.Function] = {}
        self._terminal_schedule(problem.reference)
        self._p = np.zeros(ocp.np)
        self._offsets = cfg.delta * np.arange(cfg.N + 1)
        self._u_index = ocp.where("u").ravel()
        self._s_index = ocp.where("s")[1:].ravel() if cfg.lane == "soft" else None  # predicted states only
        self._brake = lim.clip(0.0, 0.0)
        self._plan = None  # (t_plan [s], (N, 2) inputs) of the last successful solve
        self._warm = None  # (t [s], (w, lam_x, lam_g) as DM) of the last successful solve
        self._status: Counter = Counter()
        self._counts = dict.fromkeys(("solves", "failures", "plan_steps", "fallbacks", "deadline_misses",
                                      "iterations"), 0)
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
        p[6 + 5 * N:] = self.terminal_weight_at(times[-1])
        return p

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
        zero multipliers."""
        ocp, N = self._ocp, self.config.N
        w = np.zeros(ocp.nw)
        states = ocp.where("x")
        w[states.ravel()] = p[3:6 + 3 * N]
        w[states[0]] = p[0:3]
        w[self._u_index] = p[6 + 3 * N:6 + 5 * N]
        return ca.DM(w), ca.DM.zeros(ocp.nw), ca.DM.zeros(len(ocp.lbg))

    def solve(self, t: float, x):
        """One NLP solve: (status, plan as an (N, 2) array or None, wall time [s])."""
        p = self.parameters(t, x)
        if not np.isfinite(p).all():
            return "nan_parameter", None, 0.0
        j = -1 if self._warm is None else int((t - self._warm[0]) / self.config.delta + 0.5)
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
        return str(stats["return_status"]), w[self._u_index].reshape(-1, 2), elapsed

    def update(self, t, x):
        status, plan, elapsed = self.solve(t, x)
        c = self._counts
        c["solves"] += 1
        c["deadline_misses"] += elapsed > self.config.delta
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
        if self.config.fallback == "brake":
            return self._brake
        return self.problem.reference.feedforward(t)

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
