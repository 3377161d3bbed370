"""CBF-QP lane-keeping safety filter around any registered nominal controller (OSQP).

At each update the nominal input u_nom is replaced by the solution of

    min_{u, delta}  ||u - u_nom||^2_H + rho delta^2 + rho_1 delta
    s.t.            L_g h(x) u + delta >= -eta(h(x)) - dh/dt|_{u=0}     (CBF condition, eq. 12)
                    u_min <= u <= u_max,  delta >= 0                    (actuator box, eq. 13)

with H = diag(H), rho = ``slack_weight`` and rho_1 = ``slack_linear``; rho = 0 makes the row
hard (delta = 0). The linear price keeps delta exactly 0 while the row's multiplier is below
rho_1 (so the slack acts only near infeasibility), and it keeps the slack's bound active at
delta = 0, so OSQP's polish always has an active set (with none, OSQP 1.1.3 prints "Polishing
not needed" to stdout at every such step, whatever ``verbose`` says). Measured on random
instances, OSQP's ADMM needs thousands of iterations when the slack is needed and rho >= 1e4
(about 1 in 10 reaches max_iter), or when the price is linear only: hence rho = rho_1 = 100.
Lane barriers (DESIGN.md, "Lateral offset"):

``lookahead`` (default, sound): h_l = r_hw - l - |d(p_l)|, p_l = p + l (cos th, sin th), d the
  signed geometric offset of p_l (closest path point s*). The distance from p to the path is
  at most l + |d(p_l)|, so h_l >= 0 implies the robot is in the geometric lane. Since
  t(s*)'(c(s*) - p_l) = 0, d' = n(s*)' p_l' with p_l' = v (cos th, sin th) + l w (-sin th, cos th):
  both v and w appear in L_g h_l, and L_f h_l = 0, dh_l/dt = 0 (time-invariant barrier).
``paper``: h = r_hw - |e_lat|, e_lat = n_d(t)'(p - p_d(t)) (the paper's d_proj), with
  e_lat' = v sin(th - th_d) - w_d e_lon. The angular rate w does not appear (relative degree 2
  in w): L_g h = (-sgn(e_lat) sin(th - th_d), 0), so this filter can only act through v.

What is guaranteed (look-ahead barrier). C_l = {x : h_l(x) >= 0} lies inside the geometric lane. If
x(0) is in C_l, the input box contains u = 0 (then u = 0 satisfies the row with delta = 0, since
L_f h_l = dh_l/dt = 0) and the row is hard (``slack_weight = 0``), the continuous-time closed loop
u(t) = QP(x(t)) keeps h_l(x(t)) >= 0 for all t >= 0 (forward invariance of C_l: h_l' >= -eta(h_l)), so the
robot stays in the lane. Not covered: the sampled loop (the row holds at the update instants only;
between updates, dt apart, h_l can dip by O(dt^2) per step), a soft row (delta > 0 when the nominal
pushes hard enough), noise, disturbance and model mismatch, and the kink of |d| at a figure-eight's
crossing. A start inside the lane can lie outside C_l (the look-ahead point already outside): with
``start = "shrink"`` (default) the first update shrinks l to the largest of ``_START_GRID`` fractions of
the configured l with h_l(x(0)) >= 0 (kept for the run); with ``start = "fixed"`` l is kept. Either way
``diagnostics()`` reports ``start_h`` (h_l(x(0)) with the l in use), ``start_certified`` (1 if it is
>= 0, 0 otherwise: the guarantee does not apply to this run) and ``lookahead_used`` [m].

eta(h) = lam h ("linear", lam [1/s]) or lam h^3 ("cubic", lam [1/(m^2 s)]). |d| is not
differentiable at d = 0; there sgn(0) = +1 is used (h is at its maximum, the row is slack).

Every result is checked: x is read only when the solver reports solved, then the box and the
CBF row are verified within ``tol``; NaN/Inf in the data is caught before the solve
(``QPDataError`` naming the term). Any failure applies ``fallback`` and is counted in
``diagnostics()``, with one warning per cause and run.

Skipped solves. Without the CBF row the QP separates (H diagonal): its optimum is u = clip(u_nom) to the box
and delta = 0 (rho, rho_1 >= 0). When that point satisfies the row, L_g h clip(u_nom) >= b (in floating
point, as written; b includes the ``safety_event`` margin), it is feasible for the full QP and so its
optimum, the unique one (the objective is strictly convex in u, and in delta or delta is pinned to 0):
``solve`` returns it with status ``skipped`` and the backend is not called. OSQP's answer to the same QP is
that point within its tolerance, so a run moves only in its last bits (both filter rows of the robustness
suite, 10 draws per scenario, 20 s: states and inputs within 7e-13, update steps identical). The backend
keeps the warm start of its last call; warm-starting it from the skipped optimum (primal and dual) instead
changed iteration counts by noise only, so it is not done. Diagnostics: ``solves`` counts every update (a QP
posed), ``skipped`` those answered this way, ``status_<status>`` the backend calls by final status, and
``iter_mean`` / ``iter_max`` are over backend calls only (NaN when every QP was skipped): the calls left are
the ones with an active row, which take more iterations than the average call did before the shortcut.
"""

