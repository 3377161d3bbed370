"""Event-triggered ADP with the lane-keeping barrier (the paper's controller, eqs. 4-36).

Augmented state z = [e; zeta_d] with e = zeta - zeta_d (heading wrapped to (-pi, pi]) and
G(z) = [g(zeta); 0] (eqs. 4-6, 10). The value is V = W'Phi(e) + B_bound(z) (eqs. 28-30) with
B_bound = k_p s / (h_cbf + c) and s = (1 + cos(pi h_cbf / r_hw)) / 2 (Sec. IV-C); the running
cost is e'Qe + R_u(u_mm) + B(z) - alpha^2 |e_hat_u|^2 with B = k_p s / h_cbf (eqs. 16-17, 20).

At an event t_k (eq. 36 checked at every step with ">="):
  * Bellman residual of the closed interval (eqs. after 33):
      delta_k = int_{t_{k-1}}^{t_k} r dt + W(t_k^-)' dPhi + dB_bound, the integral accumulated
      step by step in ``advance`` (rectangle rule, the state at each step's start);
  * critic jump (eq. 34): W(t_k^+) = W(t_k^-) - alpha_2 dPhi delta_k / (1 + dPhi'dPhi)^2;
  * new held input (eq. 32): u_es = -ubar tanh(G'(z_es) gradV(z_es) / (2 ubar r)) + u_ss(t_k).
Between events the critic flows (eq. 35) at the constant rate -alpha_1 dPhi delta_k / (1 + dPhi'dPhi)^2
(delta_k is the residual of the last closed interval), so W(t) = W(t_k^+) + (t - t_k) Wdot is exact
and is materialised only at events: the per-step cost is scalar arithmetic on precomputed
gradient-coefficient lists, never a numpy call.

Choices the paper leaves open are config fields (see ``EtADP.Config``). Fixed choices, documented here:
the gradient in eqs. 33 and 36 is that of the held policy (weights of t_k^+ under ``hold_weights``);
R_u in the residual is evaluated at the policy's held mismatch u_mm(t_k) (|u_mm| <= ubar, so R_u stays
finite), not at u_held - u_ss(t); delta_k uses W(t_k^-) and drives both the jump and the following flow.

Bases: see ``lanebench.controllers.adp_basis`` (frame_poly, world_poly, even_poly: 23 terms;
quadratic: 6).

Barrier (Sec. IV-C as printed with the defaults lookahead = 0, schedule = "cosine"): h_cbf = r_hw - |e_lat|
depends on the position only, so G'(z) grad B_bound has no w component; and the printed s(h) makes
dB_bound/dh weakest at the lane edge (-k_p / c^2 = -3.5 at h = 0 against -26.4 at mid-lane) and
reverse sign 8.2 mm outside the lane (``plants.cost.bounded_barrier``). Two config fields repair this:
  * lookahead = l > 0: h = r_hw - l - |e_lat(p_l)| at the look-ahead point p_l = p + l (cos th, sin th)
    (the cbf_qp barrier; with lane_mode = geometric, h >= 0 implies the robot is in the lane); then
    dh/dth = l n'(-sin th, cos th) (-sgn e_lat) and the barrier acts through w as well as v;
  * schedule = "held" (the printed s inside the lane, s = 1 outside) or "quadratic" (s = (1 - h/r)^2,
    steepest at the edge), r = r_hw - l the largest h, with 1/(h + c) replaced for h < 0 by its tangent
    line (1 - h/c)/c (``plants.cost.repaired_barrier``): B_bound is C^1 and decreasing in h at any distance outside
    the lane (it keeps pushing inwards).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal, Optional

import numpy as np

from lanebench.controllers.adp_basis import BASES
from lanebench.controllers.base import Controller, Problem
from lanebench.controllers.lqr import IDENTITY3, check_weights
from lanebench.controllers.registry import register
from lanebench.plants import cost
from lanebench.plants.cost import SCHEDULES, actuator_cost, bounded_barrier, repaired_barrier
from lanebench.plants.errors import ConfigError, check_number
from lanebench.plants.frames import to_frame, wrap


@register("et_adp")
class EtADP(Controller):
    """Single-critic event-triggered ADP tracker with the lane-keeping reciprocal barrier."""

    @dataclass(frozen=True)
    class Config:
        """Table I defaults; every open choice of the paper is a field.

        alpha_1, alpha_2: critic flow / jump gains (eqs. 34-35); alpha: attenuation level (eqs. 20, 33);
        gamma: trigger floor (eq. 36) [input units]; Q: error weight (3x3, PSD); R: diagonal of the
        input weight (eq. 17); ubar: mismatch bound (eq. 14) [m/s, rad/s], None = the problem's
        (5, 5 in the paper's scenario); k_p, c: barrier gain and offset (Sec. IV-C, V).
        cbf: barrier in cost and value (scenario 2) or not (scenario 1).
        basis: critic basis of ``adp_basis``: "frame_poly", "world_poly", "even_poly" or "quadratic".
        initial_weights: one weight per basis term (23; 6 for quadratic), None = U[0, 1] from the run's seed (Sec. V).
        probing: where the probing signal enters: "regressor" (added to dPhi at each event, Sec. V),
          "input" (added to u_mm held at each event, clipped to ubar) or "none";
        probing_dist: "gaussian" = N(0, probing_std^2) clipped to +-probing_bound (zero mean), or
          "uniform" = U[0, probing_bound] (the literal "in [0, 1]"); probing_until: window [s].
        hold_feedforward / hold_weights: whether the held input keeps u_ss(t_k) / the weights of t_k^+
          (zero-order hold of eq. 32); False refreshes that part at every step (the actuator command then
          changes every step, so the trace counts every step as an update; ``events`` counts feedback).
        threshold_G: G at the current state ("current", eqs. 33 and 36 as printed) or at z_es ("event")
          in the trigger threshold; the Bellman residual always uses eq. 33 with G(z).
        lane_mode: lateral offset for h_cbf: "paper" (normal at the current reference point) or
          "geometric" (closest path point).
        lookahead: l [m] of the look-ahead barrier h = r_hw - l - |e_lat(p + l (cos th, sin th))|, 0 <= l < r_hw;
          0 = the paper's h_cbf (acts through v only).
        schedule: s(h) of B and B_bound: "cosine" (Sec. IV-C as printed), "held" or "quadratic" (repaired, see
          the module docstring).
        barrier_guard: "clamp" evaluates B = k_p s / h at max(h, h_min) [m] (the paper's x0 has h = 0,
          where B is infinite); "none" uses B as is (inf for h <= 0: the run ends diverged).
        event_rule: "eq36" (the paper's trigger) or "trigger" (the configured trigger, e.g. every_step
          for the continuous-feedback baseline).
        """

        alpha_1: float = 0.004
        alpha_2: float = 0.08
        alpha: float = 5.0
        gamma: float = 0.001
        Q: tuple[tuple[float, ...], ...] = IDENTITY3
        R: tuple[float, float] = (1.0, 1.0)
        ubar: Optional[tuple[float, float]] = None
        k_p: float = cost.K_P
        c: float = cost.C
        cbf: bool = True
        basis: Literal["frame_poly", "world_poly", "even_poly", "quadratic"] = "frame_poly"
        initial_weights: Optional[tuple[float, ...]] = None
        probing: Literal["regressor", "input", "none"] = "regressor"
        probing_dist: Literal["gaussian", "uniform"] = "gaussian"
        probing_std: float = 0.5
        probing_bound: float = 1.0
        probing_until: float = 10.0
        hold_feedforward: bool = True
        hold_weights: bool = True
        threshold_G: Literal["current", "event"] = "current"
        lane_mode: Literal["paper", "geometric"] = "paper"
        lookahead: float = 0.0
        schedule: Literal["cosine", "held", "quadratic"] = "cosine"
        barrier_guard: Literal["clamp", "none"] = "clamp"
        h_min: float = 0.01
        event_rule: Literal["eq36", "trigger"] = "eq36"

        def __post_init__(self):
            for name in ("alpha_1", "alpha_2", "probing_std", "probing_until", "lookahead"):
                check_number(name, getattr(self, name), "non-negative")
            for name in ("alpha", "gamma", "k_p", "c", "h_min", "probing_bound"):
                check_number(name, getattr(self, name), "positive")
            try:
                Q = np.array(self.Q, dtype=float)
            except ValueError:
                raise ConfigError("Q", self.Q, "must be a 3x3 matrix (list of rows)") from None
            check_weights(Q, np.diag(self.R))
            if self.ubar is not None and min(self.ubar) <= 0:
                raise ConfigError("ubar", list(self.ubar), "must be positive")
            if self.basis not in BASES:
                raise ConfigError("basis", self.basis, f"must be one of {', '.join(BASES)}")
            size = BASES[self.basis].size
            if self.initial_weights is not None and len(self.initial_weights) != size:
                raise ConfigError("initial_weights", list(self.initial_weights),
                                  f"must have {size} entries (l_N of basis {self.basis})")
            if self.event_rule == "trigger" and not (self.hold_feedforward and self.hold_weights):
                raise ConfigError("event_rule", self.event_rule,
                                  "a configured trigger needs hold_feedforward = hold_weights = true")

    def default_trigger(self) -> dict | None:
        """None under event_rule = eq36 (eq. 36 decides, a trigger is refused); every step otherwise."""
        return None if self.config.event_rule == "eq36" else super().default_trigger()

    # --- run set-up ---------------------------------------------------------------------------
    def check(self, problem: Problem) -> None:
        """The look-ahead point must fit in the lane (l < r_hw), as for cbf_qp: refused at suite load."""
        r_hw = problem.lane.half_width
        if self.config.lookahead >= r_hw:
            raise ConfigError("lookahead", self.config.lookahead, f"must be below the lane half-width r_hw = {r_hw} m")

    def reset(self, problem: Problem, *, seed: int) -> None:
        super().reset(problem, seed=seed)
        cfg = self.config
        self.ubar = tuple(cfg.ubar) if cfg.ubar is not None else tuple(problem.mismatch_bound)
        self.r_hw = problem.lane.half_width
        self._l, self._r_top = cfg.lookahead, self.r_hw - cfg.lookahead   # h in (-inf, r_top]
        self._schedule_fn = SCHEDULES[cfg.schedule]
        self._barrier_fn = (bounded_barrier if cfg.schedule == "cosine" else
                            lambda h, r, k_p, c: repaired_barrier(h, r, k_p, c, self._schedule_fn))
        self._B_clamp = cfg.k_p * self._schedule_fn(cfg.h_min, self._r_top)[0] / cfg.h_min  # B at h = h_min
        ref = problem.reference
        self._reference = ref
        self._dt = problem.dt
        t = np.arange(problem.steps + 1) * problem.dt
        S, U = ref.states(t), ref.feedforwards(t)
        self._table = list(zip(S[:, 0].tolist(), S[:, 1].tolist(), S[:, 2].tolist(), np.cos(S[:, 2]).tolist(),
                               np.sin(S[:, 2]).tolist(), U[:, 0].tolist(), U[:, 1].tolist()))
        Q = cfg.Q
        self._q = (Q[0][0], Q[1][1], Q[2][2], 2 * Q[0][1], 2 * Q[0][2], 2 * Q[1][2])
        self._basis = basis = BASES[cfg.basis]
        self._D, self._frame, self._grad_monomials = basis.D, basis.frame, basis.grad_monomials
        self._cbf, self._paper_lane = cfg.cbf, cfg.lane_mode == "paper"
        self._live = not (cfg.hold_feedforward and cfg.hold_weights)
        self._thr_now = cfg.threshold_G == "current" or not cfg.hold_weights
        self._gamma2 = cfg.gamma * cfg.gamma
        self._inv4a4, self._inv4a2 = 1.0 / (4.0 * cfg.alpha ** 4), 1.0 / (4.0 * cfg.alpha ** 2)
        self._kv, self._kw = 1.0 / (2.0 * self.ubar[0] * cfg.R[0]), 1.0 / (2.0 * self.ubar[1] * cfg.R[1])
        self._drift_time = problem.horizon - 5.0
        W0 = (np.array(cfg.initial_weights, dtype=float) if cfg.initial_weights is not None
              else self.rng.uniform(0.0, 1.0, basis.size))
        self._W0 = W0.copy()
        self.W = W0                        # W(t_k^+), numpy (l_N,)
        self.Wdot = np.zeros_like(W0)      # flow rate of eq. 35 over the current interval
        # rows 0-2: coefficients of d(W(t_k^+)'Phi)/d(a, b, c) over the basis's gradient monomials; rows 3-5: their flow rate
        self._M = np.zeros((6, len(basis.grad_exponents)))
        self._M[:3] = (self._D @ W0).reshape(3, -1)
        self._tau = 0.0                    # time since the last event [s]
        self._integral = 0.0               # running-cost integral over the open interval
        self._k = 0                        # events so far
        self._s_closest = None             # warm start of the geometric closest-point search
        self._obs_t = None
        self._gp2_t = None
        self._event_now = True
        self._W_drift = None
        self.guard_barrier = 0
        self.guard_nonfinite = 0
        self.last_delta = math.nan

    def _ref(self, t: float):
        """(x_d, y_d, theta_d, cos theta_d, sin theta_d, v_d, w_d) at t, from the per-step table when t is on the grid."""
        k = int(t / self._dt + 0.5)
        if k < len(self._table) and abs(k * self._dt - t) <= 1e-9 * max(1.0, t):
            return self._table[k]
        xd, yd, thd = self._reference.state(t)
        vd, wd = self._reference.feedforward(t)
        return xd, yd, thd, math.cos(thd), math.sin(thd), vd, wd

    # --- per-step evaluation -------------------------------------------------------------------
    def _geometric_lateral(self, x) -> tuple[float, tuple[float, float]]:
        """(e_lat [m], unit normal) at the closest path point: the lane_mode = geometric offset."""
        self._s_closest, px, py, tx, ty, _ = self._reference.foot(x[0], x[1], self._s_closest)
        nx, ny = -ty, tx                  # normal at the closest point (envelope theorem)
        return to_frame(x[0] - px, x[1] - py, tx, ty)[1], (nx, ny)

    def _observe(self, t: float, x):
        """Everything at (t, x) that the trigger, the event and the integrand share; cached per step."""
        if self._obs_t == t and self._obs_x == x:
            return self._obs
        xd, yd, thd, cd, sd, vd, wd = self._ref(t)
        dx, dy = x[0] - xd, x[1] - yd
        eth = wrap(x[2] - thd)
        cth, sth = math.cos(x[2]), math.sin(x[2])
        if self._frame:
            a, b = to_frame(dx, dy, cd, sd)
            gva, gvb = to_frame(cth, sth, cd, sd)                 # G'(z) maps (d/da, d/db) to v
        else:
            a, b = dx, dy
            gva, gvb = cth, sth
        m = self._grad_monomials(a, b, eth)
        if self._cbf:
            l = self._l
            qx, qy = x[0] + l * cth, x[1] + l * sth                # look-ahead point (p itself for l = 0)
            if self._paper_lane:
                e_lat, (nx, ny) = to_frame(qx - xd, qy - yd, cd, sd)[1], (-sd, cd)  # n(theta_d)'(p_l - p_d)
            else:
                e_lat, (nx, ny) = self._geometric_lateral((qx, qy))
            h = self._r_top - abs(e_lat)
            hx, hy = (-nx, -ny) if e_lat > 0 else (nx, ny) if e_lat < 0 else (0.0, 0.0)  # grad_p h
            hv = cth * hx + sth * hy                              # G'(z) grad h, v channel
            hw = l * (cth * hy - sth * hx)                        # dh/dtheta = grad_p h . l (-sin th, cos th)
            s, Bb, dBb = self._barrier_fn(h, self._r_top, self.config.k_p, self.config.c)
        else:
            h = hx = hy = hv = hw = Bb = dBb = s = 0.0
        self._obs_t, self._obs_x = t, x
        self._obs = (a, b, eth, dx, dy, cth, sth, cd, sd, gva, gvb, m, h, hv, Bb, dBb, vd, wd, hx, hy, s, hw)
        return self._obs

    def _policy(self, obs, tau: float) -> tuple[float, float]:
        """u(t) of eq. 25 with the estimate of eq. 31: at z = obs, weights W(t_k^+) + tau Wdot, feedforward now."""
        ga, gb, gc, da, db, dc = self._M.dot(obs[11]).tolist()   # one 6x19 product: cheaper than six sums
        if tau:
            ga += tau * da
            gb += tau * db
            gc += tau * dc
        gv = obs[9] * ga + obs[10] * gb + obs[15] * obs[13]
        gc += obs[15] * obs[21]
        uv, uw = self.ubar
        return -uv * math.tanh(gv * self._kv) + obs[16], -uw * math.tanh(gc * self._kw) + obs[17]

    def _held(self, obs) -> tuple[float, float]:
        """u_es(t): the input being applied now (eq. 32, with the hold choices of the config)."""
        if self.config.hold_weights:
            vm, wm = self._umm
        else:
            (uv, uw), (q0v, q0w, q1v, q1w), (pv, pw) = self.ubar, self._q_es, self._probe_u
            vm = min(max(-uv * math.tanh((q0v + self._tau * q1v) * self._kv) + pv, -uv), uv)
            wm = min(max(-uw * math.tanh((q0w + self._tau * q1w) * self._kw) + pw, -uw), uw)
        if self.config.hold_feedforward:
            return vm + self._uss[0], wm + self._uss[1]
        return vm + obs[16], wm + obs[17]

    def _grad_held(self):
        """World-frame (dV/de_x, dV/de_y, dV/de_theta) at z_es used by eqs. 33 and 36."""
        if self.config.hold_weights:
            return self._P
        P, P1, tau = self._P, self._P1, self._tau
        return P[0] + tau * P1[0], P[1] + tau * P1[1], P[2] + tau * P1[2]

    def _threshold_terms(self, obs) -> float:
        """|G(z)' gradV(z_es)|^2: eq. 33 (and eq. 36 with threshold_G = current)."""
        P = self._grad_held()
        v = obs[5] * P[0] + obs[6] * P[1]
        return v * v + P[2] * P[2]

    def due(self, t, x, u_held) -> bool:
        """Eq. 36: ||u_es - u(t)||^2 >= max(gamma^2, ||G' gradV(z_es)||^2 / (4 alpha^4)); non-finite fires."""
        cfg = self.config
        if cfg.event_rule == "trigger":
            self._event_now = self.trigger.due(t, x, u_held)
            return self._event_now
        obs = self._observe(t, x)
        uv, uw = self._policy(obs, self._tau)
        live = self._live
        hv, hw = self._held(obs) if live else u_held
        ev, ew = hv - uv, hw - uw
        eu2 = ev * ev + ew * ew
        if self._thr_now:
            gp2 = self._threshold_terms(obs)
            self._gp2_t, self._gp2 = t, gp2
        else:
            gp2 = self._gp2_event
        bound = gp2 * self._inv4a4
        gamma2 = self._gamma2
        fire = eu2 >= (bound if bound > gamma2 else gamma2)
        if not math.isfinite(eu2 + bound):
            fire = True  # let update() report the non-finite value: the run ends diverged here
        self._event_now = fire
        return fire or live

    # --- events ------------------------------------------------------------------------------
    def update(self, t, x):
        obs = self._observe(t, x)
        if not self._event_now and self._k:
            return self._held(obs)      # live hold: refresh the command, no feedback event
        return self._event(t, obs)

    def _draw(self, n: int) -> np.ndarray:
        cfg = self.config
        if cfg.probing_dist == "gaussian":
            x = self.rng.normal(0.0, cfg.probing_std, n)
            np.minimum(x, cfg.probing_bound, out=x)           # clip in place: np.clip costs ~4x more here
            return np.maximum(x, -cfg.probing_bound, out=x)
        return self.rng.uniform(0.0, cfg.probing_bound, n)

    def _event(self, t, obs):
        with np.errstate(all="ignore"):  # a non-finite result is checked below and ends the run diverged
            return self._event_update(t, obs)

    def _event_update(self, t, obs):
        cfg = self.config
        a, b, c = obs[0], obs[1], obs[2]
        phi = np.array(self._basis.values(a, b, c))
        Bb = obs[14]
        probing = t < cfg.probing_until
        if self._k:
            tau = self._tau
            W = self.W
            if tau:
                W += tau * self.Wdot                              # W(t_k^-): the flow of eq. 35, integrated exactly
            dphi = phi - self._phi
            if probing and cfg.probing == "regressor":
                dphi += self._draw(len(dphi))
            delta = self._integral + float(W @ dphi) + (Bb - self._Bb)
            norm = 1.0 + float(dphi @ dphi)
            gain = delta / (norm * norm)
            W -= (cfg.alpha_2 * gain) * dphi                      # eq. 34
            self.Wdot = (-cfg.alpha_1 * gain) * dphi
            dd = (self._D @ dphi).reshape(3, -1)
            M = self._M
            if tau:
                M[:3] += tau * M[3:]
            M[:3] -= (cfg.alpha_2 * gain) * dd                    # D W(t_k^+) = D W(t_k^-) - alpha_2 gain D dPhi
            np.multiply(dd, -cfg.alpha_1 * gain, out=M[3:])
            self.last_delta = delta
            if not math.isfinite(gain):
                self.guard_nonfinite += 1
                return math.nan, math.nan
        self._phi, self._Bb = phi, Bb
        self._k += 1
        self._tau = 0.0
        self._integral = 0.0
        # held policy at z_es with W(t_k^+) (eq. 32) and its gradient for eqs. 33, 36
        ga, gb, gc, da, db, dc = self._M.dot(obs[11]).tolist()
        dh = obs[15]
        if self._frame:
            cd, sd = obs[7], obs[8]
            px, py = cd * ga - sd * gb, sd * ga + cd * gb
        else:
            px, py = ga, gb
        if cfg.cbf:
            px, py, gc = px + dh * obs[18], py + dh * obs[19], gc + dh * obs[21]
        self._P = (px, py, gc)
        cth, sth = obs[5], obs[6]
        q0v, q0w = cth * px + sth * py, gc
        uv, uw = self.ubar
        vm = -uv * math.tanh(q0v * self._kv)
        wm = -uw * math.tanh(q0w * self._kw)
        self._probe_u = (0.0, 0.0)
        if probing and cfg.probing == "input":
            pv, pw = self._draw(2).tolist()
            self._probe_u = (pv, pw)
            vm = min(max(vm + pv, -uv), uv)
            wm = min(max(wm + pw, -uw), uw)
        self._umm = (vm, wm)
        self._uss = (obs[16], obs[17])
        self._gp2_event = q0v * q0v + q0w * q0w
        self._gp2_t, self._gp2 = t, self._gp2_event                 # G(z) = G(z_es) at the event itself
        self._Ru = actuator_cost(vm, uv, cfg.R[0]) + actuator_cost(wm, uw, cfg.R[1])
        if not cfg.hold_weights:
            if self._frame:
                da, db = cd * da - sd * db, sd * da + cd * db
            self._P1 = (da, db, dc)
            self._q_es = (q0v, q0w, cth * da + sth * db, dc)
        u = self._held(obs)
        # W(t_k^+) is finite when W(t_k^-), dPhi and the gain are; u and the gradient are checked here
        if not math.isfinite(u[0] + u[1] + px + py + gc):
            self.guard_nonfinite += 1
            return math.nan, math.nan  # the engine ends the run "diverged" at this step
        return u

    # --- between samples -----------------------------------------------------------------------
    def advance(self, t, x, u_applied, dt):
        """Accumulate the running cost of eq. 20 over [t, t + dt] and let the critic flow (eq. 35)."""
        obs = self._observe(t, x)
        q = self._q
        dx, dy, eth = obs[3], obs[4], obs[2]
        r = (q[0] * dx * dx + q[1] * dy * dy + q[2] * eth * eth + q[3] * dx * dy + q[4] * dx * eth
             + q[5] * dy * eth)
        if self._live:
            cfg = self.config
            hv, hw = self._held(obs)
            ff = self._uss if cfg.hold_feedforward else (obs[16], obs[17])
            r += actuator_cost(hv - ff[0], self.ubar[0], cfg.R[0]) + actuator_cost(hw - ff[1], self.ubar[1], cfg.R[1])
        else:
            r += self._Ru                                   # R_u(u_mm) of the held mismatch (eq. 17)
        if self._cbf:
            h = obs[12]
            cfg = self.config
            if h < cfg.h_min and cfg.barrier_guard == "clamp":
                self.guard_barrier += 1
                r += self._B_clamp
            else:
                r += cfg.k_p * obs[20] / h if h > 0 else math.inf   # B = k_p s / h_cbf
        gp2 = self._gp2 if self._gp2_t == t else self._threshold_terms(obs)
        r -= gp2 * self._inv4a2                             # alpha^2 |e_hat_u|^2 with e_hat_u of eq. 33
        self._integral += r * dt
        self._tau += dt
        if self._W_drift is None and t + dt > self._drift_time + 1e-12:
            self._W_drift = self.weights()

    def value(self, t: float, x) -> float:
        """V_hat(z) = W(t)'Phi(z) + B_bound(z) (eqs. 28-30) at time t [s] and state x, current weights."""
        obs = self._observe(t, tuple(x))
        return float(self.weights() @ np.array(self._basis.values(obs[0], obs[1], obs[2]))) + obs[14]

    def policy(self, t: float, x) -> tuple[float, float]:
        """The continuous policy u(t) of eq. 25 with the estimate of eq. 31 (what eq. 36 compares against)."""
        return self._policy(self._observe(t, tuple(x)), self._tau)

    def weights(self) -> np.ndarray:
        """W(t) now: W(t_k^+) + (t - t_k) Wdot."""
        return self.W + self._tau * self.Wdot

    def diagnostics(self) -> dict[str, float]:
        with np.errstate(all="ignore"):
            W = self.weights()
        drift = float(np.linalg.norm(W - self._W_drift)) if self._W_drift is not None else math.nan
        return {"events": self._k, "weight_norm": float(np.linalg.norm(W)), "weight_drift_5s": drift,
                "weight_change": float(np.linalg.norm(W - self._W0)),
                "guard_barrier_steps": self.guard_barrier, "guard_nonfinite": self.guard_nonfinite,
                "last_delta": self.last_delta, **{f"W[{i}]": float(w) for i, w in enumerate(W)}}
