"""Fault injection for tests: controllers that fail, and solvers that fail, at a seeded random fraction
of their calls. The injected calls are drawn from their own stream, so a test can recompute them."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from lanebench import controllers
from lanebench.controllers import Controller

FAULT_STREAM = 4242  # second SeedSequence word of the injection stream


def injected(seed: int, rate: float, calls: int) -> np.ndarray:
    """Which of the first ``calls`` calls of a run with ``seed`` get a fault (bool array)."""
    return np.random.default_rng([seed, FAULT_STREAM]).random(calls) < rate


class Faulty(Controller):
    """A registered controller (``nominal``, sampled at every step) whose updates, at the calls
    ``injected(seed, rate, ...)`` marks, raise (``fault = "raise"``), return NaN (``"nan"``) or first
    stall for ``stall_s`` [s] (``"stall"``)."""

    @dataclass(frozen=True)
    class Config:
        nominal: str = "lqr"
        fault: str = "raise"
        rate: float = 0.05
        stall_s: float = 0.01

    def reset(self, problem, *, seed):
        super().reset(problem, seed=seed)
        self.inner = controllers.make(self.config.nominal, trigger={"kind": "every_step"})
        self.inner.reset(problem, seed=seed)
        self.faults = injected(seed, self.config.rate, problem.steps)
        self.calls = 0

    def update(self, t, x):
        i, self.calls = self.calls, self.calls + 1
        if self.faults[i]:
            if self.config.fault == "raise":
                raise RuntimeError(f"injected fault at update {i}")
            if self.config.fault == "nan":
                return (math.nan, 0.0)
            time.sleep(self.config.stall_s)
        return self.inner.update(t, x)

    def advance(self, t, x, u_applied, dt):
        self.inner.advance(t, x, u_applied, dt)


class _FailingCasadiSolver:
    """A casadi nlpsol stand-in that runs the real solver and reports failure at the injected calls."""

    def __init__(self, solver, faults):
        self.solver, self.faults, self.calls = solver, faults, 0

    def __call__(self, **kwargs):
        self.calls += 1
        return self.solver(**kwargs)

    def stats(self):
        stats = dict(self.solver.stats())
        if self.faults[self.calls - 1]:
            stats.update(success=False, return_status="injected_failure")
        return stats


def inject_solver_failures(ctrl, rate: float) -> None:
    """Make the real OSQP (cbf_qp) or CasADi (nmpc) solver of ``ctrl`` fail at the injected calls of
    each run: after its own reset, the solver is wrapped (``ctrl.solver_calls``: the fault flags)."""
    reset = ctrl.reset

    def reset_then_wrap(problem, *, seed):
        reset(problem, seed=seed)
        faults = injected(seed, rate, 2 * problem.steps)  # at most two solves per update (nmpc's cold re-solve)
        ctrl.solver_faults = faults
        if hasattr(ctrl, "_qp"):
            qp, solve = ctrl._qp, ctrl._qp.solve
            calls = iter(range(len(faults)))

            def failing_solve(u_nom, a, b):
                return ("injected_failure", None, 0) if faults[next(calls)] else solve(u_nom, a, b)
            qp.solve = failing_solve
        else:
            ctrl._solver = _FailingCasadiSolver(ctrl._solver, faults)

    ctrl.reset = reset_then_wrap
