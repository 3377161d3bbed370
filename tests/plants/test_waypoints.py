"""Waypoint references against closed forms: a circle sampled as waypoints, straight open tracks, bad input."""

import math

import numpy as np
import pytest

from lanebench.plants import ConfigError, Lane, Waypoints, make_reference


def circle_points(n, radius=2.0):
    a = 2 * np.pi * np.arange(n) / n
    return [(radius * math.cos(x), radius * math.sin(x)) for x in a]


@pytest.mark.parametrize("n", [12, 24, 48])
def test_a_circle_sampled_as_waypoints_has_its_heading_curvature_and_feedforward(n):
    """Tolerances from the cubic-spline interpolation error (Hall & Meyer 1976, per component:
    |f - s| <= 5/384 h^4 |f''''|, |f' - s'| <= 1/24 h^3 |f''''|, |f'' - s''| <= 3/8 h^2 |f''''|). On a
    circle parametrised by chord length, h |f''''| / |f'| scale as dtheta = 2 pi / n per power of h, so
    (sqrt(2) for the two components): radius error <= sqrt(2) 5/384 dtheta^4 R, heading error <=
    sqrt(2)/24 dtheta^3, relative curvature error <= sqrt(2) (3/8 dtheta^2 + 3/24 dtheta^3)."""
    R, v = 2.0, 0.8
    ref = Waypoints(points=circle_points(n, R), speed=v)
    dth = 2 * math.pi / n
    t = np.linspace(0.0, 2 * ref.period, 4001)
    z, u = ref.states(t), ref.feedforwards(t)
    radius_err = np.abs(np.hypot(z[:, 0], z[:, 1]) - R).max()
    heading_err = np.abs(np.remainder(z[:, 2] - np.arctan2(z[:, 1], z[:, 0]) - np.pi / 2 + np.pi, 2 * np.pi) - np.pi).max()
    kappa_err = np.abs(u[:, 1] / u[:, 0] * R - 1.0).max()
    assert radius_err <= math.sqrt(2) * 5 / 384 * dth ** 4 * R
    assert heading_err <= math.sqrt(2) / 24 * dth ** 3
    assert kappa_err <= math.sqrt(2) * (3 / 8 * dth ** 2 + 3 / 24 * dth ** 3)
    assert ref.speed_error() < 1e-6  # constant speed: v_d = v to a relative 1e-6
    np.testing.assert_allclose(u[:, 0], v, rtol=1e-6)
    # the period is one lap of the spline, within the spline's length error of the circle's 2 pi R / v
    assert ref.period == pytest.approx(2 * math.pi * R / v, rel=math.sqrt(2) / 24 * dth ** 3)
    assert np.diff(z[:, 2]).min() > 0 and z[-1, 2] - z[0, 2] == pytest.approx(4 * math.pi, abs=1e-6)


def test_the_curve_passes_through_every_waypoint_in_order_and_scalar_and_vector_paths_agree():
    pts = np.loadtxt(TRACK, delimiter=",", skiprows=1)
    ref = make_reference("waypoints", file=str(TRACK), speed=0.8)
    knots = ref._knots[::16] / ref.speed  # the waypoint times: every _SUB-th knot of the arc-length spline
    np.testing.assert_allclose(ref.states(knots[:-1])[:, :2], pts, atol=1e-12)
    t = np.linspace(-5.0, 2 * ref.period, 2001)
    vec = ref.states(t)
    scal = np.array([ref.state(float(s)) for s in t])
    np.testing.assert_allclose(scal, vec, atol=1e-12)
    np.testing.assert_allclose([ref.feedforward(float(s)) for s in t], ref.feedforwards(t), atol=1e-12)