from __future__ import annotations

import math
import re
import warnings
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import scipy.sparse as sp

from lanebench.controllers.base import Controller, Problem
from lanebench.controllers.registry import make, register
from lanebench.controllers.triggers import SafetyEvent
from lanebench.plants.errors import ConfigError, LanebenchError, UnknownNameError, check_number
from lanebench.plants.frames import to_frame

# OSQP's default (0) adapts its step size rho on a time-based schedule, which for this 3-variable
# QP left 1 to 3 of 1200 random feasible instances at max_iter; adapting every 25 iterations, none.
_RHO_INTERVAL = 25
_RETRY_SETTINGS = ({}, {"scaling": 0})  # OSQP settings of the fresh attempts after a failed solve
_START_GRID = 64  # candidate look-aheads l k / 64, k = 64..1, tried at the first update (start = "shrink")


class QPDataError(LanebenchError, ValueError):
    """NaN or Inf in the filter's QP data; the message names the term."""


def _bad(term: str, value) -> QPDataError:
    return QPDataError(f"non-finite {term} = {value!r}")


class HalfspaceBoxQP:
    """min ||u - u_nom||^2_H + rho delta^2 + rho_1 delta  s.t.  a'u + delta >= b,  lo <= u <= hi,  delta >= 0.

    u = (v, w); H: diagonal weights (2,); rho: slack_weight (0: hard row, delta = 0); rho_1: slack_linear.
    ``P_delta`` and ``q_delta`` are the slack's entries of 0.5 z'Pz + q'z: with a hard row delta is
    pinned to 0 and given unit curvature, so P stays positive definite for every backend.
    ``solve`` returns (status, (v, w, delta) or None, iterations); v, w are returned clipped
    into the box after the box, delta's bounds and the row passed the check within ``tol``
    (relative to 1 + |bound| for the box and the row, absolute for delta). Subclasses implement
    ``_solve`` for one backend. ``shortcut = False`` (an instance attribute; tests and
    bench/bench_cbf_qp.py set it) sends every QP to the backend, skipped ones included.
    """

    shortcut = True

    def __init__(self, H, lower, upper, slack_weight: float, slack_linear: float, tol: float):
        self.H = (float(H[0]), float(H[1]))
        self.lo = (float(lower[0]), float(lower[1]))
        self.hi = (float(upper[0]), float(upper[1]))
        self.rho = float(slack_weight)
        self.P_delta = 2.0 * self.rho if self.rho > 0 else 2.0
        self.q_delta = float(slack_linear) if self.rho > 0 else 0.0
        self.delta_max = np.inf if self.rho > 0 else 0.0
        self.tol = tol = float(tol)
        self._box_tol = (*(x - tol * (1.0 + abs(x)) for x in self.lo), *(x + tol * (1.0 + abs(x)) for x in self.hi))

    def solve(self, u_nom, a, b) -> tuple[str, tuple[float, float, float] | None, int]:
        """Solve for u_nom = (v, w), CBF row a = (a_v, a_w) and bound b; raises QPDataError on NaN/Inf.
        When the box-clipped u_nom satisfies the row it is the optimum with delta = 0 (module doc,
        "Skipped solves"): returned with status "skipped" and 0 iterations, the backend not called."""
        if not math.isfinite(u_nom[0] + u_nom[1] + a[0] + a[1] + b):  # one test on the hot path
            for term, value in (("u_nom", u_nom[0]), ("u_nom", u_nom[1]), ("L_g h (CBF row)", a[0]),
                                ("L_g h (CBF row)", a[1]), ("CBF bound b = -eta(h) - dh/dt", b)):
                if not math.isfinite(value):
                    raise _bad(term, value)
        (lv, lw), (hv, hw) = self.lo, self.hi
        v, w = u_nom
        v = lv if v < lv else hv if v > hv else v
        w = lw if w < lw else hw if w > hw else w
        if a[0] * v + a[1] * w >= b and self.shortcut:
            return "skipped", (v, w, 0.0), 0
        status, z, iters = self._solve(u_nom, a, b)
        if status != "solved":  # ADMM's adaptive rho can collapse on degenerate rows: one retry
            status, z, more = self._retry(u_nom, a, b)
            iters += more
        if status != "solved":
            return status, None, iters
        v, w, delta = z
        tol = self.tol
        lv, lw, hv, hw = self._box_tol
        if not (lv <= v <= hv and lw <= w <= hw and -tol <= delta <= self.delta_max + tol
                and a[0] * v + a[1] * w + delta >= b - tol * (1.0 + abs(b))):  # False for NaN too
            return "check_failed", None, iters
        (lv, lw), (hv, hw) = self.lo, self.hi
        v = lv if v < lv else hv if v > hv else v
        w = lw if w < lw else hw if w > hw else w
        return "solved", (v, w, delta if delta > 0.0 else 0.0), iters

    def _solve(self, u_nom, a, b):
        raise NotImplementedError

    def _retry(self, u_nom, a, b):
        """Fresh attempts after a failed solve, one per entry of ``_RETRY_SETTINGS`` (seen, each ending at
        max_iter under the fixed rho interval: rho collapsing to 5e-4 on a row with a zero entry, which
        OSQP's default adaptation solves; slow ADMM convergence under a large slack weight, which the
        unscaled problem solves)."""
        iters = 0
        for settings in _RETRY_SETTINGS:
            status, z, more = self._solve_fresh(u_nom, a, b, settings)
            iters += more
            if status == "solved":
                break
        return status, z, iters

    def _solve_fresh(self, u_nom, a, b, settings: dict):
        """One cold solve with the backend's settings changed by ``settings``."""
        raise NotImplementedError


