"""The composition that chooses (issue 40): mode-seeking over demos that disagree,
commitment with a margin, and stall escape, each an option of the one composition."""

from __future__ import annotations

import numpy as np
import pytest

from gpi import GPIPolicy
from gpi.flows import mode_weights
from gpi.runtime import GPIRuntime, RuntimeOptions


def _fork(n: int = 41) -> list[np.ndarray]:
    """Two demos that share a start and split at x = 1: one goes up, one down."""
    x = np.linspace(0.0, 1.0, n)
    common = np.c_[x, np.zeros(n)]
    up = np.r_[common, np.c_[1.0 + x[1:], x[1:]]]
    down = np.r_[common, np.c_[1.0 + x[1:], -x[1:]]]
    return [up, down]


def _policy(composition: str, **kw) -> GPIPolicy:
    return GPIPolicy(k=2, beta=1.0, lambda1=1.0, lambda2=0.5, composition=composition,
                     backend="numpy", **kw).fit(_fork())  # fmt: skip


def test_between_two_modes_mode_seeking_follows_one_and_averaging_gives_the_average():
    """At a query between the branches (equally near both), averaging composes the
    known average (the vertical pushes cancel); mode-seeking follows one branch,
    its own flow exactly, never the average, and a rollout leaves the midline."""
    x = np.array([1.5, 0.0])
    avg, mode = _policy("average"), _policy("mode")
    e = avg.explain(x)
    flows = e["progression"] + e["attraction"]
    assert np.allclose(e["weight"], 0.5)
    np.testing.assert_allclose(avg.act(x), 0.5 * flows[0] + 0.5 * flows[1])
    assert abs(avg.act(x)[1]) < 1e-9  # up and down cancel
    m = mode.explain(x)
    a = mode.act(x)
    assert sorted(m["weight"].tolist()) == [0.0, 1.0]
    chosen = int(np.argmax(m["weight"]))
    np.testing.assert_allclose(a, flows[chosen])
    assert abs(a[1]) > 0.01  # a branch's push, not the cancelled average
    # rolled out: the average goes straight between the branches, the mode takes one
    for policy, off_the_midline in ((mode, True), (avg, False)):
        s = x.copy()
        for _ in range(10):
            s = s + policy.act(s)
        assert (abs(s[1]) > 0.1) == off_the_midline, (policy.composition, s)


def test_demos_that_agree_are_averaged_as_before():
    """Where the K demos' progressions agree (the shared stretch), mode-seeking is the
    average: the composition changes only where the demos disagree."""
    x = np.array([0.4, 0.02])
    np.testing.assert_array_equal(_policy("mode").act(x), _policy("average").act(x))