def test_an_open_track_continues_straight_past_both_ends():
    pts = [(0.0, 0.0), (1.0, 0.3), (2.0, 0.2), (3.0, -0.4), (4.0, 0.0)]
    ref = Waypoints(points=pts, closed=False, speed=0.5)
    T = ref.period
    x1, y1, th1 = ref.state(T)
    for dt in (0.5, 3.0, 40.0):  # past the last waypoint: a line along the end heading at the same speed
        x, y, th = ref.state(T + dt)  # (the end speed is 0.5 to within the spline's speed_error)
        tol = 0.5 * dt * ref.speed_error() + 1e-12
        assert (x, y) == pytest.approx((x1 + 0.5 * dt * math.cos(th1), y1 + 0.5 * dt * math.sin(th1)), abs=tol)
        assert th == pytest.approx(th1, abs=1e-12) and ref.feedforward(T + dt) == pytest.approx((0.5, 0.0), abs=1e-6)
    x0, y0, th0 = ref.state(0.0)
    x, y, _ = ref.state(-2.0)  # and before the first one
    assert (x, y) == pytest.approx((x0 - math.cos(th0), y0 - math.sin(th0)), abs=ref.speed_error() + 1e-12)
    # the natural ends have zero curvature, so w_d is continuous across the ends
    assert ref.feedforward(T - 1e-6)[1] == pytest.approx(0.0, abs=1e-4)
    # the geometric lane on the extension is the distance to that line (closest point = projection)
    px, py = x1 + 2.0 * math.cos(th1) - 0.1 * math.sin(th1), y1 + 2.0 * math.sin(th1) + 0.1 * math.cos(th1)
    assert Lane(ref, 0.2).offset((px, py), 0.0) == pytest.approx(0.1, abs=1e-9)
    assert ref.closest((px, py)) == pytest.approx(T + 4.0, abs=4 * ref.speed_error() + 1e-9)


def test_a_straight_open_track_is_a_line_at_constant_speed():
    ref = Waypoints(points=[(0.0, 1.0), (3.0, 5.0)], closed=False, speed=2.0)
    t = np.linspace(-1.0, 5.0, 61)
    np.testing.assert_allclose(ref.states(t), np.column_stack([1.2 * t, 1.0 + 1.6 * t, np.full_like(t, math.atan2(4, 3))]),
                               atol=1e-12)
    assert ref.min_radius() > 1e12 and ref.clearance()[0] == math.inf and ref.period == pytest.approx(2.5)


def test_spec_round_trip_hashing_and_equality_follow_the_points():
    ref = Waypoints(points=circle_points(10), speed=0.7)
    spec = ref.params()
    assert spec == {"kind": "waypoints", "points": [list(p) for p in circle_points(10)], "closed": True, "speed": 0.7}
    again = make_reference(**spec)
    assert again == ref and hash(again) == hash(ref) and again.min_radius() == ref.min_radius()
    moved = circle_points(10)
    moved[3] = (moved[3][0] + 1e-3, moved[3][1])
    assert Waypoints(points=moved, speed=0.7) != ref
    assert Waypoints(points=np.array(circle_points(10)), speed=0.7) == ref  # numpy arrays are points too
    # a closed track written with its first point repeated at the end is the same track
    assert Waypoints(points=circle_points(10) + circle_points(10)[:1], speed=0.7) == ref


def test_lane_refuses_a_track_whose_lane_overlaps_itself():
    neck = [(-1.0, 0.25), (0.0, 0.25), (1.0, 0.25)]  # a dumbbell: two round lobes joined by a 0.5 m wide neck
    lobe = [(1.8, 0.6), (2.6, 1.0), (3.4, 0.6), (3.6, 0.0), (3.4, -0.6), (2.6, -1.0), (1.8, -0.6)]
    ref = Waypoints(points=neck + lobe + [(-x, -y) for x, y in neck + lobe], speed=0.5)
    gap, sa, sb = ref.clearance()
    assert ref.min_radius() > 0.6 and 0.2 < gap < 0.25  # the neck, not the curvature, limits the lane
    (ax, ay), (bx, by) = ref.position(sa), ref.position(sb)
    assert math.hypot(ax - bx, ay - by) == pytest.approx(2 * gap, abs=1e-12) and abs(ax) < 1.0 and ay * by < 0
    # brute force: no two points of the neck's two sides are closer than 2 gap
    s = np.linspace(0.0, ref.period, 6001)
    P = ref.states(s)[:, :2]
    top, bottom = P[(np.abs(P[:, 0]) < 1.0) & (P[:, 1] > 0)], P[(np.abs(P[:, 0]) < 1.0) & (P[:, 1] < 0)]
    brute = np.sqrt(((top[:, None] - bottom[None]) ** 2).sum(axis=-1)).min()
    assert 2 * gap == pytest.approx(brute, abs=1e-3)
    Lane(ref, 0.2)
    with pytest.raises(ConfigError, match=r"lane_half_width.*non-adjacent parts.*overlaps itself"):
        Lane(ref, 0.23)
    bow_tie = [(0.0, 0.0), (2.0, 2.0), (2.0, 0.0), (0.0, 2.0)]  # the path crosses itself: no lane fits
    with pytest.raises(ConfigError, match="non-adjacent parts"):
        Lane(Waypoints(points=bow_tie, speed=0.5), 0.05)


