"""The variants the paper's authors' released code runs, beside ours, each an option:
inverse-distance weighting, the authors' horizon, noise on every state coordinate,
demo states subsampled once per episode, PushT's relative-action frame; and the
`paper` preset, every field as its docstring states it."""

import math

import numpy as np
import pytest

from conftest import arc_demo
from gpi import GPIPolicy, GPIRuntime, RuntimeOptions
from gpi.control import GPIController
from gpi.flows import INVERSE_DISTANCE_EPS
from gpi.tasks.pusht import PUSHT_PRESETS, PushTAdapter, PushTConfig, rotate
from gpi.tasks.pusht.controller import PushTController


def demos(n=5):
    return [arc_demo(40) + [0.0, 0.3 * i] for i in range(n)]


# -- weighting ---------------------------------------------------------------------------
@pytest.mark.parametrize("backend", ["numpy", "brute", "blocks"])
def test_inverse_distance_weights_are_proportional_to_one_over_the_distance(backend):
    pytest.importorskip("numba") if backend != "numpy" else None
    p = GPIPolicy(k=3, weighting="inverse-distance", backend=backend).fit(demos())
    x = np.array([1.0, 0.4])
    e = p.explain(x)
    du = e["distance"] / p.distance_unit_
    w = 1.0 / (du + INVERSE_DISTANCE_EPS)
    assert np.allclose(e["weight"], w / w.sum())
    # β plays no part in it
    assert np.array_equal(p.act(x), p.set_params(beta=50.0).act(x))
    # the act-only path composes the same way
    X = np.random.default_rng(0).uniform(0, 2, (20, 2))
    ref = GPIPolicy(k=3, weighting="inverse-distance", backend="numpy").fit(demos())
    assert np.allclose(p.act_batch(X), ref.act_batch(X), atol=1e-12)


def test_weighting_is_kept_by_save_and_load_and_checked(tmp_path):
    p = GPIPolicy(k=3, weighting="inverse-distance").fit(demos())
    p.save(tmp_path / "p.npz")
    q = GPIPolicy.load(tmp_path / "p.npz")
    assert q.weighting == "inverse-distance"
    x = np.array([1.0, 0.4])
    assert np.array_equal(p.act(x), q.act(x))
    assert GPIPolicy(k=3).fit(demos()).weighting == "softmax"  # the paper's text
    with pytest.raises(ValueError, match="weighting: expected one of"):
        GPIPolicy(weighting="gaussian").fit(demos())


# -- the authors' horizon ------------------------------------------------------------------
def test_authors_horizon_follows_the_nearest_states_demo_and_never_returns_to_it():
    p = GPIPolicy(k=3, projection="sample").fit(demos())
    H = 4
    rt = GPIRuntime(p, RuntimeOptions(horizon=H, horizon_mode="authors"))
    rt.reset(seed=0)
    x = np.array([0.2, 0.1])
    used = []
    for t in range(12):
        nearest_before = None
        if t % H == 0:  # the query takes the single nearest state the episode has not used
            allowed = np.ones(p.demos_.n_states, bool)
            allowed[used] = False
            d = p.metric_.distance(x[None], p.demos_.states.astype(float))
            nearest_before = int(np.argmin(np.where(allowed, d, np.inf)))
        u = rt.step(x)
        flat = int(rt.step_flat[0, 0])
        assert rt.step_weight[0, 0] == 1.0 and np.all(rt.step_weight[0, 1:] == 0)
        if nearest_before is not None:
            assert flat == nearest_before
        else:  # one state further along the same demo
            assert flat == used[-1] + 1
        assert flat not in used
        # the action is that one state's flows alone
        _, prog, attr = p.flows(x[None], np.array([[float(flat)]]))
        assert np.allclose(u, (prog + attr)[0, 0])
        used.append(flat)
        x = x + u


def test_ours_is_the_default_horizon_and_an_unknown_mode_is_named():
    assert RuntimeOptions().horizon_mode == "ours"
    with pytest.raises(ValueError, match="horizon_mode: expected one of"):
        RuntimeOptions(horizon_mode="theirs")


# -- noise on every coordinate -------------------------------------------------------------
def test_noise_on_the_state_moves_every_coordinate_in_its_own_units():
    # a 3-D state, the action drives the first two: "actuated" leaves the third alone
    rng = np.random.default_rng(0)
    d3 = [np.c_[arc_demo(30), np.full(30, 0.1 * i)] for i in range(4)]
    p = GPIPolicy(k=2, actuated=[0, 1]).fit(d3, [np.diff(s[:, :2], axis=0, append=s[-1:, :2])
                                                 for s in d3])  # fmt: skip
    x = np.array([0.5, 0.2, 0.15])
    ours = GPIRuntime(p, RuntimeOptions(noise_start=0.1, noise_end=0.1))
    ours.reset(seed=1)
    ours.step(x)
    assert ours.last_input[0, 2] == x[2] and not np.allclose(ours.last_input[0, :2], x[:2])
    scale = [1.0, 1.0, 100.0]
    theirs = GPIRuntime(
        p, RuntimeOptions(noise_start=0.1, noise_end=0.1, noise_on="state", noise_scale=scale)
    )
    offsets = []
    for s in range(200):
        theirs.reset(seed=s)
        theirs.step(x)
        offsets.append(theirs.last_input[0] - x)
    sd = np.std(offsets, axis=0)
    assert np.allclose(sd, 0.1 * np.array(scale), rtol=0.2)
    del rng


