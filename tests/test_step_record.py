"""The runtime's per-step record: what each step actually ran, and that it sums to the
action (the recordings and overlays read it)."""

import numpy as np
import pytest

from conftest import arc_demo
from gpi import GPIPolicy, GPIRuntime, RuntimeOptions


def demos(n=6):
    return [arc_demo(40) + [0.0, 0.3 * i] for i in range(n)]


@pytest.fixture
def policy():
    return GPIPolicy(k=3).fit(demos())


def closed_loop(rt, x0, steps=12, seed=0):
    rt.reset(seed=seed)
    x, recs, acts = np.array(x0, float)[None], [], []
    for _ in range(steps):
        u = rt.step(x)
        recs.append(rt.last_record)
        acts.append(u)
        x = x + u
    return recs, acts


def test_plain_record_equals_explain_of_the_observation(policy):
    rt = GPIRuntime(policy, record=True)
    rt.reset(seed=0)
    x = np.array([[1.0, 0.7]])
    u = rt.step(x)
    r = rt.last_record.row(0)
    e = policy.explain(x[0])
    for key in ("demo", "index", "distance", "weight", "progression", "attraction"):
        np.testing.assert_array_equal(r[key], e[key])
    np.testing.assert_array_equal(r["action"], u[0])
    np.testing.assert_array_equal(r["query"], x[0])
    assert r["queried"] and r["excluded"].size == 0


def test_record_is_off_by_default_and_does_not_change_actions(policy):
    opts = RuntimeOptions(noise_start=0.05, noise_end=0.001, noise_steps=5, horizon=3,
                          suppress_steps=2)  # fmt: skip
    plain = GPIRuntime(policy, opts)
    _, a = closed_loop(plain, [1.0, 0.7])
    assert plain.last_record is None
    _, b = closed_loop(GPIRuntime(policy, opts, record=True), [1.0, 0.7])
    np.testing.assert_array_equal(np.array(a), np.array(b))


@pytest.mark.parametrize("mode", ["ours", "authors"])
def test_record_sums_to_the_action_under_noise_horizon_and_suppression(policy, mode):
    opts = RuntimeOptions(noise_start=0.05, noise_end=0.001, noise_steps=5, horizon=3,
                          suppress_steps=2, horizon_mode=mode)  # fmt: skip
    recs, acts = closed_loop(GPIRuntime(policy, opts, record=True), [1.0, 0.7])
    d = policy.demos_
    for t, (rec, u) in enumerate(zip(recs, acts)):
        r = rec.row(0)
        assert r["t"] == t and bool(r["queried"]) == (t % 3 == 0)
        used = r["demo"] >= 0
        total = np.sum(r["weight"][used, None] * (r["progression"] + r["attraction"])[used], 0)
        np.testing.assert_allclose(total, u[0], atol=1e-12)
        np.testing.assert_array_equal(r["action"], u[0])
        if r["queried"] and t > 0:  # noise: the search ran from a perturbed state
            assert r["excluded"].size > 0  # suppression (and the authors' followed states)
    # κ advances one sample per followed step, on the demos the query planned
    q, f1, f2 = (recs[i].row(0) for i in (3, 4, 5))
    used = q["demo"] >= 0
    np.testing.assert_array_equal(f1["demo"][used], q["demo"][used])
    ends = (d.lengths[q["demo"][used]] - 1).astype(float)
    np.testing.assert_allclose(f1["index"][used], np.minimum(q["index"][used] + 1, ends))
    np.testing.assert_allclose(f2["index"][used], np.minimum(q["index"][used] + 2, ends))


def test_noise_shows_in_the_recorded_query(policy):
    opts = RuntimeOptions(noise_start=0.1, noise_end=0.01, noise_steps=5)
    rt = GPIRuntime(policy, opts, record=True)
    rt.reset(seed=3)
    x = np.array([[1.0, 0.7]])
    rt.step(x)
    r = rt.last_record.row(0)
    assert not np.allclose(r["query"], x[0])
    np.testing.assert_array_equal(rt.last_input[0], r["query"])
    e = policy.explain(r["query"])  # the record is the answer at the state it searched
    np.testing.assert_array_equal(r["weight"], e["weight"])
