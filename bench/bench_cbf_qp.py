"""Speed of the CBF-QP safety filter (``cbf_qp``) on the paper's scenario.

All in one run, on the same QP data (the lookahead barrier along one closed-loop run of
lqr + cbf_qp, 20 s at 1 kHz):
  filter      ``CBFQP.filter_input`` per update: barrier, closest point, OSQP update+solve,
              checks (the nominal controller excluded);
  bare OSQP   ``prob.update(q, Ax, l)`` + ``prob.solve()`` on an identical warm-started OSQP
              problem with the data precomputed (the public wrapper);
  direct OSQP the same through OSQP's extension solver (``prob._solver``: ``update_data_vec``,
              ``update_data_mat``, ``solve``), the path the filter takes; checked to give the same
              x and iterations as the wrapper on every step;
  qpsolvers   ``qpsolvers.solve_qp(..., solver="osqp")`` per step with the same settings
              (every 10th step: no warm start, so the order does not matter);
  20 s run    wall time of ``compare.simulate`` for the whole closed loop.
The filter replay and the runs are timed with the closed-form shortcut (a QP whose clipped nominal
satisfies the row is not sent to OSQP: "skipped") and without it (``OSQPCore.shortcut = False``),
alternating. Then the robustness suite's ``lqr_cbf_qp`` row (20 s, noise and disturbance) on its first
``--draws`` draws of each scenario, run to completion as a sweep runs it (``runner.run_one``), with and
without the shortcut; and the fraction of skipped QPs on the paper run and over those draws (both
filter rows).
Times are CPU time of this process (``time.process_time``), so that other load on a shared
machine does not count; the 20 s run also gives its wall time. Each figure is the best of
``--repeat`` repeats (the least disturbed), with the median beside it.

Usage: python bench/bench_cbf_qp.py [--repeat 5] [--draws 5]
"""

from __future__ import annotations

import argparse
import contextlib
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
from lanebench.compare.runner import run_one  # noqa: E402
from lanebench.compare.simulate import simulate  # noqa: E402
from lanebench.controllers.cbf_qp import OSQPCore  # noqa: E402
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


@contextlib.contextmanager
def shortcut(on: bool):
    """Every filter solving inside sends each QP to OSQP unless ``on`` (the closed-form shortcut)."""
    OSQPCore.shortcut = on
    try:
        yield
    finally:
        OSQPCore.shortcut = True


