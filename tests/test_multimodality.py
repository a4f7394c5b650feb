"""Figure 2: on the Y, each start follows its own side's branch; nothing ends in the gap."""

import numpy as np
import pytest

from gpi import GPIPolicy
from gpi.examples.y2d import DEFAULT_STARTS, classify_end, rollout, y_demos


@pytest.fixture(scope="module")
def policy():
    return GPIPolicy().fit(y_demos())  # the defaults: k=3, beta=1, lambda1=1, lambda2=0.5


def test_starts_on_one_side_end_on_that_branch(policy):
    tol = policy.distance_unit_
    for x0 in DEFAULT_STARTS:
        branch, d = classify_end(policy, rollout(policy, x0, 150)[-1], tol)
        assert branch == ("left" if x0[0] < 0 else "right")
        assert d < 1e-6


def test_no_rollout_ends_in_the_gap(policy):
    rng = np.random.default_rng(3)
    tol = policy.distance_unit_
    for x0 in rng.uniform([-1.5, -1.3], [1.5, 1.2], (80, 2)):
        branch, _ = classify_end(policy, rollout(policy, x0, 150)[-1], tol)
        assert branch in ("left", "right"), f"start {x0} ended in the {branch}"
        if abs(x0[0]) > 0.15:  # outside the thin boundary region around x = 0
            assert branch == ("left" if x0[0] < 0 else "right"), f"start {x0}"


def test_weights_are_near_half_only_at_the_boundary(policy):
    e = policy.explain(np.array([0.0, 0.5]))
    assert np.allclose(e["weight"], 0.5)
    e = policy.explain(np.array([0.4, 0.5]))
    assert e["demo"][0] == 1 and e["weight"][0] > 0.99


def test_progression_only_drifts_into_the_gap():
    """The paper's point (c): without attraction, rollouts off the demos stay off them."""
    p = GPIPolicy(lambda2=0.0).fit(y_demos())
    ends = [classify_end(p, rollout(p, x0, 150)[-1], p.distance_unit_)[0] for x0 in DEFAULT_STARTS]
    assert ends.count("gap") == len(ends)
