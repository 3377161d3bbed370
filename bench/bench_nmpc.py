"""Speed of the NMPC tracker: per-solve time of each solver beside a plain casadi.Opti + IPOPT
implementation of the same problem, measured in the same run on the same sequence of states.

The states are those of one closed-loop run of the default ``nmpc`` on the paper's scenario (20 Hz,
20 s, 400 updates). Each method replays them in order, warm-starting from its own previous solution.
Accuracy: max |u_0 - u_0*| over the sequence, u_0* from a cold IPOPT solve at tol 1e-10 of the same NLP.
The solver comparison with ``--lane soft`` uses the paper-offset lane rows (``lane_offset = "paper"``): the
geometric rows' frames depend on each method's own previous plan, so the same state sequence would not give
the same NLP. Finally one 20 s closed-loop run per lane setting (geometric rows included) is timed end to
end, with the per-update p50 of the engine's timing.

    python bench/bench_nmpc.py [--lane off|soft] [--states 400] [--closed-loop-only] [--builds-only]

``--builds-only``: the per-run build (transcription, nlpsol, bound arguments: ``nmpc.solver_build``) that
``reset`` takes fresh (cache cleared) and cached, CPU time, per lane setting and solver; and the robustness
suite's ``nmpc_lane`` row, 20 s runs as a sweep runs them (``runner.run_one``), fresh build against cached.

The closed-loop table also gives the per-update p50 in process CPU time (time.process_time), which an
oversubscribed machine inflates far less than wall time.
"""

from __future__ import annotations

import lanebench  # noqa: F401  (first: one BLAS thread before numpy loads)
import argparse  # noqa: E402
import os  # noqa: E402
import platform  # noqa: E402
from datetime import datetime, timezone  # noqa: E402
from time import perf_counter, process_time  # noqa: E402

import casadi as ca  # noqa: E402
import numpy as np  # noqa: E402

from lanebench.compare.simulate import simulate  # noqa: E402
from lanebench.controllers import make  # noqa: E402
from lanebench.controllers.base import Problem  # noqa: E402
from lanebench.compare.runner import run_one  # noqa: E402
from lanebench.compare.suite import load_suite  # noqa: E402
from lanebench.controllers.nmpc import _solver_build, discrete_model, terminal_weight, tracking_error  # noqa: E402
from lanebench.plants import Ellipse, Limits, Scenario  # noqa: E402

PAPER = Scenario(Ellipse(), 0.2, (1.1, 0.2, 0.0), Limits.symmetric(6.04, 6.04))
METHODS = {
    "sqp (sqpmethod+qrqp, exact)": dict(solver="sqp", hessian="exact"),
    "sqp (sqpmethod+qrqp, Gauss-Newton): default": dict(solver="sqp"),
    "fatrop": dict(solver="fatrop"),
    "ipopt (nlpsol, tol 1e-8)": dict(solver="ipopt", tol=1e-8),
}


class OptiIpopt:
    """The same OCP written the plain way: casadi.Opti, IPOPT, set_value / set_initial / solve per step."""

    def __init__(self, nmpc):
        cfg, prob = nmpc.config, nmpc.problem
        N, delta = cfg.N, cfg.delta
        F = discrete_model(delta, cfg.substeps)
        Q, R = ca.DM(np.array(cfg.Q)), ca.DM(np.array(cfg.R))
        opti = ca.Opti()
        X, U = opti.variable(3, N + 1), opti.variable(2, N)
        p = opti.parameter(nmpc._ocp.np)
        ref = [p[3 + 3 * k:6 + 3 * k] for k in range(N + 1)]
        o = 3 + 3 * (N + 1)
        J = 0
        opti.subject_to(X[:, 0] == p[0:3])
        for k in range(N):
            e, du = tracking_error(X[:, k], ref[k]), U[:, k] - p[o + 2 * k:o + 2 * k + 2]
            J += delta * (ca.bilin(Q, e, e) + ca.bilin(R, du, du))
            opti.subject_to(X[:, k + 1] == F(X[:, k], U[:, k]))
            opti.subject_to(opti.bounded(prob.limits.lower, U[:, k], prob.limits.upper))
        e = tracking_error(X[:, N], ref[N])
        J += ca.bilin(terminal_weight(p[o + 2 * N:o + 2 * N + 6]), e, e)
        if cfg.lane == "soft":
            S = opti.variable(N + 1)
            bound = prob.lane.half_width - cfg.lane_margin
            for k in range(N + 1):
                e_lat = tracking_error(X[:, k], ref[k])[1]
                opti.subject_to(opti.bounded(-bound - S[k], e_lat, bound + S[k]))
                opti.subject_to(S[k] >= 0)
            J += cfg.slack_weight * ca.sum1(S)
        opti.minimize(J)
        opti.solver("ipopt", {"print_time": False}, {"print_level": 0, "sb": "yes"})
        self.opti, self.X, self.U, self.p, self.nmpc = opti, X, U, p, nmpc
        self.failures = 0

    def update(self, t, x):
        self.opti.set_value(self.p, self.nmpc.parameters(t, x))
        try:
            sol = self.opti.solve()
        except RuntimeError:
            self.failures += 1
            return np.full(2, np.nan)
        self.opti.set_initial(sol.value_variables())
        return np.array(sol.value(self.U[:, 0])).ravel()


