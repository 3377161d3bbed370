"""Metrics of one run, the same definitions for every controller.

Integrals use the rectangle rule on the N steps: the state at each step's start and the
input held over it, times dt. Lane safety is judged on the geometric lane (true closest
path point), whatever lane a controller itself uses. ``METRICS`` is the one table of what each
metric is (label, unit, direction, timing); the store, tables, stats, report and plots read it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from lanebench.compare.simulate import Trace
from lanebench.plants import Scenario
from lanebench.plants.cost import actuator_penalty, barrier_penalty
from lanebench.plants.frames import wrap_array


@dataclass(frozen=True)
class Metric:
    """One metric of the result contract: its key, table label, unit, direction and kind.

    higher_is_better: the direction tables and stats mark as best (lower otherwise);
    timing: measured with perf_counter, so it depends on the machine and its load;
    group: safety, tracking, cost, resources or actuators; in_summary: a column of summary.csv;
    rate: a per-run bool that tables summarise as the fraction of runs (others: the median).
    """

    name: str
    label: str
    unit: str = ""
    higher_is_better: bool = False
    timing: bool = False
    group: str = ""
    in_summary: bool = True
    rate: bool = False

    @property
    def header(self) -> str:
        """Table header: the label with its unit, e.g. ``time out [s]``."""
        return f"{self.label} [{self.unit}]" if self.unit else self.label


METRICS: tuple[Metric, ...] = (
    Metric("steps", "steps", group="run", in_summary=False),
    Metric("horizon_done", "simulated", "s", group="run", in_summary=False),
    Metric("violated", "violation rate", group="safety", rate=True),
    Metric("time_outside", "time out", "s", group="safety"),
    Metric("max_excursion", "max exc.", "m", group="safety"),
    Metric("min_margin", "min margin", "m", higher_is_better=True, group="safety"),
    Metric("first_violation", "first violation", "s", higher_is_better=True, group="safety"),
    Metric("rms_pos", "RMS pos", "m", group="tracking"),
    Metric("rms_heading", "RMS heading", "rad", group="tracking"),
    Metric("final_pos", "final pos", "m", group="tracking"),
    Metric("J_quad", "J_quad", group="cost"),
    Metric("J_paper", "J_paper", group="cost"),
    Metric("updates", "updates", group="resources"),
    Metric("reduction_pct", "reduction", "%", higher_is_better=True, group="resources"),
    Metric("min_interevent", "min gap", "s", higher_is_better=True, group="resources"),
    Metric("median_interevent", "median gap", "s", higher_is_better=True, group="resources"),
    Metric("deadline_misses", "deadline misses", group="resources"),
    Metric("compute_p50_ms", "p50 update", "ms", timing=True, group="resources"),
    Metric("compute_p95_ms", "p95 update", "ms", timing=True, group="resources"),
    Metric("compute_max_ms", "max update", "ms", timing=True, group="resources"),
    Metric("due_us", "trigger check", "us", timing=True, group="resources"),
    Metric("compute_total_s", "compute", "s", timing=True, group="resources"),
    Metric("saturated_frac", "saturated", group="actuators"),
    Metric("max_abs_v", "max |v|", "m/s", group="actuators"),
    Metric("max_abs_w", "max |w|", "rad/s", group="actuators"),
)
"""Every metric ``metrics()`` returns, in summary.csv's column order."""
METRIC = {m.name: m for m in METRICS}
SUMMARY_METRICS = tuple(m.name for m in METRICS if m.in_summary)
TIMING = frozenset(m.name for m in METRICS if m.timing)

METRIC_Q = np.eye(3)  # Q = I3 of Table I
METRIC_R = np.eye(2)  # R = I2 of Table I


def tracking_error(x: np.ndarray, x_ref: np.ndarray) -> np.ndarray:
    """World-frame error (x - x_d [m], y - y_d [m], wrapped theta - theta_d [rad]), shape (n, 3)."""
    e = x - x_ref
    e[:, 2] = wrap_array(e[:, 2])
    return e


