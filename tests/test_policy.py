import numpy as np
import pytest

from conftest import arc_demo
from gpi import (
    Angle,
    Constant,
    DemoError,
    Euclidean,
    Exponential,
    GPIPolicy,
    NotFittedError,
    StateMetric,
    Term,
)
from gpi.examples.y2d import y_demos


def random_demos(rng, n_demos=5, T=30, n=3):
    return [
        np.cumsum(rng.normal(0, 0.1, (T, n)), axis=0) + rng.normal(0, 2, n) for _ in range(n_demos)
    ]


@pytest.mark.parametrize("projection", ["sample", "curve"])
def test_explain_returns_exactly_the_terms_act_sums(rng, projection):
    demos = random_demos(rng)
    p = GPIPolicy(k=3, projection=projection).fit(demos)
    for x in rng.normal(0, 2, (20, 3)):
        e = p.explain(x)
        K = len(e["demo"])
        assert K == 3 and e["progression"].shape == (K, 3) and e["attraction"].shape == (K, 3)
        total = np.sum(e["weight"][:, None] * (e["progression"] + e["attraction"]), axis=0)
        assert np.allclose(p.act(x), total, rtol=0, atol=1e-12)
        assert np.allclose(e["action"], p.act(x))
        assert e["weight"].sum() == pytest.approx(1.0)
        assert np.all(np.diff(e["distance"]) >= 0)
        assert len(set(e["demo"].tolist())) == K  # K distinct demos, not K states


def test_distance_is_min_over_each_demo_and_topk_is_over_demos(rng):
    demos = random_demos(rng, n_demos=6)
    p = GPIPolicy(k=4, projection="sample").fit(demos)
    x = rng.normal(0, 2, 3)
    per_demo = np.array([np.linalg.norm(d - x, axis=1).min() for d in demos])
    e = p.explain(x)
    assert e["demo"].tolist() == np.argsort(per_demo)[:4].tolist()
    assert np.allclose(e["distance"], np.sort(per_demo)[:4])
    for i, idx in zip(e["demo"], e["index"]):
        assert idx == np.argmin(np.linalg.norm(demos[i] - x, axis=1))
    # progression is the demo's tangent at kappa, attraction the gap x'_kappa - x'
    i, t = int(e["demo"][0]), int(e["index"][0])
    assert np.allclose(e["progression"][0], demos[i][t + 1] - demos[i][t])
    assert np.allclose(e["attraction"][0], 0.5 * (demos[i][t] - x))
    # ... which is the paper's unit gradient scaled by the distance: a = −λ2·d·∇d
    assert np.allclose(e["attraction"], -0.5 * e["distance"][:, None] * e["gradient"])
    assert np.allclose(np.linalg.norm(e["gradient"], axis=1), 1.0)


def test_act_batch_equals_calls_of_act(rng):
    p = GPIPolicy().fit(random_demos(rng))
    X = rng.normal(0, 2, (25, 3))
    assert np.array_equal(p.act_batch(X), np.stack([p.act(x) for x in X]))


def test_curve_projection_is_the_nearest_point_on_the_polyline(rng):
    demo = rng.normal(0, 1, (12, 2)).cumsum(axis=0)  # a coarse, kinked polyline
    p = GPIPolicy(k=1, projection="curve", precision="float64").fit([demo])
    dense = np.concatenate(
        [demo[j] + np.linspace(0, 1, 2001)[:, None] * (demo[j + 1] - demo[j]) for j in range(11)]
    )
    for x in rng.normal(0, 3, (30, 2)):
        e = p.explain(x)
        exact = np.linalg.norm(dense - x, axis=1).min()
        assert e["distance"][0] == pytest.approx(exact, abs=1e-3)
        assert e["distance"][0] <= np.linalg.norm(demo - x, axis=1).min() + 1e-12
        j, s = int(np.floor(e["index"][0])), e["index"][0] % 1
        on_curve = demo[j] + s * (demo[min(j + 1, 11)] - demo[j])
        assert np.allclose(e["point"][0], on_curve)


def test_curve_projection_makes_the_gap_orthogonal_to_the_segment(rng):
    demo = arc_demo(40)
    p = GPIPolicy(k=1, projection="curve", precision="float64").fit([demo])
    for x in demo[5:30] + rng.normal(0, 0.3, (25, 2)):
        e = p.explain(x)
        j, s = int(np.floor(e["index"][0])), e["index"][0] % 1
        if 1e-6 < s < 1 - 1e-6:
            gap = e["point"][0] - x
            seg = demo[j + 1] - demo[j]
            assert abs(gap @ seg) < 1e-8 * np.linalg.norm(seg)