def tight_first_controls(nmpc, seq):
    solver = ca.nlpsol("tight", "ipopt", nmpc._ocp.nlp,
                       {"print_time": False, "ipopt": {"print_level": 0, "sb": "yes", "tol": 1e-10}})
    ocp, out = nmpc._ocp, []
    for t, x in seq:
        p = nmpc.parameters(t, x).copy()
        x0, _, _ = nmpc._cold_start(p)
        res = solver(x0=x0, p=p, lbx=ocp.lbx, ubx=ocp.ubx, lbg=ocp.lbg, ubg=ocp.ubg)
        out.append(np.array(res["x"]).ravel()[nmpc._u_index[:2]] if solver.stats()["success"] else np.nan)
    return np.array(out)


def replay(step, seq):
    """(first controls, per-call wall times [s]) of step(t, x) over the sequence."""
    us, times = [], []
    for t, x in seq:
        t0 = perf_counter()
        us.append(step(t, x))
        times.append(perf_counter() - t0)
    return np.array(us), np.array(times)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--lane", choices=["off", "soft"], default="off")
    ap.add_argument("--states", type=int, default=400)
    ap.add_argument("--closed-loop-only", action="store_true")
    ap.add_argument("--builds-only", action="store_true")
    args = ap.parse_args()
    if args.closed_loop_only:
        closed_loop()
        return
    if args.builds_only:
        builds()
        return
    problem = Problem.from_scenario(PAPER)

    lane = dict(lane=args.lane, lane_offset="paper")
    trace = simulate(make("nmpc", **lane), PAPER, seed=0)
    idx = np.flatnonzero(trace.updated)[:args.states]
    seq = [(float(trace.t[k]), tuple(trace.x[k])) for k in idx]

    probe = make("nmpc", **lane)
    probe.reset(problem, seed=0)
    u_star = tight_first_controls(probe, seq)

    rows = []
    for name, params in METHODS.items():
        c = make("nmpc", **lane, **params)
        c.reset(problem, seed=0)
        us, times = replay(c.update, seq)
        d = c.diagnostics()
        rows.append((name, d["solve_ms_p50"], float(np.percentile(times, 50) * 1e3),
                     float(np.percentile(times, 95) * 1e3), float(np.abs(us - u_star).max()),
                     d["iterations_mean"], int(d["failures"])))
    opti = OptiIpopt(probe)
    us, times = replay(opti.update, seq)
    p50 = float(np.percentile(times, 50) * 1e3)
    rows.append(("casadi.Opti + IPOPT (plain)", p50, p50, float(np.percentile(times, 95) * 1e3),
                 float(np.nanmax(np.abs(us - u_star))), float("nan"), opti.failures))

    print(f"# NMPC per-solve time, N = {probe.config.N}, Delta = {probe.config.delta} s, lane = {args.lane}, "
          f"{len(seq)} states of the paper's closed loop")
    print(f"# {platform.processor() or platform.machine()}, {os.cpu_count()} cores, casadi {ca.__version__}, "
          f"{datetime.now(timezone.utc):%Y-%m-%d %H:%M} UTC")
    print("| method | solve p50 [ms] | update p50 [ms] | update p95 [ms] | Opti p50 / update p50 "
          "| max abs(u0 - u0*) | iterations (mean) | failures |")
    print("|---|---|---|---|---|---|---|---|")
    for name, solve50, upd50, upd95, err, it, fails in rows:
        print(f"| {name} | {solve50:.3f} | {upd50:.3f} | {upd95:.3f} | {p50 / upd50:.1f}x | {err:.1e} | {it:.2f} | {fails} |")

    closed_loop()
    builds()


