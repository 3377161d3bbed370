"""Speed of the CBF-QP safety filter (``cbf_qp``) on the paper's scenario.

All in one run, on the same QP data (the lookahead barrier along one closed-loop run of
lqr + cbf_qp, 20 s at 1 kHz):
  filter      ``CBFQP.filter_input`` per update: barrier, closest point, OSQP update+solve,
              checks (the nominal controller excluded);
  bare OSQP   ``prob.update(q, Ax, l)`` + ``prob.solve()`` on an identical warm-started OSQP
              problem with the data precomputed;
  qpsolvers   ``qpsolvers.solve_qp(..., solver="osqp")`` per step with the same settings
              (every 10th step: no warm start, so the order does not matter);
  20 s run    wall time of ``compare.simulate`` for the whole closed loop.
Times are CPU time of this process (``time.process_time``), so that other load on a shared
machine does not count; the 20 s run also gives its wall time. Each figure is the best of
``--repeat`` repeats (the least disturbed), with the median beside it.

Usage: python bench/bench_cbf_qp.py [--repeat 5]
"""

from __future__ import annotations

import argparse
import os
import platform
import time
import warnings

import lanebench  # noqa: E402,F401  (before numpy: one BLAS thread)
import numpy as np  # noqa: E402
import osqp  # noqa: E402
import qpsolvers  # noqa: E402
import scipy.sparse as sp  # noqa: E402

from lanebench import controllers  # noqa: E402
from lanebench.compare.simulate import simulate  # noqa: E402
from lanebench.compare.suite import load_suite  # noqa: E402
from lanebench.plants import Scenario  # noqa: E402
from lanebench.controllers.base import Problem  # noqa: E402

SETTINGS = {"eps_abs": 1e-6, "eps_rel": 1e-6, "max_iter": 4000, "polishing": True, "verbose": False,
            "adaptive_rho_interval": 25}  # as the filter sets them