class OSQPCore(HalfspaceBoxQP):
    """The QP on one OSQP instance set up once; each solve updates q, A's data and l, warm-started.

    z = (v, w, delta); rows: 0 CBF (a_v, a_w, 1), 1 v box, 2 w box, 3 delta >= 0 (<= 0 when hard).
    A is built in CSC from an explicit pattern so that a_v = 0 or a_w = 0 keeps its slot.
    """

    def __init__(self, H, lower, upper, slack_weight, slack_linear, tol, *, eps_abs=1e-6, eps_rel=1e-6,
                 max_iter=4000):
        super().__init__(H, lower, upper, slack_weight, slack_linear, tol)
        import osqp  # heavy; imported when a filter is built, not with the registry

        self._solved = int(osqp.SolverStatus.OSQP_SOLVED)
        P = sp.csc_matrix((np.array([2.0 * self.H[0], 2.0 * self.H[1], self.P_delta]), np.array([0, 1, 2]),
                           np.array([0, 1, 2, 3])), shape=(3, 3))
        # column-major data: col v -> rows (0, 1), col w -> rows (0, 2), col delta -> rows (0, 3)
        self._Ax = np.array([0.0, 1.0, 0.0, 1.0, 1.0, 1.0])
        A = sp.csc_matrix((self._Ax.copy(), np.array([0, 1, 0, 2, 0, 3]), np.array([0, 2, 4, 6])), shape=(4, 3))
        self._q = np.array([0.0, 0.0, self.q_delta])
        self._l = np.array([-np.inf, self.lo[0], self.lo[1], 0.0])
        u = np.array([np.inf, self.hi[0], self.hi[1], self.delta_max])
        self._osqp, self._P, self._A, self._u = osqp, P, A, u
        self._infty = float(osqp.constant("OSQP_INFTY"))
        self._settings = dict(warm_starting=True, polishing=True, verbose=False, eps_abs=eps_abs, eps_rel=eps_rel,
                              max_iter=max_iter)
        self._solver = self._instance(adaptive_rho_interval=_RHO_INTERVAL)

    def _instance(self, **settings):
        """The extension-level solver (``osqp.OSQP()._solver``) of an OSQP instance set up on the current data."""
        prob = self._osqp.OSQP()
        prob.setup(self._P, self._q, sp.csc_matrix((self._Ax.copy(), self._A.indices, self._A.indptr), shape=(4, 3)),
                   self._l, self._u, **self._settings, **settings)
        return prob._solver

    def _solve(self, u_nom, a, b, solver=None):
        q, Ax, l = self._q, self._Ax, self._l
        q[0] = -2.0 * self.H[0] * u_nom[0]
        q[1] = -2.0 * self.H[1] * u_nom[1]
        Ax[0] = a[0]
        Ax[2] = a[1]
        l[0] = b if b > -self._infty else -self._infty  # as OSQP.update clips l
        if solver is None:
            solver = self._solver
            solver.update_data_vec(q, l, None)
            solver.update_data_mat(None, None, Ax, None)
        solver.solve()
        info = solver.info
        if info.status_val != self._solved:
            return info.status, None, info.iter
        return "solved", tuple(solver.solution.x.tolist()), info.iter

    def _solve_fresh(self, u_nom, a, b, settings):
        return self._solve(u_nom, a, b, self._instance(**settings))