def cost_rates(scenario: Scenario, t: np.ndarray, e: np.ndarray, u: np.ndarray,
               h: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The integrands of J_quad and J_paper at n samples (the metrics' definitions, also the Gymnasium
    environment's reward): e'Qe + u_mm'R u_mm and e'Qe + R_u(u_mm) + B(h) (eqs. 16-17), with t (n,) [s],
    e (n, 3) = ``tracking_error``, u (n, 2) the boxed input, u_mm = u - u_ss(t) and h (n,) [m] the
    geometric lane margin; J_paper's is inf outside the lane or where |u_mm| reaches ubar."""
    u_mm = u - scenario.reference.feedforwards(t)
    quad_e = np.einsum("ni,ij,nj->n", e, METRIC_Q, e)
    quad_u = np.einsum("ni,ij,nj->n", u_mm, METRIC_R, u_mm)
    paper = (quad_e + actuator_penalty(u_mm, scenario.mismatch_bound(), np.diag(METRIC_R))
             + barrier_penalty(h, scenario.lane_half_width))
    return quad_e + quad_u, paper


def metrics(trace: Trace, scenario: Scenario) -> dict[str, float]:
    """Every metric of the result contract for one trace; NaN where a metric has no value."""
    dt, N = scenario.dt, trace.steps
    out: dict[str, float] = {"steps": N, "horizon_done": N * dt}
    h = scenario.lane.margins(trace.x)
    outside = h[:N] < 0
    first = np.flatnonzero(h < 0)
    out.update(
        violated=bool((h < 0).any()),
        time_outside=float(outside.sum() * dt),
        max_excursion=float(max(-h.min(), 0.0)),
        min_margin=float(h.min()),
        first_violation=float(trace.t[first[0]]) if len(first) else math.nan,
    )
    e = tracking_error(trace.x, trace.x_ref)
    pos = np.hypot(e[:, 0], e[:, 1])
    out.update(rms_pos=float(np.sqrt(np.mean(pos ** 2))), rms_heading=float(np.sqrt(np.mean(e[:, 2] ** 2))),
               final_pos=float(pos[-1]))

    quad, paper = cost_rates(scenario, trace.t[:N], e[:N], trace.u, h[:N])
    out["J_quad"] = float(quad.sum() * dt)
    out["J_paper"] = float(paper.sum() * dt)  # inf when the lane is left or |u_mm| reaches ubar

    updates = int(trace.updated.sum())
    t_upd = trace.t[:N][trace.updated]
    gaps = np.diff(t_upd)
    ms = trace.update_time * 1e3
    out.update(
        updates=updates,
        reduction_pct=100.0 * (1.0 - updates / N) if N else math.nan,
        min_interevent=float(gaps.min()) if len(gaps) else math.nan,
        median_interevent=float(np.median(gaps)) if len(gaps) else math.nan,
        deadline_misses=trace.deadline_misses,
        compute_p50_ms=float(np.percentile(ms, 50)) if len(ms) else math.nan,
        compute_p95_ms=float(np.percentile(ms, 95)) if len(ms) else math.nan,
        compute_max_ms=float(ms.max()) if len(ms) else math.nan,
        due_us=1e6 * trace.due_time / trace.due_calls if trace.due_calls else math.nan,
        compute_total_s=float(trace.update_time.sum() + trace.due_time),
    )
    clipped = (trace.u_cmd != trace.u).any(axis=1)
    out.update(
        saturated_frac=float(clipped.mean()) if N else math.nan,
        max_abs_v=float(np.abs(trace.u[:, 0]).max()) if N else math.nan,
        max_abs_w=float(np.abs(trace.u[:, 1]).max()) if N else math.nan,
    )
    return {m.name: out[m.name] for m in METRICS}
