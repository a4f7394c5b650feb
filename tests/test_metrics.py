import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from gpi.metrics import (
    Angle,
    AxialAngle,
    Cosine,
    Euclidean,
    Quaternion,
    StateMetric,
    Term,
    as_state_metric,
    metric_from_dict,
)

floats = st.floats(-3.0, 3.0, allow_nan=False, allow_infinity=False)


def vec(n):
    return arrays(np.float64, (n,), elements=floats)


def unit(q):
    return q / np.linalg.norm(q)


def numeric_grad(f, a, h=1e-6):
    g = np.zeros_like(a)
    for i in range(a.size):
        e = np.zeros_like(a)
        e[i] = h
        g[i] = (f(a + e) - f(a - e)) / (2 * h)
    return g


@given(vec(4), vec(4))
def test_quaternion_distance_is_sign_invariant_and_bounded(a, b):
    assume(np.linalg.norm(a) > 0.1 and np.linalg.norm(b) > 0.1)
    q, p = unit(a), unit(b)
    m = Quaternion()
    d = m.distance(q, p)
    assert np.isclose(d, m.distance(q, -p)) and np.isclose(d, m.distance(-q, p))
    assert 0.0 <= d <= np.pi + 1e-12
    assert m.distance(q, -q) == pytest.approx(0.0, abs=1e-6)


def test_quaternion_distance_is_rotation_angle():
    # rotation by angle phi about z: q = (cos(phi/2), 0, 0, sin(phi/2))
    phi = 0.7
    q0 = np.array([1.0, 0, 0, 0])
    q1 = np.array([np.cos(phi / 2), 0, 0, np.sin(phi / 2)])
    assert Quaternion().distance(q0, q1) == pytest.approx(phi)


@given(floats, floats, st.integers(-3, 3))
def test_angle_wraps(a, b, turns):
    m = Angle()
    d = m.distance(np.array([a]), np.array([b]))
    assert d == pytest.approx(
        m.distance(np.array([a + 2 * np.pi * turns]), np.array([b])), abs=1e-9
    )
    assert 0 <= d <= np.pi + 1e-12
    ax = AxialAngle()
    assert ax.distance(np.array([a]), np.array([b + np.pi])) == pytest.approx(
        ax.distance(np.array([a]), np.array([b])), abs=1e-9
    )
    assert ax.distance(np.array([a]), np.array([b])) <= np.pi / 2 + 1e-12


def test_angle_across_the_wrap():
    m = Angle()
    assert m.distance(np.array([0.05]), np.array([2 * np.pi - 0.05])) == pytest.approx(0.1)
    assert m.pull(np.array([0.05]), np.array([2 * np.pi - 0.05])) == pytest.approx([-0.1])


@settings(max_examples=60)
@given(vec(3), vec(3))
def test_euclidean_gradient_matches_finite_differences(a, b):
    assume(np.linalg.norm(a - b) > 1e-2)
    m = Euclidean()
    assert np.allclose(m.gradient(a, b), numeric_grad(lambda x: m.distance(x, b), a), atol=1e-5)


@settings(max_examples=60)
@given(vec(2), vec(2))
def test_angle_gradient_matches_finite_differences(a, b):
    m = Angle()
    w = m.wrap(a - b)
    assume(np.all(np.abs(np.abs(w) - np.pi) > 1e-3) and np.linalg.norm(w) > 1e-2)
    assert np.allclose(m.gradient(a, b), numeric_grad(lambda x: m.distance(x, b), a), atol=1e-5)


@settings(max_examples=60)
@given(vec(4), vec(4))
def test_quaternion_gradient_matches_finite_differences(a, b):
    assume(np.linalg.norm(a) > 0.3 and np.linalg.norm(b) > 0.3)
    q, p = unit(a), unit(b)
    c = abs(q @ p)
    assume(0.05 < c < 0.95)
    m = Quaternion()
    assert np.allclose(m.gradient(q, p), numeric_grad(lambda x: m.distance(x, p), q), atol=1e-4)


@settings(max_examples=60)
@given(vec(3), vec(3))
def test_cosine_gradient_matches_finite_differences(a, b):
    assume(np.linalg.norm(a) > 0.3 and np.linalg.norm(b) > 0.3)
    m = Cosine()
    assert np.allclose(m.gradient(a, b), numeric_grad(lambda x: m.distance(x, b), a), atol=1e-5)