def test_curve_projection_with_a_weighted_composite_metric(rng):
    """Golden-section path: pusht-like metric with a wrapped angle."""
    metric = StateMetric(
        [
            Term("agent", (0, 1), Euclidean(), 1.0, "robot"),
            Term("block", (2, 3), Euclidean(), 0.5, "env"),
            Term("angle", (4,), Angle(), 0.3, "env"),
        ],
        dim=5,
    )
    T = 15
    demo = np.cumsum(rng.normal(0, 0.3, (T, 5)), axis=0)
    demo[:, 4] = np.mod(np.linspace(6.0, 7.0, T), 2 * np.pi)  # crosses the 0/2π wrap
    p = GPIPolicy(k=1, projection="curve", metric=metric, actuated=[0, 1]).fit([demo])
    s = np.linspace(0, 1, 4001)[:, None]
    dense = np.concatenate(
        [metric.interpolate(demo[j], demo[j + 1], s[:, 0]) for j in range(T - 1)]
    )
    for x in demo[3:12] + rng.normal(0, 0.4, (9, 5)):
        exact = metric.distance(x, dense).min()
        assert p.explain(x)["distance"][0] == pytest.approx(exact, abs=1e-4)


def test_k1_follows_the_nearest_demo():
    demos = y_demos()
    both = GPIPolicy(k=1).fit(demos)
    for x in np.random.default_rng(1).uniform(-1.2, 1.2, (30, 2)):
        i = int(both.explain(x)["demo"][0])
        alone = GPIPolicy(k=1).fit([demos[i]])
        assert np.allclose(both.act(x), alone.act(x), atol=1e-12)


def test_large_beta_equals_k1(rng):
    demos = random_demos(rng, n_demos=6)
    hot = GPIPolicy(k=4, beta=1e9).fit(demos)
    one = GPIPolicy(k=1).fit(demos)
    for x in rng.normal(0, 2, (20, 3)):
        assert np.allclose(hot.act(x), one.act(x), atol=1e-12)


def test_adding_a_demo_changes_actions_near_it_only(rng):
    demos = [arc_demo(40) + [0, off] for off in (0.0, 0.5, 1.0, 1.5)]
    p = GPIPolicy(k=2).fit(demos)
    far = np.array([[0.5, 0.7], [1.5, 1.0], [2.5, 2.5]])
    near = np.array([[10.0, 10.1], [10.5, 10.4]])
    before_far, before_near = p.act_batch(far), p.act_batch(near)
    new = np.stack([np.linspace(10, 11, 20), np.linspace(10, 11, 20)], axis=1)
    p.add([new])
    assert p.demos_.n_episodes == 5
    assert np.array_equal(p.act_batch(far), before_far)
    assert not np.allclose(p.act_batch(near), before_near)
    refit = GPIPolicy(k=2).fit(demos + [new])
    refit.distance_unit_ = p.distance_unit_
    assert np.allclose(refit.act_batch(near), p.act_batch(near))


def test_add_refuses_mixed_action_units():
    p = GPIPolicy().fit([arc_demo(10)], [np.ones((10, 2))])
    with pytest.raises(DemoError, match="actions: the fitted demos use given actions"):
        p.add([arc_demo(10)])


def test_schedules_act_on_distance():
    demo = arc_demo(30)
    lam1 = Exponential(near=1.0, far=0.0, scale=2.0)
    lam2 = Exponential(near=0.1, far=1.0, scale=2.0)
    p = GPIPolicy(k=1, lambda1=lam1, lambda2=lam2, projection="sample").fit([demo])
    near, far = p.explain(demo[10] + [0, 0.01]), p.explain(demo[10] + [0, 5.0])
    ratio = lambda e: np.linalg.norm(e["progression"][0]) / np.linalg.norm(e["attraction"][0])
    assert ratio(near) > ratio(far)  # progression dominates near, attraction far
    du = far["distance"][0] / p.distance_unit_
    assert np.allclose(far["attraction"][0], lam2(du) * (far["point"][0] - (demo[10] + [0, 5.0])))


def test_given_actions_are_the_progression_in_their_units():
    demo = arc_demo(20)
    actions = np.full((20, 2), 3.0)
    p = GPIPolicy(k=1, projection="sample", stop_at_end=False, lambda2=0.0).fit([demo], [actions])
    assert np.allclose(p.act(demo[-1]), [3.0, 3.0])
    p2 = GPIPolicy(k=1, projection="sample", lambda2=0.0).fit([demo], [actions])
    assert np.allclose(p2.act(demo[-1]), 0.0)  # stop_at_end: the demo ends there