def builds(repeat: int = 5, draws: int = 3):
    """CPU time of ``reset`` with the build fresh and cached (best of ``repeat``), per setting; then the
    robustness nmpc_lane row's first ``draws`` draws per scenario, each run fresh and cached (alternating)."""
    problem = Problem.from_scenario(PAPER)
    print(f"\n{datetime.now(timezone.utc):%Y-%m-%d %H:%M} UTC, load {os.getloadavg()}")
    print("| reset of one run (CPU, best of 5) | fresh build [ms] | cached [ms] | saved [ms] |")
    print("|---|---|---|---|")
    settings = (dict(lane="off"), dict(lane="soft", lane_offset="paper"), dict(lane="hard"),
                dict(solver="ipopt"), dict(solver="fatrop"))
    make("nmpc").reset(problem, seed=0)  # imports, the terminal-weight schedule
    for params in settings:
        times = {True: [], False: []}
        for _ in range(repeat):
            for fresh in (True, False):
                if fresh:
                    _solver_build.cache_clear()
                c = make("nmpc", **params)
                t0 = process_time()
                c.reset(problem, seed=0)
                times[fresh].append(process_time() - t0)
        a, b = min(times[True]) * 1e3, min(times[False]) * 1e3
        print(f"| {params} | {a:.1f} | {b:.2f} | {a - b:.1f} |")
    specs = [s for s in load_suite("robustness").runs() if s.controller_id == "nmpc_lane" and s.case < draws]
    cpu = {True: [], False: []}
    same = True
    for spec in specs:
        out = {}
        for fresh in (True, False):
            if fresh:
                _solver_build.cache_clear()
            t0 = process_time()
            record, trace = run_one(spec)
            cpu[fresh].append(process_time() - t0)
            out[fresh] = trace
        same &= all(np.array_equal(getattr(out[True], f), getattr(out[False], f)) for f in ("x", "u", "updated"))
    a, b = np.median(cpu[True]), np.median(cpu[False])
    print(f"robustness nmpc_lane, {len(specs)} runs of 20 s (run_one), CPU per run: fresh build median {a:.3f} s, "
          f"cached {b:.3f} s, saved {1e3 * (a - b):.0f} ms per run ({(a - b) / a:.0%}); cached runs identical to "
          f"fresh ones (x, u, update steps): {same}")
    print(f"load after: {os.getloadavg()}")


def closed_loop():
    """One 20 s closed-loop run of the paper's scenario per lane setting: wall and CPU time per update."""
    print(f"\n{datetime.now(timezone.utc):%Y-%m-%d %H:%M} UTC, load {os.getloadavg()}")
    print("| closed loop, 20 s at 20 Hz (default solver) | wall [s] | update p50 [ms] | update p50 CPU [ms] | updates "
          "| failures | status |")
    print("|---|---|---|---|---|---|---|")
    for params in (dict(lane="off"), dict(lane="soft", lane_offset="paper"), dict(lane="hard", lane_offset="paper"),
                   dict(lane="soft"), dict(lane="hard")):
        c, cpu = make("nmpc", **params), []
        update = c.update

        def timed(t, x, update=update):
            t0 = process_time()
            u = update(t, x)
            cpu.append(process_time() - t0)
            return u
        c.update = timed
        t0 = perf_counter()
        tr = simulate(c, PAPER, seed=0)
        wall = perf_counter() - t0
        print(f"| {params} | {wall:.2f} | {np.median(tr.update_time) * 1e3:.3f} | {np.median(cpu) * 1e3:.3f} | "
              f"{int(tr.updated.sum())} | {int(tr.diagnostics['failures'])} | {tr.status} |")
    print(f"load after: {os.getloadavg()}")


if __name__ == "__main__":
    main()
