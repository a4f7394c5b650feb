import numpy as np
import pytest

from conftest import arc_demo
from gpi import GPIPolicy, GPIRuntime, RuntimeOptions
from gpi.examples.y2d import y_demos


def demos(n=6):
    return [arc_demo(40) + [0.0, 0.3 * i] for i in range(n)]


@pytest.fixture
def policy():
    return GPIPolicy(k=3).fit(demos())


def run(rt, X0, steps=15, seed=0):
    """Closed loop x ← x + u over `steps` with the runtime; returns the actions."""
    rt.reset(seed=seed)
    X = np.array(X0, dtype=float)
    out = []
    for _ in range(steps):
        u = rt.step(X)
        out.append(u)
        X = X + u
    return np.array(out)


def test_defaults_are_the_pure_policy(policy):
    rt = GPIRuntime(policy)
    x = np.array([1.0, 0.7])
    assert np.array_equal(rt.step(x), policy.act(x))


STOCHASTIC = RuntimeOptions(noise_start=0.1, noise_end=0.001, noise_steps=10, subsample=0.5)


def test_same_seed_same_actions_and_other_seed_other_actions(policy):
    rt = GPIRuntime(policy, STOCHASTIC)
    a, b = run(rt, [1.0, 0.7], seed=7), run(rt, [1.0, 0.7], seed=7)
    assert np.array_equal(a, b)
    assert not np.allclose(a, run(rt, [1.0, 0.7], seed=8))


# an action horizon: the envs follow their plans together (one batched computation of
# the flows), each as it would alone
PLANNED = RuntimeOptions(noise_start=0.1, noise_end=0.001, noise_steps=10, horizon=4,
                         plan_rate=1.5)  # fmt: skip


@pytest.mark.parametrize("options", [STOCHASTIC, PLANNED], ids=["stochastic", "horizon"])
def test_envs_are_independent_of_batch_size(policy, options):
    X0 = np.array([[1.0, 0.7], [0.5, 0.2], [2.0, 1.5]])
    batched = GPIRuntime(policy, options, n_envs=3)
    batched.reset(seed=[11, 12, 13])
    X, acts = X0.copy(), []
    for _ in range(10):
        u = batched.step(X)
        acts.append(u)
        X = X + u
    acts = np.array(acts)
    for b in range(3):
        single = GPIRuntime(policy, options, n_envs=1)
        single.reset(seed=[11 + b])
        X1, got = X0[b : b + 1].copy(), []
        for _ in range(10):
            u = single.step(X1)
            got.append(u[0])
            X1 = X1 + u
        assert np.array_equal(np.array(got), acts[:, b])


def test_smoothing_is_first_order(policy):
    alpha = 0.3
    rt = GPIRuntime(policy, RuntimeOptions(smoothing=alpha))
    xs = [np.array([1.0, 0.7]), np.array([1.2, 0.9]), np.array([1.5, 1.0])]
    prev = None
    for x in xs:
        u = rt.step(x)
        raw = policy.act(x)
        want = raw if prev is None else alpha * raw + (1 - alpha) * prev
        assert np.allclose(u, want)
        prev = u


def test_suppression_excludes_recent_pairs(policy):
    M = 3
    rt = GPIRuntime(policy, RuntimeOptions(suppress_steps=M))
    rt.reset(seed=0)
    x = np.array([1.0, 0.65])
    recent = []
    for _ in range(6):  # the same query repeatedly: each step must pick other states
        rt.step(x)
        q = rt.last_query
        used = set(np.rint(q.index[0] + policy.demos_.starts[q.demo[0]]).astype(int).tolist())
        for earlier in recent[-M:]:
            assert not used & earlier
        recent.append(used)
    # without suppression the same query gives the same pairs
    plain = GPIRuntime(policy)
    plain.step(x)
    first = plain.last_query.index.copy()
    plain.step(x)
    assert np.array_equal(plain.last_query.index, first)


@pytest.mark.parametrize("M", [1, 3, 20])
def test_suppression_excludes_exactly_the_last_m_queries_states(policy, M):
    """The memory keeps the states of the last M queries, oldest forgotten first, as it
    grows (the memory starts small) and once it is full."""
    rt = GPIRuntime(policy, RuntimeOptions(suppress_steps=M), record=True)
    rt.reset(seed=0)
    x = np.array([1.0, 0.65])
    used = []
    for t in range(M + 12):
        rt.step(x + 0.01 * np.sin(t))
        q = rt.last_query
        want = set().union(*used[max(0, t - M) :]) if t else set()
        assert set(rt.last_record.excluded[0].tolist()) == want, t
        flat = np.rint(q.index[0] + policy.demos_.starts[q.demo[0]]).astype(int)
        assert not set(flat.tolist()) & want
        used.append(set(flat.tolist()))


def test_subsampling_masks_demos(policy):
    rt = GPIRuntime(policy, RuntimeOptions(subsample_count=2))
    seen = set()
    for seed in range(12):
        rt.reset(seed=seed)
        rt.step(np.array([1.0, 0.7]))
        demo = rt.last_query.demo[0]
        assert len(demo) == 2  # only two demos were visible
        seen |= set(demo.tolist())
    assert len(seen) > 3  # different subsets with different seeds