# -- demo states subsampled once per episode -------------------------------------------
def test_states_per_episode_subsampling_draws_one_mask_per_episode():
    p = GPIPolicy(k=2, projection="sample").fit(demos(8))
    rt = GPIRuntime(p, RuntimeOptions(subsample=0.3, subsample_mode="states-per-episode"))
    rt.reset(seed=3)
    mask = rt._state_mask[0].copy()
    assert mask.sum() == round(0.3 * p.demos_.n_states)
    x = np.array([0.3, 0.5])
    for _ in range(10):
        x = x + rt.step(x)
        flats = rt.last_query.index[0] + p.demos_.starts[rt.last_query.demo[0]]
        assert mask[np.rint(flats).astype(int)].all()  # only the episode's states
        assert np.array_equal(rt._state_mask[0], mask)  # drawn once
    rt.reset(seed=4)
    assert not np.array_equal(rt._state_mask[0], mask)  # a new episode, a new draw
    with pytest.raises(ValueError, match="subsample_count"):
        RuntimeOptions(subsample_count=3, subsample_mode="states-per-episode")


# -- PushT's relative-action frame ---------------------------------------------------------
def _pusht_demo(n=40, theta=0.3):
    t = np.linspace(0, 1, n)
    agent = np.c_[100 + 200 * t, 150 + 50 * t]
    block = np.tile([300.0, 300.0], (n, 1))
    states = np.c_[agent, block, np.full(n, theta)]
    targets = agent + np.array([5.0, 1.0])
    return states, targets


def test_relative_action_measures_in_the_world_and_turns_the_progression_by_the_block():
    states, targets = _pusht_demo()
    cfg = PushTConfig(frame="relative-action").replace(k=1, lambda1=1.0, lambda2=0.5)
    world = PushTConfig(frame="world").replace(k=1, lambda1=1.0, lambda2=0.5)
    from gpi.tasks.pusht.config import build_pusht_policy

    pol = build_pusht_policy(cfg, [states], [targets])
    ref = build_pusht_policy(world, [states], [targets])
    q = states[10].copy()
    q[4] += 0.4  # the block turned by 0.4 rad since the demo
    assert np.allclose(pol.explain(q)["distance"], ref.explain(q)["distance"])  # world distance
    ctl = PushTController(pol, cfg)
    ctl.reset(seed=0)
    target = ctl.act(q)
    j = int(round(ctl.explain_last(0)["index"][0]))
    demo_world = targets[j] - states[j, :2]
    pull = states[j, :2] - q[:2]
    expected = q[:2] + rotate(0.4, demo_world) + 0.5 * pull  # R(θ − θ_demo) u + λ2 pull
    assert np.allclose(target, np.clip(expected, 0, 512))
    assert PushTAdapter("relative-action").needs_query
    with pytest.raises(ValueError, match="smoothing"):
        PushTConfig(frame="relative-action").replace(smoothing=0.5)


def test_relative_action_frame_is_the_one_frame_option():
    from gpi.frames import FRAMES

    assert "relative-action" in FRAMES
    assert PushTConfig(frame="relative-action").frame == "relative-action"


def test_the_episode_seed_arrives_at_the_controllers_runtime():
    """The loop's seed for an env (one int per reset env) is the stream the runtime of
    that env draws from: two controllers reset with it draw the same noise, another
    seed other noise (before, the test only checked the class's type)."""
    from gpi.eval.episodes import episode_stream_seed
    from gpi.tasks.pusht.config import build_pusht_policy

    rng = np.random.default_rng(0)
    states = [np.c_[rng.uniform(100, 400, (30, 4)), rng.uniform(0, 6, (30, 1))] for _ in range(3)]
    targets = [s[:, :2] + rng.normal(0, 5, (30, 2)) for s in states]
    cfg = PUSHT_PRESETS["paper"]  # query noise: the seed matters
    pol = build_pusht_policy(cfg, states, targets)
    x = np.r_[200.0, 200.0, 250.0, 250.0, 1.0]
    runs = []
    for seed in (episode_stream_seed(0, 7), episode_stream_seed(0, 7), episode_stream_seed(1, 7)):
        ctl = PushTController(pol, cfg, n_envs=2)
        ctl.reset(seed=[seed], env_ids=[1])
        fresh = np.random.default_rng(seed)
        assert ctl.runtime._rng[1].bit_generator.state == fresh.bit_generator.state
        runs.append(np.stack([ctl.act(np.stack([x, x]))[1] for _ in range(5)]))
    assert isinstance(ctl, GPIController)
    np.testing.assert_array_equal(runs[0], runs[1])
    assert not np.array_equal(runs[0], runs[2])


# -- the paper preset ------------------------------------------------------------------------
def test_paper_preset_is_the_papers_settings():
    c = PUSHT_PRESETS["paper"]
    f = c.flat()
    assert c.frame == "object"  # relative: the agent in the block frame, the distance too
    assert (c.w_agent, c.w_block, c.w_angle) == (1.0, 1.0, 1.0)
    assert f["k"] == 3 and f["beta"] == 1.0 and f["weighting"] == "softmax"
    assert f["lambda1"] == f["lambda2"] == 1.0 and f["projection"] == "sample"
    assert f["horizon"] == 1 and f["smoothing"] == 1.0
    rt = c.gpi.runtime
    assert rt.noise_start == 0.1 and rt.noise_end == 0.001 and rt.noise_scale == 256.0
    assert rt.noise_on == "actuated"
    # decayed ×0.995 per step
    assert math.isclose(rt.sigma(1) / rt.sigma(0), 0.995, rel_tol=1e-4)
    assert math.isclose(rt.sigma(300), 0.1 * 0.995**300, rel_tol=2e-3)
    assert rt.suppress_steps >= 300  # every pair used stays out for the whole episode
    assert "latent" in PUSHT_PRESETS and PUSHT_PRESETS["latent"].w_latent == 0.1