def pusht_like_metric():
    return StateMetric(
        [
            Term("agent", (0, 1), Euclidean(), 1 / 512, "robot"),
            Term("block", (2, 3), Euclidean(), 1 / 512, "env"),
            Term("angle", (4,), Angle(), 1 / np.pi, "env"),
        ],
        dim=5,
    )


@settings(max_examples=60)
@given(vec(5), vec(5))
def test_state_metric_splits_robot_and_env_and_robot_gradient_matches(a, b):
    m = pusht_like_metric()
    assume(np.linalg.norm(a[:2] - b[:2]) > 1e-2)
    total = m.distance(a, b)
    assert total == pytest.approx(m.robot_distance(a, b) + m.env_distance(a, b))
    g = m.robot_gradient(a, b)
    assert np.all(g[2:] == 0)  # d_rob does not depend on the environment part
    assert np.allclose(g, numeric_grad(lambda x: m.robot_distance(x, b), a), atol=1e-7)


@settings(max_examples=60)
@given(vec(4), vec(4), st.floats(0.0, 1.0))
def test_interpolation_is_geodesic(a, b, s):
    """d(a, interp(a, b, s)) = s·d(a, b): what the curve projection's pruning relies on."""
    assume(np.linalg.norm(a) > 0.3 and np.linalg.norm(b) > 0.3)
    for m, x, y in (
        (Euclidean(), a, b),
        (Angle(), a, b),
        (AxialAngle(), a, b),
        (Quaternion(), unit(a), unit(b)),
    ):
        p = m.interpolate(x, y, s)
        assert m.distance(x, p) == pytest.approx(s * m.distance(x, y), abs=1e-6)


@settings(max_examples=60)
@given(vec(4), vec(4))
def test_pull_moves_toward_the_target(a, b):
    """pull is −∇(½ d²) of the unweighted metric: a + pull reaches b for flat metrics,
    and a small step along it reduces the distance for the quaternion."""
    assert np.allclose(a + Euclidean().pull(a, b), b)
    m = Angle()
    assert np.allclose(m.distance(a + m.pull(a, b), b), 0, atol=1e-9)
    assume(np.linalg.norm(a) > 0.3 and np.linalg.norm(b) > 0.3)
    q, p = unit(a), unit(b)
    d0 = Quaternion().distance(q, p)
    assume(d0 > 1e-2)
    step = unit(q + 0.1 * Quaternion().pull(q, p))
    assert Quaternion().distance(step, p) < d0
    # its length is the arc on S^3, half the rotation angle
    assert np.linalg.norm(Quaternion().pull(q, p)) == pytest.approx(d0 / 2, rel=1e-6)


def test_broadcast_to_many_states():
    m = pusht_like_metric()
    X = np.random.default_rng(0).uniform(0, 500, (3, 5))
    Y = np.random.default_rng(1).uniform(0, 500, (7, 5))
    D = m.pairwise(X, Y)
    assert D.shape == (3, 7)
    assert D[2, 4] == pytest.approx(m.distance(X[2], Y[4]))


def test_round_trip_through_dict():
    m = pusht_like_metric()
    assert metric_from_dict(m.to_dict()) == m
    for base in (Euclidean(), Quaternion(), Angle(period=1.0), AxialAngle(), Cosine()):
        assert metric_from_dict(base.to_dict()) == base


@pytest.mark.parametrize(
    "build, message",
    [
        (lambda: Term("x", (0,), Euclidean(), weight=0.0), "weight must be finite and > 0"),
        (lambda: Term("x", (0,), Euclidean(), role="other"), "role must be 'robot' or 'env'"),
        (lambda: Term("z", (0, 1), Cosine(), role="robot"), "cannot be a robot term"),
        (lambda: Term("q", (0, 1), Quaternion()), "quaternion needs 4 coordinates"),
        (lambda: StateMetric([Term("x", (3,), Euclidean())], dim=2), "out of range"),
        (
            lambda: StateMetric([Term("a", (0,), Euclidean()), Term("b", (0,), Euclidean())], 2),
            "robot terms may not share",
        ),
        (lambda: as_state_metric(pusht_like_metric(), 3), "built for 5-dim states"),
        (lambda: metric_from_dict({"type": "nope"}), "unknown type"),
        (lambda: Angle(period=-1), "period"),
    ],
)
def test_metric_errors(build, message):
    with pytest.raises(ValueError, match=message):
        build()