def test_horizon_follows_the_chosen_demos_without_searching():
    """K = 3: the chunk keeps the demos and weights of its query (frozen), and each
    of them advances one sample per step, clipped at its demo's end."""
    demos = y_demos() + [d + [0.1, 0.0] for d in y_demos()]  # four demos
    p = GPIPolicy(k=3, beta=2.0).fit(demos)
    H = 5
    rt = GPIRuntime(p, RuntimeOptions(horizon=H))
    rt.reset(seed=0)
    x = p.demos_.episode(1)[0][3] + [0.05, 0.0]
    assert np.allclose(rt.step(x), p.act(x))
    q = rt.last_query
    assert q.demo.shape[1] == 3 and len(set(q.demo[0])) == 3
    flat0 = q.index[0] + p.demos_.starts[q.demo[0]]
    ends = p.demos_.ends[q.demo[0]] - 1.0
    y = x + [0.02, -0.01]  # the state moves: weights stay those of the query
    for h in range(1, H):
        u = rt.step(y)
        assert rt.last_query is q  # no new search
        _, prog, attr = p.flows(y[None], np.minimum(flat0 + h, ends)[None])
        want = np.sum(q.weight[0][:, None] * (prog + attr)[0], axis=0)
        assert np.allclose(u, want)
        assert not np.allclose(u, p.act(y))  # not a fresh query either
    rt.step(y)
    assert rt.last_query is not q  # step H searches again


def test_a_plan_rate_plays_the_followed_demos_faster():
    """`plan_rate` r: along a plan, κ advances r demo samples per step (fractional:
    between samples), clipped at each demo's end; r = 1 is the plain horizon."""
    demos = y_demos() + [d + [0.1, 0.0] for d in y_demos()]
    p = GPIPolicy(k=3, beta=2.0).fit(demos)
    H, rate = 6, 1.5
    rt = GPIRuntime(p, RuntimeOptions(horizon=H, plan_rate=rate))
    plain = GPIRuntime(p, RuntimeOptions(horizon=H))
    x = p.demos_.episode(1)[0][3] + [0.05, 0.0]
    for r in (rt, plain):
        r.reset(seed=0)
        r.step(x)
    q = rt.last_query
    flat0 = q.index[0] + p.demos_.starts[q.demo[0]]
    ends = p.demos_.ends[q.demo[0]] - 1.0
    y = x + [0.02, -0.01]
    for h in range(1, H):
        u, u_plain = rt.step(y), plain.step(y)
        _, prog, attr = p.flows(y[None], np.minimum(flat0 + rate * h, ends)[None])
        assert np.allclose(u, np.sum(q.weight[0][:, None] * (prog + attr)[0], axis=0))
        _, prog, attr = p.flows(y[None], np.minimum(flat0 + h, ends)[None])
        assert np.allclose(u_plain, np.sum(q.weight[0][:, None] * (prog + attr)[0], axis=0))
    for bad in (0.0, -1.0, float("nan"), True):
        with pytest.raises(ValueError, match="plan_rate"):
            RuntimeOptions(horizon=H, plan_rate=bad)
    with pytest.raises(ValueError, match="plan_rate.*ours"):
        RuntimeOptions(horizon=H, plan_rate=2.0, horizon_mode="authors")


def test_the_plan_rate_flag_needs_a_horizon(tmp_path, capsys):
    from gpi.cli import main

    args = ["eval", "adroit", "--task", "door", "--plan-rate", "2", "--seeds", "1000000:1000001",
            "--out", str(tmp_path / "x.json")]  # fmt: skip
    assert main(args) == 2
    assert "--plan-rate: acts only with --horizon > 1" in capsys.readouterr().err


def test_noise_is_annealed_geometrically():
    o = RuntimeOptions(noise_start=0.1, noise_end=0.001, noise_steps=100)
    assert o.sigma(0) == pytest.approx(0.1)
    assert o.sigma(50) == pytest.approx(0.01)
    assert o.sigma(100) == pytest.approx(0.001) and o.sigma(500) == pytest.approx(0.001)
    assert RuntimeOptions().sigma(3) == 0.0


def test_noise_perturbs_only_the_actuated_query():
    p = GPIPolicy(k=1, actuated=[0, 1]).fit([np.c_[arc_demo(40), np.linspace(0, 1, 40)]])
    rt = GPIRuntime(p, RuntimeOptions(noise_start=0.5, noise_end=0.5, noise_steps=1))
    rt.reset(seed=0)
    x = np.array([1.0, 0.5, 0.3])
    u = rt.step(x)
    assert not np.allclose(u, p.act(x))
    noisy = rt.last_input[0]
    assert noisy[2] == x[2] and np.all(noisy[:2] != x[:2])
    assert np.allclose(u, p.act(noisy))


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"horizon": 0}, "horizon"),
        ({"smoothing": 0.0}, "smoothing"),
        ({"noise_start": -1.0}, "noise_start"),
        ({"noise_start": 0.1, "noise_end": 0.0}, "noise_end"),
        ({"subsample": 1.5}, "subsample"),
        ({"subsample": 0}, "subsample"),
        ({"suppress_steps": -1}, "suppress_steps"),
    ],
)
def test_bad_options_raise(kwargs, message):
    with pytest.raises(ValueError, match=message):
        RuntimeOptions(**kwargs)