def test_lane_refuses_a_half_width_above_the_tracks_minimum_radius():
    ref = Waypoints(points=circle_points(16, radius=0.5), speed=0.5)
    with pytest.raises(ConfigError, match="minimum radius of curvature"):
        Lane(ref, 0.52)


TRACK = __import__("pathlib").Path(__file__).resolve().parents[2] / "bench" / "suites" / "track.csv"

BAD_INLINE = [
    ({"points": [[0, 0], [1, 0]]}, "reference.points", "at least 3"),
    ({"points": [[0, 0]], "closed": False}, "reference.points", "at least 2"),
    ({"points": [[0, 0], [1, 0], [1, 0], [0, 1]]}, r"reference.points\[2\]", "repeats waypoint 1"),
    ({"points": [[0, 0], [1, 0], [1, float("nan")]]}, r"reference.points\[2\]", "finite"),
    ({"points": [[0, 0], [1, 0], [1, "a"]]}, r"reference.points\[2\]", "pair"),
    ({"points": [[0, 0], [1, 0, 2], [1, 1]]}, r"reference.points\[1\]", "pair"),
    ({"points": "0,0 1,0"}, "reference.points", "list"),
    ({"points": [[0, 0], [1, 0], [1, 1]], "closed": "yes"}, "reference.closed", "true or false"),
    ({"points": [[0, 0], [1, 0], [1, 1]], "speed": 0.0}, "reference.speed", "positive"),
    ({"points": [[0, 0], [1, 0], [1, 1]], "file": "t.csv"}, "reference.points", "exactly one of points and file"),
    ({}, "reference.points", "exactly one of points and file"),
    ({"points": [[0, 0], [1, 0], [1, 1]], "spede": 1.0}, "reference.spede", "did you mean 'speed'"),
]


@pytest.mark.parametrize("params,field,reason", BAD_INLINE, ids=[r for _, _, r in BAD_INLINE])
def test_bad_inline_waypoints_name_the_field_and_value(params, field, reason):
    with pytest.raises(ConfigError, match=f"field '{field}' = .*{reason}"):
        make_reference("waypoints", **params)


BAD_FILES = [
    ("x,y\n0,0\n1,0\n", "2 waypoints: a closed track needs at least 3"),
    ("x,y\n0,0\n1,0\n1,0\n0,1\n", "line 4: waypoint .1.0, 0.0. repeats waypoint 1"),
    ("x,y\n0,0\n1,0\n1,nan\n", "line 4: waypoint .1.0, nan. must be finite"),
    ("x,y\n0,0\n1,0\n1,abc\n", "line 4, column y = 'abc': not a number"),
    ("x,y\n0,0\n1\n1,1\n", "line 3: 1 fields, the header has 2"),
    ("east,north\n0,0\n1,0\n1,1\n", "line 1: the header 'east,north' must name the columns x and y"),
    ("", "is empty"),
    ("x,y\n\xff\n", None),  # written as bytes below: not UTF-8
]


@pytest.mark.parametrize("text,reason", BAD_FILES, ids=[f"file{i}" for i in range(len(BAD_FILES))])
def test_bad_track_files_name_the_file_the_line_and_the_value(tmp_path, text, reason):
    path = tmp_path / "track.csv"
    if reason is None:
        path.write_bytes(b"x,y\n0,0\n\xff,1\n")
        reason = "is not UTF-8"
    else:
        path.write_text(text)
    with pytest.raises(ConfigError, match=f"field 'reference.file' = '{path}': {reason}"):
        make_reference("waypoints", file=str(path))


def test_a_missing_track_file():
    with pytest.raises(ConfigError, match="field 'reference.file' = '/no/such/track.csv': no such file"):
        make_reference("waypoints", file="/no/such/track.csv")


def test_a_track_file_with_extra_columns_and_blank_lines_reads_x_and_y(tmp_path):
    path = tmp_path / "t.csv"
    path.write_text("t,y,x\n0,0,0\n\n1,0,1\n2, 1 ,1\n")
    ref = make_reference("waypoints", file=str(path), speed=0.5)
    assert ref.points == ((0.0, 0.0), (1.0, 0.0), (1.0, 1.0)) and "file" not in ref.params()