@pytest.mark.parametrize("projection", ["sample", "curve"])
def test_save_load_round_trip_gives_identical_actions(tmp_path, rng, projection):
    metric = StateMetric(
        [Term("pos", (0, 1), Euclidean(), 2.0, "robot"), Term("ang", (2,), Angle(), 0.5, "env")], 3
    )
    p = GPIPolicy(
        k=2,
        beta=3.0,
        lambda1=Exponential(1.0, 0.2, 4.0),
        lambda2=0.7,
        metric=metric,
        actuated=[0, 1],
        projection=projection,
    ).fit(random_demos(rng, n=3))
    path = tmp_path / "policy.npz"
    p.save(path)
    q = GPIPolicy.load(path)
    X = rng.normal(0, 2, (15, 3))
    assert np.array_equal(p.act_batch(X), q.act_batch(X))
    assert q.get_config() == p.get_config()
    assert q.distance_unit_ == p.distance_unit_
    # the file holds no pickled objects
    with np.load(path, allow_pickle=False) as z:
        assert all(z[k].dtype != object for k in z.files)


def test_save_is_atomic_and_load_rejects_non_policies(tmp_path):
    p = GPIPolicy().fit([arc_demo(10)])
    path = tmp_path / "p.npz"
    p.save(path)
    assert [f.name for f in tmp_path.iterdir()] == ["p.npz"]  # no temp file left behind
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="not a readable npz"):
        GPIPolicy.load(bad)
    np.savez(tmp_path / "pickled.npz", a=np.array([{"x": 1}], dtype=object))
    with pytest.raises(ValueError, match="without pickle"):
        GPIPolicy.load(tmp_path / "pickled.npz")
    np.savez(tmp_path / "plain.npz", a=np.zeros(3))
    with pytest.raises(ValueError, match="not a gpi file"):
        GPIPolicy.load(tmp_path / "plain.npz")
    with pytest.raises(FileNotFoundError):
        GPIPolicy.load(tmp_path / "missing.npz")


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"k": 0}, "k: expected an integer >= 1"),
        ({"k": 2.5}, "k: expected an integer >= 1"),
        ({"beta": 0.0}, "beta: expected a finite number > 0"),
        ({"beta": -1.0}, "beta: expected a finite number > 0"),
        ({"lambda1": -0.1}, "lambda1: expected a finite number >= 0"),
        ({"lambda2": -1.0}, "lambda2: expected a finite number >= 0"),
        ({"lambda1": {"type": "exponential", "near": -1, "far": 0, "scale": 1}}, "lambda1.near"),
        ({"projection": "spline"}, "projection: expected one of"),
        ({"distance_unit": 0}, "distance_unit: expected 'step' or a number > 0"),
        ({"metric": "euclidean"}, "metric: expected a gpi Metric"),
        ({"stationary_tol": -0.5}, "stationary_tol: expected a finite number >= 0"),
    ],
)
def test_bad_parameters_raise_naming_the_argument(kwargs, message):
    with pytest.raises(ValueError, match=message):
        GPIPolicy(**kwargs).fit([np.zeros((3, 2))])


def test_negative_constant_schedule_raises():
    with pytest.raises(ValueError, match="value: expected a finite number >= 0"):
        Constant(-1.0)


def test_bad_queries_raise():
    p = GPIPolicy()
    with pytest.raises(NotFittedError, match="not fitted"):
        p.act(np.zeros(2))
    p.fit([arc_demo(10)])
    with pytest.raises(ValueError, match=r"x: expected shape \(2,\), got \(3,\)"):
        p.act(np.zeros(3))
    with pytest.raises(ValueError, match="x: contains NaN or inf"):
        p.act(np.array([np.nan, 0.0]))
    with pytest.raises(ValueError, match="x: contains NaN or inf"):
        p.explain(np.array([np.inf, 0.0]))
    with pytest.raises(ValueError, match=r"X: expected shape \(B, 2\)"):
        p.act_batch(np.zeros(2))
    with pytest.raises(ValueError, match=r"metric: built for"):
        GPIPolicy(metric=StateMetric([Term("a", (0,), Euclidean())], 1)).fit([arc_demo(10)])