def test_mode_weights_groups_by_agreement_and_keeps_the_heaviest():
    w = np.array([0.3, 0.3, 0.4])
    P = np.array([[1.0, 0.0], [0.9, 0.1], [-1.0, 0.0]])
    # demos 0 and 1 agree (0.6 together) against demo 2 (0.4): 0 and 1, renormalised
    np.testing.assert_allclose(mode_weights(w, P, 0.5), [0.5, 0.5, 0.0])
    # a demo with no progression (at its end) joins the chosen mode
    P0 = np.array([[1.0, 0.0], [0.0, 0.0], [-1.0, 0.0]])
    np.testing.assert_allclose(mode_weights(np.array([0.5, 0.2, 0.3]), P0, 0.5),
                               [0.5 / 0.7, 0.2 / 0.7, 0.0])  # fmt: skip
    # agreement is transitive (0–1 and 1–2 agree, 0–2 do not): one mode
    Pc = np.array([[1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    np.testing.assert_allclose(mode_weights(w, Pc, 0.6), w)


def test_mode_composition_is_an_option_of_the_policy_file(tmp_path):
    """The option saves and loads with the policy; files from before read "average"."""
    p = _policy("mode", )
    p.save(tmp_path / "m.npz")
    q = GPIPolicy.load(tmp_path / "m.npz")
    assert q.composition == "mode" and q.mode_agreement == 0.5
    x = np.array([1.5, 0.0])
    np.testing.assert_array_equal(q.act(x), p.act(x))
    with pytest.raises(ValueError, match="composition: expected one of"):
        GPIPolicy(composition="vote").fit(_fork())
    with pytest.raises(ValueError, match=r"mode_agreement: expected a cosine in \[-1, 1\]"):
        GPIPolicy(mode_agreement=2.0).fit(_fork())


def _parallel() -> list[np.ndarray]:
    """Two parallel demos 0.2 apart, both going right."""
    x = np.linspace(0.0, 2.0, 81)
    return [np.c_[x, np.full_like(x, 0.1)], np.c_[x, np.full_like(x, -0.1)]]


def test_commitment_keeps_the_dominant_demo_through_near_ties():
    """Queries that alternate a hair nearer to one demo, then the other: without a
    margin the dominant demo flips at every query; with one it stays, and the
    counts reach the episode's record."""
    policy = GPIPolicy(k=2, beta=3.0, backend="numpy").fit(_parallel())
    obs = [np.array([0.1 + 0.02 * t, 0.004 * (-1) ** t]) for t in range(20)]
    counts = {}
    for margin in (0.0, 0.5):
        rt = GPIRuntime(policy, RuntimeOptions(commit_margin=margin))
        rt.reset(seed=0)
        tops = []
        for o in obs:
            rt.step(o)
            q = rt.last_query
            tops.append(int(q.demo[0, np.argmax(q.weight[0])]))
        counts[margin] = rt.episode_counts(0)["dominant_switches"]
        if margin:
            assert len(set(tops)) == 1
    assert counts[0.0] == len(obs) - 1 and counts[0.5] == 0


def test_commitment_brings_back_the_dominant_demo_from_outside_the_k_nearest():
    """With K = 1 the last dominant demo is not among the results once the other is
    nearer; within the margin it is searched for on its own and kept."""
    policy = GPIPolicy(k=1, beta=1.0, backend="numpy").fit(_parallel())
    rt = GPIRuntime(policy, RuntimeOptions(commit_margin=2.0))  # 2 demo steps: 0.05
    rt.reset(seed=0)
    rt.step(np.array([0.5, 0.02]))  # nearer the upper demo
    assert rt.last_query.demo[0, 0] == 0
    rt.step(np.array([0.52, -0.02]))  # a hair nearer the lower one: kept on the upper
    assert rt.last_query.demo[0, 0] == 0
    rt.step(np.array([0.54, -0.4]))  # clearly nearer the lower one: it takes over
    assert rt.last_query.demo[0, 0] == 1


def test_stall_escape_leaves_the_stuck_stretch_and_takes_another_demo():
    """A wall at x = 1 stops the state on the demo it follows (which goes on to
    x = 2): the state stalls while the actions ask for motion. Without escape it stays
    stuck; with it, that demo's states near κ are left out, the policy takes the
    other demo (which turns up before the wall) and reaches its end."""
    n = 41
    x = np.linspace(0.0, 2.0, n)
    straight = np.c_[x, np.zeros(n)]  # blocked by the wall
    t = np.linspace(0.0, 1.0, n)
    turn = np.r_[np.c_[0.9 * t[:-1], 0.05 + 0 * t[:-1]], np.c_[np.full(n, 0.9), 0.05 + t]]
    policy = GPIPolicy(k=1, beta=1.0, lambda1=1.0, lambda2=0.5, backend="numpy").fit(
        [straight, turn]
    )

    def rollout(opts: RuntimeOptions):
        rt = GPIRuntime(policy, opts)
        rt.reset(seed=0)
        s = np.array([0.5, 0.0])
        for _ in range(150):
            s = s + rt.step(s)
            s[0] = min(s[0], 1.0)  # the wall
        return s, rt.episode_counts(0)

    stuck, counts = rollout(RuntimeOptions(stall_steps=5))
    assert counts["stalls"] >= 1
    assert np.linalg.norm(stuck - turn[-1]) < 0.1  # it escaped to the turning demo
    blocked, counts_off = rollout(RuntimeOptions())
    assert "stalls" not in counts_off
    assert abs(blocked[0] - 1.0) < 1e-9 and abs(blocked[1]) < 0.05  # pinned at the wall


def test_the_options_are_checked():
    with pytest.raises(ValueError, match="commit_margin: expected a finite number >= 0"):
        RuntimeOptions(commit_margin=-1.0)
    with pytest.raises(ValueError, match="stall_ratio: expected a fraction in"):
        RuntimeOptions(stall_ratio=0.0)
    with pytest.raises(ValueError, match="stall_steps: expected an integer >= 0"):
        RuntimeOptions(stall_steps=-2)
