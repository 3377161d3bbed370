import math

import numpy as np
import pytest
from scipy.integrate import quad

from lanebench.compare.metrics import metrics
from lanebench.plants.cost import actuator_penalty, barrier_penalty
from lanebench.compare.simulate import Trace
from lanebench.plants import Circle, Limits, Scenario

R0, W, DT = 1.0, 1.0, 0.01


def circle_trace(radius_of_t, updated_every=1):
    """A hand-built trace that runs around the reference circle at radius radius_of_t(t), in phase."""
    s = Scenario(reference=Circle(radius=R0, omega=W), lane_half_width=0.2, x0=(1.0, 0.0, math.pi / 2),
                 limits=Limits.symmetric(3.0, 3.0), horizon=2.0, dt=DT)
    t = np.arange(201) * DT
    r = radius_of_t(t)
    x = np.column_stack([r * np.cos(W * t), r * np.sin(W * t), W * t + math.pi / 2])
    u = np.tile([R0 * W, W], (200, 1))
    updated = np.zeros(200, bool)
    updated[::updated_every] = True
    tr = Trace(t=t, x=x, x_ref=s.reference.states(t), u=u, u_cmd=u.copy(), updated=updated,
               update_time=np.full(updated.sum(), 1e-4), due_time=2e-4, due_calls=199)
    return tr, s


def test_lane_metrics_on_a_hand_built_excursion():
    # radius 1.25 on t in [0.5, 1.0): 0.05 m outside the 0.2 m lane for exactly 50 steps
    tr, s = circle_trace(lambda t: np.where((t >= 0.5) & (t < 1.0), 1.25, 1.1))
    m = metrics(tr, s)
    assert m["violated"] is True
    assert m["time_outside"] == pytest.approx(0.5)
    assert m["max_excursion"] == pytest.approx(0.05)
    assert m["min_margin"] == pytest.approx(-0.05)
    assert m["first_violation"] == pytest.approx(0.5)
    assert m["J_paper"] == math.inf


def test_tracking_cost_and_resources_on_a_constant_offset():
    tr, s = circle_trace(lambda t: np.full_like(t, 1.1), updated_every=10)
    m = metrics(tr, s)
    assert m["violated"] is False and math.isnan(m["first_violation"])
    assert m["min_margin"] == pytest.approx(0.1)
    assert m["rms_pos"] == pytest.approx(0.1) and m["final_pos"] == pytest.approx(0.1)
    # e'Qe = 0.01 (u_mm = 0) over 2 s
    assert m["J_quad"] == pytest.approx(0.02)
    h = 0.1
    b = 3.5 * 0.5 * (1 + math.cos(math.pi * h / 0.2)) / h
    assert m["J_paper"] == pytest.approx(0.02 + 2.0 * b)
    assert m["updates"] == 20 and m["reduction_pct"] == pytest.approx(90.0)
    assert m["min_interevent"] == pytest.approx(0.1) and m["median_interevent"] == pytest.approx(0.1)
    assert m["compute_p50_ms"] == pytest.approx(0.1) and m["due_us"] == pytest.approx(2e-4 / 199 * 1e6)
    assert m["saturated_frac"] == 0.0


@pytest.mark.parametrize("u", [0.0, 0.7, -3.2, 4.9])
def test_actuator_penalty_closed_form_matches_quadrature_of_eq17(u):
    ubar, r = 5.0, 2.0
    integral, _ = quad(lambda z: 2 * ubar * r * np.arctanh(z / ubar), 0.0, u)
    got = actuator_penalty(np.array([[u, 0.0]]), [ubar, ubar], (r, 1.0))[0]
    assert got == pytest.approx(integral, rel=1e-9, abs=1e-12)


def test_penalties_are_infinite_outside_their_domains():
    assert actuator_penalty(np.array([[5.0001, 0.0]]), [5.0, 5.0])[0] == math.inf
    # at |u| = ubar the integral of eq. 17 converges: 2 r ubar int_0^1 ubar atanh(z) dz = 2 ln 2 r ubar^2
    assert actuator_penalty(np.array([[-5.0, 0.0]]), [5.0, 5.0], (2.0, 1.0))[0] == pytest.approx(2 * math.log(2) * 2 * 25)
    assert barrier_penalty(np.array([0.0, -0.1]), 0.2).tolist() == [math.inf, math.inf]
    assert barrier_penalty(np.array([0.2]), 0.2)[0] == pytest.approx(0.0, abs=1e-12)


def test_the_metric_table_is_what_metrics_returns_and_what_the_summary_holds():
    from lanebench.compare.metrics import METRIC, METRICS, SUMMARY_METRICS, TIMING
    from lanebench.compare.store import ID_COLUMNS, SUMMARY_COLUMNS

    m = metrics(*circle_trace(lambda t: np.full_like(t, R0)))
    assert list(m) == [x.name for x in METRICS]
    assert SUMMARY_COLUMNS == ID_COLUMNS + SUMMARY_METRICS and "steps" not in SUMMARY_COLUMNS
    assert TIMING == {"compute_p50_ms", "compute_p95_ms", "compute_max_ms", "due_us", "compute_total_s"}
    assert METRIC["time_outside"].header == "time out [s]" and METRIC["J_quad"].header == "J_quad"
    assert {x.name for x in METRICS if x.higher_is_better} == {
        "min_margin", "first_violation", "reduction_pct", "min_interevent", "median_interevent"}