def test_unobserved_action_coordinates_get_no_attraction_and_gains_convert_units(rng, tmp_path):
    """Actions of 3 coordinates over a 2-D state: action 0 drives nothing observed
    (None), actions 1, 2 drive states 1, 0 with gains 2 and 0.5 (state → action units)."""
    pytest.importorskip("numba")
    states = random_demos(rng, n_demos=4, T=20, n=2)
    actions = [rng.normal(size=(len(s), 3)) for s in states]
    kw = dict(k=2, lambda2=0.7, actuated=[None, 1, 0], attraction_gain=[5.0, 2.0, 0.5])
    p = GPIPolicy(backend="numpy", **kw).fit(states, actions)
    X = rng.normal(0, 2, (10, 2))
    for x in X:
        e = p.explain(x)
        pull = e["point"] - x  # Euclidean robot pull, state units
        np.testing.assert_allclose(e["attraction"][:, 0], 0.0)
        np.testing.assert_allclose(e["attraction"][:, 1], 0.7 * 2.0 * pull[:, 1], atol=1e-12)
        np.testing.assert_allclose(e["attraction"][:, 2], 0.7 * 0.5 * pull[:, 0], atol=1e-12)
        assert e["gradient"][:, 0].tolist() == [0.0, 0.0]
    compiled = GPIPolicy(backend="blocks", **kw).fit(states, actions)
    np.testing.assert_allclose(compiled.act_batch(X), p.act_batch(X), atol=1e-9)
    p.save(tmp_path / "p.npz")
    again = GPIPolicy.load(tmp_path / "p.npz")
    assert again.get_params()["actuated"] == [None, 1, 0]
    np.testing.assert_array_equal(again.act_batch(X), p.act_batch(X))
    with pytest.raises(DemoError, match="cannot be derived"):
        GPIPolicy(actuated=[None, 1]).fit(states)
    with pytest.raises(ValueError, match="attraction_gain: 2 values for 3"):
        GPIPolicy(actuated=[None, 1, 0], attraction_gain=[1.0, 1.0]).fit(states, actions)
    with pytest.raises(ValueError, match="attraction_gain: expected"):
        GPIPolicy(attraction_gain=[-1.0]).fit(states, actions)
    with pytest.raises(ValueError, match="every entry is None"):
        GPIPolicy(actuated=[None, None]).fit(states, [a[:, :2] for a in actions])


def _pause_then_go_demo():
    """A 2-D demo that moves right, stands still for 6 steps (the command says wait,
    then "go up" on the pause's last step, as an expert that waits out a timer), then
    goes up: states (T, 2), actions (T, 2)."""
    right = np.c_[np.arange(5) * 0.1, np.zeros(5)]
    pause = np.repeat(right[-1:] + [0.1, 0.0], 6, axis=0)
    up = pause[-1] + np.c_[np.zeros(5), 0.1 * np.arange(1, 6)]
    states = np.vstack([right, pause, up])
    actions = np.vstack([np.tile([0.1, 0.0], (5, 1)), np.zeros((5, 2)), [[0.0, 0.1]],
                         np.tile([0.0, 0.1], (5, 1))])  # fmt: skip
    return states, actions


@pytest.mark.parametrize("backend", ["numpy", "blocks"])
def test_stationary_tol_leaves_a_pause_the_way_the_demo_did(backend, tmp_path):
    """At a pause, the nearest demo state is one of several identical ones whose command
    is "wait": x <- x + pi(x) stalls there for ever. With stationary_tol the pause's
    states take the command it ended with, and the rollout reaches the demo's end."""
    if backend == "blocks":
        pytest.importorskip("numba")
    states, actions = _pause_then_go_demo()
    kw = dict(k=1, lambda2=0.5, projection="sample", backend=backend)

    def rollout(policy, steps=40):
        x = states[0].copy()
        for _ in range(steps):
            x = x + policy.act(x)
        return x

    plain = GPIPolicy(**kw).fit([states], [actions])
    assert plain.tangent_actions_ is plain.demos_.actions  # off: the demos' own commands
    assert rollout(plain)[1] < 0.05  # stalls at the pause
    leave = GPIPolicy(stationary_tol=0.5, **kw).fit([states], [actions])
    np.testing.assert_allclose(leave.tangent_actions_[5:11], np.tile([0.0, 0.1], (6, 1)))
    np.testing.assert_allclose(leave.tangent_actions_[:5], actions[:5], atol=1e-7)  # as given
    np.testing.assert_allclose(rollout(leave), states[-1], atol=0.02)  # reaches the end
    # saved and loaded, it acts the same; set_params switches it off again
    leave.save(tmp_path / "p.npz")
    again = GPIPolicy.load(tmp_path / "p.npz")
    X = states + 0.01
    np.testing.assert_array_equal(again.act_batch(X), leave.act_batch(X))
    leave.set_params(stationary_tol=0.0)
    np.testing.assert_array_equal(leave.act_batch(X), plain.act_batch(X))


def test_stationary_runs_are_anchored_at_their_first_state_and_stop_before_the_end():
    from gpi.policy import stationary_run_ends

    # a slow drift of 0.3 per step: with tol 0.5 a run holds two states, not the drift
    x = np.c_[np.r_[0.0, 0.3, 0.6, 0.9, 1.2, 1.5, 1.5, 1.5]]
    ends = stationary_run_ends(x, np.array([0]), np.array([8]), Euclidean(), 0.5)
    assert ends.tolist() == [1, 1, 3, 3, 6, 6, 6, 7]  # the last state keeps its own
    two = stationary_run_ends(np.r_[x, x], np.array([0, 8]), np.array([8, 16]), Euclidean(), 0.5)
    assert two.tolist() == ends.tolist() + (ends + 8).tolist()  # runs never cross demos