class QpsolversCore(HalfspaceBoxQP):
    """The same QP through ``qpsolvers.solve_problem`` with any installed backend (a cross-check:
    a fresh problem every call, no warm start)."""

    def __init__(self, H, lower, upper, slack_weight, slack_linear, tol, *, backend: str, eps_abs=1e-6,
                 eps_rel=1e-6, max_iter=4000):
        super().__init__(H, lower, upper, slack_weight, slack_linear, tol)
        import qpsolvers

        self._qpsolvers = qpsolvers
        self.backend = backend
        self._P = np.diag([2.0 * self.H[0], 2.0 * self.H[1], self.P_delta])
        self._lb = np.array([self.lo[0], self.lo[1], 0.0])
        self._ub = np.array([self.hi[0], self.hi[1], self.delta_max])
        self._opts = ({"eps_abs": eps_abs, "eps_rel": eps_rel, "max_iter": max_iter, "polishing": True,
                       "adaptive_rho_interval": _RHO_INTERVAL,
                       "raise_error": False} if backend == "osqp" else {})

    def _solve_fresh(self, u_nom, a, b, settings):
        if self.backend != "osqp":  # other backends: the same call again
            return self._solve(u_nom, a, b)
        opts = {k: v for k, v in self._opts.items() if k != "adaptive_rho_interval"}
        return self._solve(u_nom, a, b, {**opts, **settings})

    def _solve(self, u_nom, a, b, opts=None):
        opts = self._opts if opts is None else opts
        q = np.array([-2.0 * self.H[0] * u_nom[0], -2.0 * self.H[1] * u_nom[1], self.q_delta])
        problem = self._qpsolvers.Problem(self._P, q, np.array([[-a[0], -a[1], -1.0]]), np.array([-b]),
                                          lb=self._lb, ub=self._ub)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # a failure is reported through `found` and counted
            sol = self._qpsolvers.solve_problem(problem, solver=self.backend, **opts)
        info = sol.extras.get("info") if isinstance(sol.extras, dict) else None
        iters = int(getattr(info, "iter", 0))
        if not sol.found or sol.x is None:
            return f"{self.backend}_failed", None, iters
        return "solved", tuple(np.asarray(sol.x, dtype=float).tolist()), iters


def _status_key(status: str) -> str:
    return "status_" + re.sub(r"[^a-z0-9]+", "_", status.lower()).strip("_")


