import math

import numpy as np
import pytest

from lanebench.plants import REFERENCES, Circle, ConfigError, Ellipse, FigureEight, Lane, Sine, make_reference

ALL = [Ellipse(), Circle(radius=1.2, omega=-0.6), FigureEight(), Sine()]


@pytest.mark.parametrize("ref", ALL, ids=lambda r: r.kind)
def test_feedforward_and_heading_match_numerical_derivatives(ref):
    t = np.linspace(0.3, 2 * ref.period, 400)
    h = 1e-5
    p_plus, p_minus = ref.states(t + h)[:, :2], ref.states(t - h)[:, :2]
    vel = (p_plus - p_minus) / (2 * h)
    th = ref.states(t)[:, 2]
    np.testing.assert_allclose(np.hypot(vel[:, 0], vel[:, 1]), ref.feedforwards(t)[:, 0], rtol=1e-6)
    np.testing.assert_allclose(np.cos(th), vel[:, 0] / np.hypot(*vel.T), atol=1e-7)
    np.testing.assert_allclose(np.sin(th), vel[:, 1] / np.hypot(*vel.T), atol=1e-7)
    w_num = (ref.states(t + h)[:, 2] - ref.states(t - h)[:, 2]) / (2 * h)
    np.testing.assert_allclose(w_num, ref.feedforwards(t)[:, 1], rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("ref", ALL, ids=lambda r: r.kind)
def test_scalar_and_vector_paths_agree_and_heading_is_continuous(ref):
    t = np.linspace(0.0, 3 * ref.period, 3001)
    vec = ref.states(t)
    scal = np.array([ref.state(float(s)) for s in t])
    np.testing.assert_allclose(scal, vec, atol=1e-12)
    assert np.abs(np.diff(vec[:, 2])).max() < 0.1  # no 2 pi jumps
    assert -math.pi < vec[0, 2] <= math.pi


def test_ellipse_closed_forms_of_design_notes():
    r1, r2, w = 1.3, 1.0, 0.8
    ref = Ellipse(r1, r2, w)
    t = np.linspace(0, 10, 50)
    s, c = np.sin(w * t), np.cos(w * t)
    den = r1 ** 2 * s ** 2 + r2 ** 2 * c ** 2
    np.testing.assert_allclose(ref.feedforwards(t)[:, 0], w * np.sqrt(den))
    np.testing.assert_allclose(ref.feedforwards(t)[:, 1], r1 * r2 * w / den)
    assert ref.min_radius() == pytest.approx(r2 ** 2 / r1, rel=1e-6)
    assert ref.peak_feedforward() == pytest.approx((1.04, 1.04), rel=1e-6)


@pytest.mark.parametrize("ref", ALL, ids=lambda r: r.kind)
def test_geometric_offset_matches_brute_force_sampling(ref):
    rng = np.random.default_rng(1)
    s0 = rng.uniform(0, ref.period, 200)
    c, tan = ref.path_frames(s0)
    normal = np.column_stack([-tan[:, 1], tan[:, 0]])
    d_true = rng.uniform(-0.15, 0.15, 200)
    P = c + d_true[:, None] * normal
    lane = Lane(ref, 0.2)
    d = lane.offsets(P, np.zeros(200), "geometric")
    lo = 0.0 if ref.closed else P[:, 0].min() / ref.speed - ref.period  # type: ignore[attr-defined]
    hi = ref.period if ref.closed else P[:, 0].max() / ref.speed + ref.period  # type: ignore[attr-defined]
    dense = ref.states(np.linspace(lo, hi, 400_001))[:, :2]
    brute = np.array([np.sqrt(((dense - p) ** 2).sum(axis=1)).min() for p in P])
    np.testing.assert_allclose(np.abs(d), brute, atol=2e-6)
    # away from self-crossings, a point placed off a path point along its normal sits at exactly that
    # signed offset; the figure-eight's branches cross, so there a closer branch may win
    if ref.kind != "figure_eight":
        np.testing.assert_allclose(d, d_true, atol=2e-6)


def test_paper_mode_at_the_papers_initial_state_sits_on_the_boundary():
    lane = Lane(Ellipse(), 0.2)
    assert lane.offset((1.1, 0.2), 0.0, "paper") == pytest.approx(0.2)
    assert abs(lane.offset((1.1, 0.2), 0.0, "geometric")) == pytest.approx(0.16637, abs=1e-4)


def test_lane_refuses_half_width_at_or_above_min_radius():
    with pytest.raises(ConfigError, match="radius of curvature"):
        Lane(Ellipse(), 0.7693)
    with pytest.raises(ConfigError, match="lane_half_width"):
        Lane(Ellipse(), -0.1)


def test_make_reference_rejects_unknown_kind_and_key():
    with pytest.raises(KeyError, match="did you mean 'ellipse'"):
        make_reference("elipse")
    with pytest.raises(ConfigError, match="did you mean 'omega'"):
        make_reference("circle", radius=1.0, omgea=1.0)
    with pytest.raises(ConfigError, match="r1"):
        make_reference("ellipse", r1=float("nan"))
    assert set(REFERENCES) == {"ellipse", "circle", "figure_eight", "sine", "waypoints"}