def paired(fn, repeat: int) -> dict[bool, tuple[float, float, float]]:
    """best(fn) with the shortcut on and off, the two alternating ``repeat`` times: {on: (min, median, wall)}."""
    times: dict[bool, list] = {True: [], False: []}
    for _ in range(repeat):
        for on in (True, False):
            with shortcut(on):
                times[on].append(best(fn, 1))
    return {on: (min(t[0] for t in ts), float(np.median([t[1] for t in ts])), min(t[2] for t in ts))
            for on, ts in times.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--draws", type=int, default=5, help="robustness draws per scenario")
    args = parser.parse_args()
    warnings.filterwarnings("error", message="cbf_qp")  # a fallback would mean timing a failure path

    scenario = Scenario.from_spec(load_suite("paper").scenarios[0][1])
    problem = Problem.from_scenario(scenario)
    simulate(controllers.make("cbf_qp"), scenario, seed=0)  # warm-up: imports, the gain schedule
    runs = paired(lambda: simulate(controllers.make("cbf_qp"), scenario, seed=0), args.repeat)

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

    def replayer(on: bool):
        def replay():
            f = controllers.make("cbf_qp")
            f.reset(problem, seed=0)
            f._qp.shortcut = on
            fi = f.filter_input
            t0 = time.process_time()
            for t, x, u in zip(ts, xs, u_noms):
                fi(t, x, u)
            replay.elapsed = time.process_time() - t0
            replay.diag = f.diagnostics()
        return replay

    replay_filter, replay_every_qp = replayer(True), replayer(False)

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
        out = []
        t0 = time.process_time()
        for q, Ax, l in zip(qs, Axs, ls):
            update(q=q, Ax=Ax, l=l)
            out.append(solve(raise_error=False).x)
        replay_bare.elapsed = time.process_time() - t0
        replay_bare.iters = prob._solver.info.iter
        replay_bare.x = out

    def replay_direct():
        prob = osqp.OSQP()
        prob.setup(P, qs[0], A, ls[0], upper, warm_starting=True, **SETTINGS)
        ext = prob._solver
        update_vec, update_mat, solve = ext.update_data_vec, ext.update_data_mat, ext.solve
        out = []
        t0 = time.process_time()
        for q, Ax, l in zip(qs, Axs, ls):
            update_vec(q, l, None)
            update_mat(None, None, Ax, None)
            solve()
            out.append(ext.solution.x)
        replay_direct.elapsed = time.process_time() - t0
        replay_direct.iters = ext.info.iter
        replay_direct.x = out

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
    cases = (("filter", replay_filter, N), ("filter_every", replay_every_qp, N), ("bare", replay_bare, N),
             ("direct", replay_direct, N), ("qpsolvers", replay_qpsolvers, len(sub)))
    for name, fn, n in cases:
        fn()  # warm-up
    per = {name: [] for name, _, _ in cases}
    for _ in range(args.repeat):  # interleaved, so that load changes hit every method alike
        for name, fn, n in cases:
            fn()
            per[name].append(fn.elapsed / n)
    results = {name: (min(v), float(np.median(v))) for name, v in per.items()}
    identical = (replay_bare.iters == replay_direct.iters
                 and all(np.array_equal(a, b) for a, b in zip(replay_bare.x, replay_direct.x)))

    f, b, q = results["filter_every"][0], results["bare"][0], results["qpsolvers"][0]
    d, e = replay_filter.diag, replay_every_qp.diag
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, python {platform.python_version()}, "
          f"osqp {osqp.__version__}, qpsolvers {qpsolvers.__version__}; {time.strftime('%Y-%m-%d %H:%M', time.gmtime())} UTC")
    print(f"load average {' '.join(f'{x:.1f}' for x in os.getloadavg())} at start of output")
    print(f"paper scenario, lookahead barrier, {N} updates; filter: {d['skipped']:.0f} skipped "
          f"({d['skipped'] / d['solves']:.1%}), {d['status_solved']:.0f} solved by OSQP, {d['modified']:.0f} modified, "
          f"mean {d['iter_mean']:.1f} OSQP iterations per OSQP call ({e['iter_mean']:.1f} with every QP sent to OSQP)")
    print()
    print("| what | best CPU [us/update] | median CPU [us/update] |")
    print("|---|---|---|")
    for key, label in (("filter", "filter, shortcut (nominal excluded)"), ("filter_every", "filter, every QP to OSQP"),
                       ("bare", "bare OSQP update+solve, public wrapper"),
                       ("direct", "bare OSQP, extension solver directly"), ("qpsolvers", "qpsolvers.solve_qp(osqp)")):
        print(f"| {label} | {1e6 * results[key][0]:.1f} | {1e6 * results[key][1]:.1f} |")
    print()
    print(f"direct / public OSQP call = {results['direct'][0] / b:.2f}; identical x and iterations on all {N} steps: "
          f"{identical}")
    print(f"filter (every QP) / bare OSQP = {f / b:.2f} (public wrapper), {f / results['direct'][0]:.2f} (direct); "
          f"target <= 1.5; filter with shortcut / every QP = {results['filter'][0] / f:.2f}")
    print(f"qpsolvers / filter (every QP) = {q / f:.1f}  (target >= 10)")
    for on, label in ((True, "shortcut"), (False, "every QP to OSQP")):
        r = runs[on]
        print(f"paper 20 s run at 1 kHz (lqr + cbf_qp, whole closed loop), {label}: CPU best {r[0]:.3f} s, "
              f"median {r[1]:.3f} s, wall best {r[2]:.3f} s")
    robustness(args)


def robustness(args) -> None:
    """The robustness suite's filter rows on their first draws: CPU per lqr_cbf_qp run with and without the
    shortcut (paired, alternating), skipped fractions of both filter rows."""
    specs = [s for s in load_suite("robustness").runs() if s.case < args.draws
             and s.controller_id in ("lqr_cbf_qp", "lqr_cbf_qp_et")]
    run_one(specs[0])  # imports, gain schedules
    cpu: dict[bool, list] = {True: [], False: []}
    skipped: dict[str, list] = {"lqr_cbf_qp": [], "lqr_cbf_qp_et": []}
    for spec in specs:
        fractions = []
        for on in (True, False):
            with shortcut(on):
                t0 = time.process_time()
                record, _ = run_one(spec)
                elapsed = time.process_time() - t0
            if spec.controller_id == "lqr_cbf_qp":
                cpu[on].append(elapsed)
            fractions.append(record["diagnostics"]["skipped"] / record["diagnostics"]["solves"])
        skipped[spec.controller_id].append(fractions[0])
    n = len(cpu[True])
    print(f"robustness lqr_cbf_qp, {n} runs of 20 s (first {args.draws} draws per scenario), CPU per run "
          f"(run_one: build, simulate, metrics): shortcut median {np.median(cpu[True]):.3f} s "
          f"(min {min(cpu[True]):.3f}, max {max(cpu[True]):.3f}); every QP to OSQP median "
          f"{np.median(cpu[False]):.3f} s; "
          f"ratio of medians {np.median(cpu[True]) / np.median(cpu[False]):.2f} (target <= 0.4 s)")
    for row, fr in skipped.items():
        print(f"robustness {row}: skipped QPs median {np.median(fr):.1%} over {len(fr)} runs "
              f"(min {min(fr):.1%}, max {max(fr):.1%})")


if __name__ == "__main__":
    main()