def test_runtime_checks_inputs(policy):
    rt = GPIRuntime(policy, n_envs=2)
    with pytest.raises(ValueError, match="obs: 1 observations for 2 environments"):
        rt.step(np.zeros((1, 2)))
    with pytest.raises(ValueError, match="obs: contains NaN"):
        rt.step(np.full((2, 2), np.nan))
    with pytest.raises(ValueError, match="not fitted"):
        GPIRuntime(GPIPolicy())


def test_default_runtime_is_the_policy_on_quaternion_states():
    """The defaults do nothing beyond the policy: with a quaternion term, the runtime
    passes the states on as given and the query normalises them once (normalising
    twice moves the last bits of near-unit float32 quaternions, and with them the
    actions)."""
    from gpi.metrics import Euclidean, Quaternion, StateMetric, Term

    rng = np.random.default_rng(3)
    metric = StateMetric(
        [
            Term("p", (0, 1, 2), Euclidean()),
            Term("q", (3, 4, 5, 6), Quaternion(), weight=0.3, role="env"),
        ],
        7,
    )
    demos = []
    for _ in range(4):
        x = np.zeros((30, 7))
        x[:, :3] = np.cumsum(rng.normal(0, 0.01, (30, 3)), 0)
        q = rng.normal(0, 1, 4) + np.cumsum(rng.normal(0, 0.05, (30, 4)), 0)
        x[:, 3:] = q / np.linalg.norm(q, axis=1, keepdims=True)
        demos.append(x)
    policy = GPIPolicy(k=3, metric=metric, actuated=[0, 1, 2], backend="numpy")
    policy.fit(demos, [rng.normal(0, 0.01, (30, 3)) for _ in demos])
    # robosuite-like observations: unit quaternions stored in float32
    X = np.concatenate(demos)[::3] + rng.normal(0, 0.005, (40, 7))
    X[:, 3:] /= np.linalg.norm(X[:, 3:], axis=1, keepdims=True)
    X = X.astype(np.float32).astype(np.float64)
    runtime = GPIRuntime(policy, n_envs=len(X))
    np.testing.assert_array_equal(runtime.step(X), policy.query(X).action)


def test_a_k_beyond_the_demos_composes_them_all_and_is_said_once(recwarn):
    """Before: k=100000 sized every exclusion list by k (22.7 s per act)."""
    with pytest.warns(UserWarning, match="more than the 6 demos"):
        big = GPIPolicy(k=100000).fit(demos())
    assert big.k == 100000 and big.k_ == 6  # the parameter kept, the fitted value used
    all6 = GPIPolicy(k=6).fit(demos())
    opts = RuntimeOptions(suppress_steps=3)
    X0 = np.array([[1.0, 0.7]])
    np.testing.assert_array_equal(run(GPIRuntime(big, opts), X0), run(GPIRuntime(all6, opts), X0))


def test_suppression_memory_grows_with_the_steps_taken_not_the_option(policy):
    """Before: suppress_steps=10**10 asked for 224 GiB before the first step."""
    X0 = np.array([[1.0, 0.7]])
    huge = run(GPIRuntime(policy, RuntimeOptions(suppress_steps=10**10)), X0, steps=12)
    # within 12 steps, remembering 10**10 queries is remembering all of them
    np.testing.assert_array_equal(
        huge, run(GPIRuntime(policy, RuntimeOptions(suppress_steps=20)), X0, steps=12)
    )


@pytest.mark.parametrize("M", [0, 2, 12])  # 12: the memory grows past its first size
def test_the_short_way_of_a_step_gives_the_general_ways_answers(policy, M):
    """Every env searching every step, under suppression at most, takes `_query`'s short
    way; a recording runtime takes the general one. Both give the same actions, κ and
    weights at every step, the same memory of suppressed states and the same counts."""
    opts = RuntimeOptions(suppress_steps=M)
    short, general = GPIRuntime(policy, opts, n_envs=2), GPIRuntime(policy, opts, n_envs=2,
                                                                    record=True)  # fmt: skip
    assert short._lean and general.record
    for rt in (short, general):
        rt.reset(seed=0)
    X = np.array([[0.2, 0.5], [1.5, 1.2]])
    for _ in range(30):
        u = short.step(X)
        np.testing.assert_array_equal(u, general.step(X))
        np.testing.assert_array_equal(short.step_flat, general.step_flat)
        np.testing.assert_array_equal(short.step_weight, general.step_weight)
        X = X + u
    np.testing.assert_array_equal(short._memory, general._memory)
    np.testing.assert_array_equal(short._remembered, general._remembered)
    assert [short.episode_counts(b) for b in range(2)] == [
        general.episode_counts(b) for b in range(2)]
