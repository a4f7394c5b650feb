"""Appendix A: with progression + attraction, V = ½ d² never increases along the
flow and rollouts converge onto the demo and move along it to its end."""

import numpy as np
import pytest

from conftest import arc_demo
from gpi import GPIPolicy
from gpi.examples.y2d import rollout

DEMO = arc_demo(120)
END_ZONE = 115  # the last few samples: the progression fades to zero there


def starts(n=20, spread=0.5, seed=0):
    rng = np.random.default_rng(seed)
    return DEMO[rng.integers(5, 60, n)] + rng.normal(0, spread, (n, 2))


@pytest.mark.parametrize("lambda2", [0.2, 0.5, 1.0, 1.5])
def test_lyapunov_function_is_non_increasing(lambda2):
    p = GPIPolicy(k=1, lambda2=lambda2, projection="curve").fit([DEMO])
    for x0 in starts():
        xs = rollout(p, x0, 250)
        q = p.query(xs)
        V = 0.5 * q.distance[:, 0] ** 2
        away_from_end = q.index[1:, 0] < END_ZONE
        assert np.all((V[1:] - V[:-1])[away_from_end] <= 1e-12)
        assert q.distance[-1, 0] < 1e-6  # ends on the demo
        assert np.linalg.norm(xs[-1] - DEMO[-1]) < 1e-6  # ... and settles at its end


def test_discrete_attraction_closes_a_fraction_lambda2_of_the_gap():
    """Off a straight demo, d shrinks by exactly |1 − λ2| per step."""
    line = np.stack([np.linspace(0, 10, 101), np.zeros(101)], axis=1)
    for lam2 in (0.3, 0.5, 1.0, 1.7):
        p = GPIPolicy(k=1, lambda2=lam2).fit([line])
        xs = rollout(p, np.array([1.05, 0.8]), 6)
        d = np.abs(xs[:, 1])
        assert np.allclose(d[1:], abs(1 - lam2) * d[:-1], rtol=1e-9, atol=1e-12)


def test_progression_only_rollouts_stay_off_the_demo():
    p = GPIPolicy(k=1, lambda2=0.0, projection="curve").fit([DEMO])
    for x0 in starts():
        d0 = p.explain(x0)["distance"][0]
        q = p.query(rollout(p, x0, 250))
        assert q.distance[:, 0].min() > 0.9 * d0  # never pulled in


def test_rollouts_move_along_the_demo():
    p = GPIPolicy(k=1, projection="curve").fit([DEMO])
    q = p.query(rollout(p, DEMO[3] + [0.2, -0.3], 200))
    idx = q.index[:, 0]
    assert np.all(np.diff(idx) >= -1e-9)  # progress never goes backwards
    # once on the demo it advances about one sample per step, as demonstrated
    on = np.flatnonzero(q.distance[:, 0] < 1e-3)[0]
    steps = np.diff(idx[on : on + 40])
    assert np.allclose(steps, 1.0, atol=0.05)


def test_given_velocity_actions_behave_as_derived_tangents():
    actions = np.zeros_like(DEMO)
    actions[:-1] = np.diff(DEMO, axis=0)
    derived = GPIPolicy(k=1).fit([DEMO])
    given = GPIPolicy(k=1).fit([DEMO], [actions])
    for x0 in starts(5):
        assert np.allclose(rollout(derived, x0, 50), rollout(given, x0, 50))


def test_sample_projection_also_converges_near_the_demo():
    """Algorithm 1's nearest-sample κ: converges to within about one sample spacing."""
    p = GPIPolicy(k=1, projection="sample").fit([DEMO])
    spacing = np.linalg.norm(np.diff(DEMO, axis=0), axis=1).max()
    for x0 in starts(10):
        xs = rollout(p, x0, 250)
        assert np.linalg.norm(DEMO - xs[-1], axis=1).min() < spacing