def best(fn, repeat: int) -> tuple[float, float, float]:
    """(min CPU, median CPU, min wall) of ``repeat`` timings of fn() [s]."""
    cpu, wall = [], []
    for _ in range(repeat):
        t0, w0 = time.process_time(), time.perf_counter()
        fn()
        cpu.append(time.process_time() - t0)
        wall.append(time.perf_counter() - w0)
    return min(cpu), float(np.median(cpu)), min(wall)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=5)
    args = parser.parse_args()
    warnings.filterwarnings("error", message="cbf_qp")  # a fallback would mean timing a failure path

    scenario = Scenario.from_spec(load_suite("paper").scenarios[0][1])
    problem = Problem.from_scenario(scenario)
    run_min, run_med, run_wall = best(lambda: simulate(controllers.make("cbf_qp"), scenario, seed=0), args.repeat)

    trace = simulate(controllers.make("cbf_qp"), scenario, seed=0)
    if trace.status != "ok":
        raise SystemExit(f"closed loop failed: {trace.status}: {trace.message}")
    N = trace.steps
    ts = trace.t[:N].tolist()
    xs = [tuple(x) for x in trace.x[:N].tolist()]
    nominal = controllers.make("lqr")
    nominal.reset(problem, seed=0)
    u_noms = [tuple(float(c) for c in nominal.sample(t, x)) for t, x in zip(ts, xs)]

    filt = controllers.make("cbf_qp")
    filt.reset(problem, seed=0)  # a warm-up pass: OSQP's factorisation and the closest-point hint
    for t, x, u in zip(ts, xs, u_noms):
        filt.filter_input(t, x, u)
    rows = [filt.barrier(t, x) for t, x in zip(ts, xs)]
    lam, lo, hi = filt.config.lam, problem.limits.lower, problem.limits.upper
    rho, rho1 = filt.config.slack_weight, filt.config.slack_linear

    def replay_filter():
        f = controllers.make("cbf_qp")
        f.reset(problem, seed=0)
        fi = f.filter_input
        t0 = time.process_time()
        for t, x, u in zip(ts, xs, u_noms):
            fi(t, x, u)
        replay_filter.elapsed = time.process_time() - t0
        replay_filter.diag = f.diagnostics()

    # the same QP, built here from scratch: z = (v, w, delta), rows CBF, v box, w box, delta >= 0
    qs = [np.array([-2.0 * u[0], -2.0 * u[1], rho1]) for u in u_noms]
    Axs = [np.array([av, 1.0, aw, 1.0, 1.0, 1.0]) for _, av, aw, _ in rows]
    ls = [np.array([-lam * h - dh0, lo[0], lo[1], 0.0]) for h, _, _, dh0 in rows]
    P = sp.csc_matrix((np.array([2.0, 2.0, 2.0 * rho]), np.array([0, 1, 2]), np.array([0, 1, 2, 3])), shape=(3, 3))
    A = sp.csc_matrix((Axs[0].copy(), np.array([0, 1, 0, 2, 0, 3]), np.array([0, 2, 4, 6])), shape=(4, 3))
    upper = np.array([np.inf, hi[0], hi[1], np.inf])

    def replay_bare():
        prob = osqp.OSQP()
        prob.setup(P, qs[0], A, ls[0], upper, warm_starting=True, **SETTINGS)
        update, solve = prob.update, prob.solve
        t0 = time.process_time()
        for q, Ax, l in zip(qs, Axs, ls):
            update(q=q, Ax=Ax, l=l)
            solve(raise_error=False)
        replay_bare.elapsed = time.process_time() - t0

    sub = range(0, N, 10)
    Gs = [sp.csc_matrix(-Axs[k][[0, 2, 4]].reshape(1, 3)) for k in sub]  # sparse, built untimed: qpsolvers' best case

    def replay_qpsolvers():
        lb, ub = np.array([lo[0], lo[1], 0.0]), np.array([hi[0], hi[1], np.inf])
        t0 = time.process_time()
        for G, k in zip(Gs, sub):
            qpsolvers.solve_qp(P, qs[k], G, np.array([-ls[k][0]]), lb=lb, ub=ub, solver="osqp", raise_error=False,
                               **SETTINGS)
        replay_qpsolvers.elapsed = time.process_time() - t0

    results = {}
    for name, fn, n in (("filter", replay_filter, N), ("bare", replay_bare, N), ("qpsolvers", replay_qpsolvers, len(sub))):
        fn()  # warm-up
        per = []
        for _ in range(args.repeat):
            fn()
            per.append(fn.elapsed / n)
        results[name] = (min(per), float(np.median(per)))

    f, b, q = results["filter"][0], results["bare"][0], results["qpsolvers"][0]
    d = replay_filter.diag
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, python {platform.python_version()}, "
          f"osqp {osqp.__version__}, qpsolvers {qpsolvers.__version__}; {time.strftime('%Y-%m-%d %H:%M', time.gmtime())} UTC")
    print(f"paper scenario, lookahead barrier, {N} updates; filter: {d['status_solved']:.0f} solved, "
          f"{d['modified']:.0f} modified, mean {d['iter_mean']:.1f} OSQP iterations")
    print()
    print("| what | best CPU [us/update] | median CPU [us/update] |")
    print("|---|---|---|")
    print(f"| filter (nominal excluded) | {1e6 * f:.1f} | {1e6 * results['filter'][1]:.1f} |")
    print(f"| bare OSQP update+solve | {1e6 * b:.1f} | {1e6 * results['bare'][1]:.1f} |")
    print(f"| qpsolvers.solve_qp(osqp) | {1e6 * q:.1f} | {1e6 * results['qpsolvers'][1]:.1f} |")
    print()
    print(f"filter / bare OSQP       = {f / b:.2f}  (target <= 1.5)")
    print(f"qpsolvers / filter       = {q / f:.1f}  (target >= 10)")
    print(f"20 s run at 1 kHz (lqr + cbf_qp, whole closed loop): CPU best {run_min:.2f} s, median {run_med:.2f} s, "
          f"wall best {run_wall:.2f} s (target <= 1.5 s)")


if __name__ == "__main__":
    main()
