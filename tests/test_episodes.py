"""The one episode loop (gpi.eval.episodes): policy seeds reach the controller, results
do not depend on how many envs step together, and what it times and records."""

from __future__ import annotations

import numpy as np
import pytest

from gpi.control import Controller, ControllerBase
from gpi.eval import harness
from gpi.eval.episodes import EpisodeStats, episode_stream_seed, run_episodes
from gpi.eval.stats import wilson_ci


class CoinEnv:
    """B envs on a line: x starts at 0, each step adds the action; success at x ≥ a
    target drawn from the seed. Seeds divisible by 7 start at the target already."""

    video_prefix = "coin_"
    fps = 5

    def __init__(self, n_envs: int = 1):
        self.n_envs = n_envs
        self.x, self.target = np.zeros(n_envs), np.ones(n_envs)

    def reset(self, i: int, seed: int) -> bool:
        self.target[i] = np.random.default_rng(seed).uniform(0.6, 0.9)
        self.x[i] = self.target[i] if seed % 7 == 0 else 0.0
        return seed % 7 == 0

    def observations(self) -> np.ndarray:
        return self.x[:, None].copy()

    def step(self, actions, active):
        self.x = self.x + np.asarray(actions)[:, 0]
        success = self.x >= self.target
        return np.minimum(self.x / self.target, 1.0), success, success

    def frame(self, i, controller, action):
        return np.full((8, 8, 3), int(255 * min(self.x[i], 1.0)), np.uint8)

    def record(self, i: int, stats: EpisodeStats, recorded: bool) -> dict:
        return {"max_reward": stats.max_reward, "success": stats.success, "steps": stats.steps,
                "first": stats.first_success_step, "x": float(self.x[i])}  # fmt: skip


class RandomStep(ControllerBase):
    """A stochastic controller: each env steps by a uniform draw of its own stream."""

    def __init__(self, n_envs: int = 1):
        super().__init__(n_envs)
        self.rngs = [np.random.default_rng(0) for _ in range(n_envs)]
        self.began: list[int] = []

    def reset(self, seed=None, env_ids=None) -> None:
        for s, i in zip(seed, env_ids):
            self.rngs[i] = np.random.default_rng(s)

    def begin(self, env_id: int, obs) -> None:
        self.began.append(env_id)

    def act(self, obs) -> np.ndarray:
        return np.array([[r.uniform(0.0, 0.1)] for r in self.rngs])


class CoinRunner:
    """The harness's runner of the coin task (registered by the tests only)."""

    def __init__(self, spec: dict):
        self.env = CoinEnv(spec.get("envs", 1))
        self.controller = RandomStep(self.env.n_envs)

    def describe(self) -> dict:
        return {"task": "coin", "policy": {"name": "random-step"}, "n_demo_states": None,
                "policy_bytes": 0, "max_steps": 40}  # fmt: skip

    def run_batch(self, jobs: list, max_steps: int) -> dict:
        return run_episodes(self.env, self.controller, jobs, max_steps)


@pytest.fixture
def coin(monkeypatch):
    monkeypatch.setitem(harness.RUNNERS, "coin", f"{__name__}:CoinRunner")


def test_two_policy_seeds_give_two_episodes_and_the_interval_counts_both(coin):
    r = harness.evaluate("coin", {}, (1, 41), policy_seeds=2, max_steps=12, progress=False)
    assert r["n_episodes"] == 80 and r["policy_seeds"] == 2
    by = {(e["seed"], e["policy_seed"]): e for e in r["per_episode"]}
    played = [s for s in range(1, 41) if s % 7]
    # the policy seed reaches the controller's stream: every played pair differs
    assert all(by[s, 0]["x"] != by[s, 1]["x"] for s in played)
    wins = sum(e["success"] for e in r["per_episode"])
    assert 0 < wins < 80
    assert r["pc_success_ci95"] == pytest.approx([100 * v for v in wilson_ci(wins, 80)])


def test_results_do_not_depend_on_how_many_envs_step_together(coin):
    one = harness.evaluate("coin", {}, (1, 30), policy_seeds=2, max_steps=12, progress=False)
    four = harness.evaluate("coin", {}, (1, 30), policy_seeds=2, max_steps=12, envs=4,
                            progress=False)  # fmt: skip
    assert one["per_episode"] == four["per_episode"]


def test_stream_seed_and_an_episode_that_ends_at_reset():
    env, ctl = CoinEnv(), RandomStep()
    out = run_episodes(env, ctl, [(7, 0, None), (8, 3, None)], max_steps=50)
    done, played = out["episodes"]
    # successful at reset: 0 steps, no act; begin still sees its first observation
    assert done == {
        "max_reward": None,
        "success": True,
        "steps": 0,
        "first": 0,
        "x": float(np.random.default_rng(7).uniform(0.6, 0.9)),
    }
    assert ctl.began == [0, 0]
    # the episode's stream is episode_stream_seed(policy seed, env seed)
    rng, x, steps = np.random.default_rng(episode_stream_seed(3, 8)), 0.0, 0
    target = np.random.default_rng(8).uniform(0.6, 0.9)
    while x < target and steps < 50:
        x, steps = x + rng.uniform(0.0, 0.1), steps + 1
    assert played["steps"] == steps and played["success"] == (x >= target)
    assert played["first"] == (steps if x >= target else None)


def test_the_first_call_is_the_warm_up_and_videos_are_named_by_outcome(tmp_path):
    env, ctl = CoinEnv(), RandomStep()
    jobs = [(1, 0, str(tmp_path / "seed1_policy0.mp4")), (2, 0, None)]
    out = run_episodes(env, ctl, jobs, max_steps=3)
    calls = sum(e["steps"] for e in out["episodes"])
    assert len(out["step_us"]) == calls - 1 == len(out["call_us"])
    video = out["episodes"][0]["_video"]
    tag = "success" if out["episodes"][0]["success"] else "fail"
    assert video == str(tmp_path / f"coin_seed1_policy0_{tag}.mp4")
    assert (tmp_path / video).stat().st_size > 0
    assert "_video" not in out["episodes"][1]


def test_a_controller_missing_a_declared_member_is_not_a_controller():
    class Bare:
        def reset(self, seed=None, env_ids=None):
            pass

        def act(self, obs):
            return obs

    assert not isinstance(Bare(), Controller)
    assert isinstance(RandomStep(), Controller)