@register("cbf_qp")
class CBFQP(Controller):
    """u = argmin ||u - u_nom||^2_H s.t. the lane CBF condition and the actuator box (see module doc)."""

    @dataclass(frozen=True)
    class Config:
        """nominal: registry name of the wrapped controller; nominal_params: its config keys (stored
        resolved, every default filled in; its trigger is ignored: the filter's trigger decides).
        barrier: lookahead (sound) | paper (acts through v only). lookahead: l [m], 0 < l < r_hw.
        eta: linear (lam h) | cubic (lam h^3); lam: its gain [1/s] or [1/(m^2 s)].
        H: diagonal input weights (v, w). slack_weight: rho, quadratic price of the CBF slack (0: hard
        row); slack_linear: rho_1, its linear price.
        start: shrink (the first update shrinks l until h_l(x(0)) >= 0 where possible) | fixed.
        fallback: input on a failed solve: nominal_clipped | brake (0 clipped to the box) |
        previous (last solved input; brake before the first). solver: osqp | qpsolvers:<backend>.
        eps_abs, eps_rel, max_iter: OSQP settings. tol: post-solve check tolerance (relative to
        1 + |bound|)."""

        nominal: str = "lqr"
        nominal_params: dict = field(default_factory=dict)
        barrier: Literal["lookahead", "paper"] = "lookahead"
        lookahead: float = 0.05
        start: Literal["shrink", "fixed"] = "shrink"
        eta: Literal["linear", "cubic"] = "linear"
        lam: float = 5.0
        H: tuple[float, float] = (1.0, 1.0)
        slack_weight: float = 100.0
        slack_linear: float = 100.0
        fallback: Literal["nominal_clipped", "brake", "previous"] = "nominal_clipped"
        solver: str = "osqp"
        eps_abs: float = 1e-6
        eps_rel: float = 1e-6
        max_iter: int = 4000
        tol: float = 1e-5

        def __post_init__(self):
            for name in ("lookahead", "lam", "eps_abs", "eps_rel", "tol"):
                check_number(name, getattr(self, name), "positive")
            if min(self.H) <= 0:
                raise ConfigError("H", list(self.H), "both weights must be positive")
            check_number("slack_weight", self.slack_weight, "non-negative")  # 0 = hard CBF row
            check_number("slack_linear", self.slack_linear, "non-negative")
            if self.max_iter < 1:
                raise ConfigError("max_iter", self.max_iter, "must be at least 1")
            if self.solver != "osqp":
                backend = self.solver.partition("qpsolvers:")[2]
                if not self.solver.startswith("qpsolvers:") or not backend:
                    raise ConfigError("solver", self.solver, "must be 'osqp' or 'qpsolvers:<backend>'")
                import qpsolvers

                if backend not in qpsolvers.available_solvers:
                    raise ConfigError("solver", self.solver, "qpsolvers backend not installed; installed: "
                                      + ", ".join(qpsolvers.available_solvers))
            object.__setattr__(self, "nominal_params", _resolve_nominal(self.nominal, self.nominal_params))

    def check(self, problem: Problem) -> None:
        """The look-ahead point must fit in the lane (l < r_hw); the nominal must accept the problem."""
        cfg = self.config
        r_hw = problem.lane.half_width
        if cfg.barrier == "lookahead" and cfg.lookahead >= r_hw:
            raise ConfigError("lookahead", cfg.lookahead, f"must be below the lane half-width r_hw = {r_hw} m")
        try:
            make(cfg.nominal, **cfg.nominal_params).check(problem)
        except ConfigError as exc:
            raise ConfigError(f"nominal_params.{exc.field}", exc.value, exc.reason) from None

    def reset(self, problem: Problem, *, seed: int) -> None:
        super().reset(problem, seed=seed)
        cfg = self.config
        r_hw = problem.lane.half_width
        self._nominal = make(cfg.nominal, **cfg.nominal_params)
        self._nominal.reset(problem, seed=seed)
        lim = problem.limits
        args = (cfg.H, (lim.v_min, lim.w_min), (lim.v_max, lim.w_max), cfg.slack_weight, cfg.slack_linear, cfg.tol)
        opts = {"eps_abs": cfg.eps_abs, "eps_rel": cfg.eps_rel, "max_iter": cfg.max_iter}
        if cfg.solver == "osqp":
            self._qp = OSQPCore(*args, **opts)
        else:
            self._qp = QpsolversCore(*args, backend=cfg.solver.partition(":")[2], **opts)
        self._ref, self._r_hw, self._limits = problem.reference, r_hw, lim
        self._l = cfg.lookahead
        self._cubic, self._lam, self._tol = cfg.eta == "cubic", cfg.lam, cfg.tol
        self._status_keys: dict[str, str] = {}
        self._barrier = self._lookahead_barrier if cfg.barrier == "lookahead" else self._paper_barrier
        self._s = None  # closest-point hint [s] for the look-ahead point
        self._prev = None
        self._warned: set[str] = set()
        self._counts = {"solves": 0, "skipped": 0, "status_solved": 0, "modified": 0, "slack_used": 0,
                        "global_projections": 0, "fail_nonfinite": 0, "fail_status": 0, "fail_check": 0,
                        "fallback_nominal_clipped": 0, "fallback_brake": 0, "fallback_previous": 0}
        self._iters, self._iter_max, self._slack_max, self._h_min = 0, 0, 0.0, math.inf
        self._start_h = math.nan
        self._margin = 0.0  # CBF row tightening [m/s]: the safety_event trigger's margin
        if isinstance(self.trigger, SafetyEvent):
            self._margin = self.trigger.margin
            self.trigger.bind(self.condition)

    # --- barriers: (h, L_g h [v], L_g h [w], dh/dt at u = 0) ------------------------------------
    def barrier(self, t: float, x) -> tuple[float, float, float, float]:
        """(h [m], L_g h = (dh/dv [s], dh/dw [m s/rad]) , L_f h + dh/dt [m/s]) at time t [s], state x."""
        return self._barrier(t, x)

    def _lookahead_barrier(self, t, x):
        l = self._l
        c, s = math.cos(x[2]), math.sin(x[2])
        px, py = x[0] + l * c, x[1] + l * s
        cx, cy, tx, ty = self._project(px, py)
        d = to_frame(px - cx, py - cy, tx, ty)[1]
        sg = 1.0 if d >= 0.0 else -1.0
        # dh/dt = -sgn(d) n' p_l',  n = (-ty, tx),  p_l' = v (c, s) + l w (-s, c)
        return self._r_hw - l - abs(d), -sg * (tx * s - ty * c), -sg * l * (tx * c + ty * s), 0.0

    def _paper_barrier(self, t, x):
        ref = self._ref
        xd, yd, thd = ref.state(t)
        w_d = ref.feedforward(t)[1]
        cd, sd = math.cos(thd), math.sin(thd)
        ex, ey = x[0] - xd, x[1] - yd
        e_lon, e_lat = to_frame(ex, ey, cd, sd)
        sg = 1.0 if e_lat >= 0.0 else -1.0
        # h' = -sgn(e_lat) (v sin(th - th_d) - w_d e_lon): no w term
        return self._r_hw - abs(e_lat), -sg * math.sin(x[2] - thd), 0.0, sg * w_d * e_lon

    def _project(self, px: float, py: float) -> tuple[float, float, float, float]:
        """Closest path point to (px, py) as (c_x, c_y, t_x, t_y), warm-started from the last step;
        a foot farther than r_hw from the path is recomputed globally (it may be the wrong branch)."""
        self._s, cx, cy, tx, ty, local = self._ref.foot(px, py, self._s, self._r_hw)
        if not local:
            self._counts["global_projections"] += 1
        return cx, cy, tx, ty

    def condition(self, t: float, x, u) -> float:
        """psi = L_g h(x) u + eta(h(x)) + dh/dt [m/s]: the CBF condition of input u at state x, time t [s]
        (>= 0: u certifies h' >= -eta(h)); -inf for a non-finite state."""
        if not math.isfinite(x[0] + x[1] + x[2]):
            return -math.inf
        h, a_v, a_w, dh0 = self._barrier(t, x)
        return a_v * u[0] + a_w * u[1] + self._lam * (h * h * h if self._cubic else h) + dh0

    # --- the filter -----------------------------------------------------------------------------
    def classify_start(self, t: float, x) -> float:
        """At the first update (time t [s], state x(0)): h_l(x(0)) [m] with the l in use, after shrinking l if ``start = "shrink"``
        and h_l(x(0)) < 0 with the configured l (the largest l k / _START_GRID with h_l(x(0)) >= 0; none
        exists when the robot itself is outside the lane). The paper barrier is classified as is."""
        h = self._barrier(t, x)[0]
        if h < 0.0 and self.config.barrier == "lookahead" and self.config.start == "shrink":
            l_cfg = self.config.lookahead
            for k in range(_START_GRID - 1, 0, -1):
                self._l, self._s = l_cfg * k / _START_GRID, None  # global projection for each candidate
                h = self._barrier(t, x)[0]
                if h >= 0.0:
                    break
            else:
                self._l, self._s = l_cfg, None
                h = self._barrier(t, x)[0]
        return h

    def update(self, t, x):
        u = self._nominal.sample(t, x)
        if self._counts["solves"] == 0 and math.isfinite(x[0] + x[1] + x[2]):
            self._start_h = self.classify_start(t, x)
        return self.filter_input(t, x, (float(u[0]), float(u[1])))

    def filter_input(self, t: float, x, u_nom) -> tuple[float, float]:
        """The filtered input (v [m/s], w [rad/s]) for the nominal input u_nom at time t [s], state x."""
        counts = self._counts
        counts["solves"] += 1
        try:
            if not math.isfinite(x[0] + x[1] + x[2]):
                raise _bad("x (measured state)", tuple(x))
            h, a_v, a_w, dh0 = self._barrier(t, x)
            if not math.isfinite(h):
                raise _bad("h (barrier)", h)
            eta = self._lam * (h * h * h if self._cubic else h)
            status, z, iters = self._qp.solve(u_nom, (a_v, a_w), -eta - dh0 + self._margin)
        except QPDataError as exc:
            return self._fallback(u_nom, "fail_nonfinite", str(exc))
        if h < self._h_min:
            self._h_min = h
        if status == "skipped":  # the clipped nominal is the optimum: not modified, no slack
            counts["skipped"] += 1
            self._prev = z[:2]
            return z[0], z[1]
        key = self._status_keys.get(status) or self._status_keys.setdefault(status, _status_key(status))
        counts[key] = counts.get(key, 0) + 1
        self._iters += iters
        if iters > self._iter_max:
            self._iter_max = iters
        if z is None:
            cause = "fail_check" if status == "check_failed" else "fail_status"
            return self._fallback(u_nom, cause, f"QP {status} at t = {t:.6g} s")
        v, w, delta = z
        if delta > self._tol:
            counts["slack_used"] += 1
            if delta > self._slack_max:
                self._slack_max = delta
        vc, wc = self._limits.clip(u_nom[0], u_nom[1])
        if abs(v - vc) + abs(w - wc) > 1e-9:
            counts["modified"] += 1
        self._prev = (v, w)
        return v, w

    def _fallback(self, u_nom, cause: str, message: str) -> tuple[float, float]:
        self._counts[cause] += 1
        kind = self.config.fallback
        if kind == "previous" and self._prev is not None:
            u = self._prev
        elif kind == "nominal_clipped" and math.isfinite(u_nom[0]) and math.isfinite(u_nom[1]):
            u = self._limits.clip(*u_nom)
        else:
            kind = "brake"
            u = self._limits.clip(0.0, 0.0)
        self._counts["fallback_" + kind] += 1
        if cause not in self._warned:
            self._warned.add(cause)
            warnings.warn(f"cbf_qp: {message}; applied fallback {kind!r} (counted in diagnostics, "
                          "further warnings of this kind suppressed for this run)", RuntimeWarning, stacklevel=2)
        return float(u[0]), float(u[1])

    def advance(self, t, x, u_applied, dt):
        self._nominal.advance(t, x, u_applied, dt)

    def diagnostics(self) -> dict[str, float]:
        n = self._counts["solves"] - self._counts["fail_nonfinite"] - self._counts["skipped"]  # backend calls
        out = {k: float(v) for k, v in self._counts.items()}
        out.update(iter_mean=self._iters / n if n else math.nan, iter_max=float(self._iter_max),
                   slack_max=self._slack_max, h_min=self._h_min, start_h=self._start_h,
                   start_certified=float(self._start_h >= 0.0),
                   lookahead_used=self._l if self.config.barrier == "lookahead" else math.nan)
        out.update({f"nominal_{k}": float(v) for k, v in self._nominal.diagnostics().items()})
        return out

    def code_classes(self) -> tuple[type, ...]:
        cfg = self.config
        return (type(self), *make(cfg.nominal, **cfg.nominal_params).code_classes())


def _resolve_nominal(name: str, params: dict) -> dict:
    """The nominal's config keys with every default filled in; ConfigError naming the field if bad."""
    if "trigger" in params:
        raise ConfigError("nominal_params.trigger", params["trigger"],
                          "the nominal is sampled whenever the filter updates; set the filter's trigger instead")
    try:
        spec = make(name, **params).resolved()
    except UnknownNameError as exc:
        raise ConfigError("nominal", name, str(exc)) from None
    except ConfigError as exc:
        raise ConfigError(f"nominal_params.{exc.field}", exc.value, exc.reason) from None
    except LanebenchError as exc:  # a plugin that fails to load
        raise ConfigError("nominal", name, str(exc).splitlines()[0]) from None
    return {k: v for k, v in spec.items() if k not in ("kind", "trigger")}
