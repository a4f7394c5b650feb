"""Demonstrations a policy generates for itself: reserved seeds, successful episodes
only, trimmed at success, the replay-buffer layout with provenance; and joining them
to the human demos without a refit."""

import json

import numpy as np
import pytest

from gpi.cli import main
from gpi.data import load_demos
from gpi.data.pusht import load_pusht_lowdim
from gpi.data.replay import (
    ReplayBufferError,
    read_replay_buffer,
    replay_buffer_attrs,
    write_replay_buffer,
)
from gpi.tasks.pusht import PUSHT_PRESETS, build_pusht_policy, load_policy_file
from gpi.tasks.pusht.env import dp_initial_state, make_env, pusht_coverage, render_states
from gpi.tasks.pusht.generate import NEAR_GOAL_REWARD, near_goal_cut
from gpi.tasks.pusht.runner import PushTEpisodeRunner

FIRST = 10_000_000


@pytest.fixture(scope="module")
def generated(tmp_path_factory):
    out = tmp_path_factory.mktemp("gen") / "gen.zarr"
    args = ["data", "generate", "pusht", "--seeds", f"{FIRST}:{FIRST + 3}", "--images",
            "--preset", "tuned", "--out", str(out), "--quiet", "--workers", "1"]  # fmt: skip
    assert main(args) == 0
    return out


def test_generated_file_is_a_replay_buffer_with_its_provenance(generated):
    buf = read_replay_buffer(generated, keys=("state", "action", "img"))
    assert buf.data["state"].dtype == np.float32 and buf.data["state"].shape[1] == 5
    assert buf.data["img"].shape[1:] == (96, 96, 3) and buf.data["img"].dtype == np.float32
    info = replay_buffer_attrs(generated)["gpi"]
    assert info["seeds"] == [FIRST, FIRST + 3] and info["episodes_run"] == 3
    assert info["episodes_kept"] == buf.n_episodes == len(info["episode_seeds"])
    assert info["policy"]["name"] == "gpi" and info["policy"]["config"]
    assert info["preset"] == "tuned" and info["keep_success"] is True
    assert info["code"]["gpi"] and "gym_pusht" in info["versions"]
    demos = load_demos(generated)  # the one data entry reads it
    assert demos.format == "dp-zarr" and demos.info["gpi"]["episodes_kept"] == buf.n_episodes


def test_each_kept_episode_replays_to_success_at_its_last_step(generated):
    buf = read_replay_buffer(generated, keys=("state", "action", "img"))
    info = replay_buffer_attrs(generated)["gpi"]
    states = buf.episodes("state")
    actions = buf.episodes("action")
    images = buf.episodes("img")
    env = make_env("state")
    for seed, s, a, img in zip(info["episode_seeds"], states, actions, images):
        obs, _ = env.reset(seed=seed, options={"reset_to_state": dp_initial_state(seed)})
        np.testing.assert_allclose(obs, s[0], atol=1e-3)
        done_at = None
        for t, act in enumerate(a):
            obs, _, terminated, _, info_t = env.step(act.astype(np.float64))
            if t + 1 < len(a):
                assert not info_t["is_success"]
                np.testing.assert_allclose(obs[:4], s[t + 1][:4], atol=0.05)
            if terminated:
                done_at = t
                break
        assert done_at == len(a) - 1  # trimmed at the first step with coverage > 0.95
        # the images are the env's 96x96 render of each stored state
        diff = np.abs(render_states(s[:20].astype(np.float64)) - img[:20]).mean()
        assert diff < 2.0
    env.close()


def test_generation_refuses_evaluation_seeds(tmp_path, capsys):
    for seeds in ("100000:100003", f"{FIRST - 1}:{FIRST + 2}"):
        assert main(["data", "generate", "pusht", "--seeds", seeds,
                     "--out", str(tmp_path / "x.zarr")]) == 2  # fmt: skip
        assert "reserved seeds 10000000" in capsys.readouterr().err
    assert not (tmp_path / "x.zarr").exists()


def test_extra_demos_are_added_without_refitting_the_human_ones(generated, tmp_path):
    cfg = PUSHT_PRESETS["tuned"]
    states, targets = load_pusht_lowdim()
    more_s, more_t = load_pusht_lowdim(generated)
    runner = PushTEpisodeRunner({"config": cfg.to_dict(), "extra_demos": [str(generated)]})
    assert runner.policy.demos_.n_episodes == 206 + len(more_s)
    human = build_pusht_policy(cfg, states, targets)
    # added, not refitted: the distance unit is the human demos' own
    assert runner.policy.distance_unit_ == human.distance_unit_
    d = runner.describe()["policy"]
    assert d["n_extra_demos"] == len(more_s) and d["extra_demos"] == [str(generated)]
    one = PushTEpisodeRunner(
        {"config": cfg.to_dict(), "extra_demos": [str(generated)], "extra_episodes": 1}
    )
    assert one.policy.demos_.n_episodes == 207
    with pytest.raises(ValueError, match="extra_episodes"):
        PushTEpisodeRunner({"config": cfg.to_dict(), "extra_episodes": 1})
    subset = PushTEpisodeRunner({"config": cfg.to_dict(), "demo_episodes": [0, 5, 9]})
    assert subset.policy.demos_.n_episodes == 3
    with pytest.raises(ValueError, match="demo_episodes"):
        PushTEpisodeRunner({"config": cfg.to_dict(), "demo_episodes": [0, 0, 300]})
    # gpi fit takes them too
    out = tmp_path / "policy.npz"
    assert main(["fit", "pusht", "--extra-demos", str(generated), "--out", str(out)]) == 0
    policy, _ = load_policy_file(out)
    assert policy.demos_.n_episodes == 206 + len(more_s)


def test_replay_buffer_writer_is_atomic_and_checks_its_input(tmp_path):
    path = tmp_path / "buf.zarr"
    zeros = {"state": np.zeros((6, 5), np.float32), "action": np.zeros((6, 2), np.float32)}
    write_replay_buffer(path, zeros, [2, 6], attrs={"gpi": {"n": 1}})
    # an all-zero array still has every chunk (the reader refuses missing chunks)
    assert read_replay_buffer(path).n_episodes == 2
    with pytest.raises(ReplayBufferError, match="episode_ends says 6"):
        write_replay_buffer(path, {"state": np.ones((5, 5), np.float32)}, [2, 6])
    with pytest.raises(ReplayBufferError, match="increasing"):
        write_replay_buffer(path, zeros, [4, 2])
    # the earlier file is untouched, and nothing else is left beside it
    assert replay_buffer_attrs(path) == {"gpi": {"n": 1}}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["buf.zarr"]
    json.dumps(replay_buffer_attrs(path))


def test_eval_takes_extra_demos_and_generation_can_keep_failures(generated, tmp_path):
    out = tmp_path / "r.json"
    args = ["eval", "pusht", "--demos", "human", "--seeds", "100000:100002", "--max-steps",
            "30", "--workers", "1", "--extra-demos", str(generated), "--extra-episodes", "1",
            "--out", str(out), "--quiet"]  # fmt: skip
    assert main(args) == 0
    policy = json.loads(out.read_text())["policy"]
    assert policy["n_demos"] == 207 and policy["n_extra_demos"] == 1
    # --no-keep-success: every episode run is kept, whether it succeeded or not
    every = tmp_path / "all.zarr"
    gen = ["data", "generate", "pusht", "--seeds", f"{FIRST + 10}:{FIRST + 12}",
           "--no-keep-success", "--out", str(every), "--quiet", "--workers", "1"]  # fmt: skip
    assert main(gen) == 0
    info = replay_buffer_attrs(every)["gpi"]
    assert info["keep_success"] is False
    assert (
        info["episodes_kept"] == info["episodes_run"] == read_replay_buffer(every).n_episodes == 2
    )


def test_the_recorded_preset_is_the_one_the_policy_ran(tmp_path):
    """Without --preset, the policy is the human-demo default (`human`), and the file
    says so (it said `tuned`, the preset round 1 was generated with)."""
    out = tmp_path / "g.zarr"
    args = ["data", "generate", "pusht", "--seeds", f"{FIRST + 20}:{FIRST + 21}",
            "--no-keep-success", "--out", str(out), "--quiet", "--workers", "1"]  # fmt: skip
    assert main(args) == 0
    info = replay_buffer_attrs(out)["gpi"]
    assert info["preset"] == "human"
    assert info["policy"]["config"] == PUSHT_PRESETS["human"].to_dict()


def test_coverage_is_the_envs_own_at_the_states():
    goal = np.array([100.0, 100.0, 256.0, 256.0, np.pi / 4])  # the block on the goal
    far = np.array([100.0, 100.0, 120.0, 400.0, 0.0])
    c = pusht_coverage(np.stack([goal, far]))
    assert c[0] > 0.99 and c[1] == 0.0
    env = make_env("state")
    env.reset(seed=0, options={"reset_to_state": [450.0, 450.0, 250.0, 260.0, 0.7]})
    _, _, _, _, info = env.step(np.array([450.0, 450.0]))  # the agent stays off the block
    state = np.r_[450.0, 450.0, info["block_pose"]]
    assert pusht_coverage(state)[0] == pytest.approx(info["coverage"], abs=1e-9)
    env.close()


def test_an_episode_that_wanders_near_the_goal_is_cut_after_its_first_near_state():
    far = np.tile([100.0, 100.0, 120.0, 400.0, 0.0], (5, 1))
    near = np.tile([100.0, 100.0, 256.0, 256.0, np.pi / 4], (10, 1))
    episode = np.concatenate([far, near])
    assert pusht_coverage(near[:1])[0] / 0.95 >= NEAR_GOAL_REWARD
    assert near_goal_cut(episode, 3) == 6  # the 5 far states and the first near one
    assert near_goal_cut(episode, 10) is None  # 10 steps near the goal: within
    assert near_goal_cut(far, 0) is None  # never near


def test_generation_cuts_the_wandering_and_keeps_the_approach(generated, tmp_path):
    out = tmp_path / "cut.zarr"
    args = ["data", "generate", "pusht", "--seeds", f"{FIRST}:{FIRST + 3}", "--images",
            "--preset", "tuned", "--near-goal-steps", "0", "--out", str(out), "--quiet",
            "--workers", "1"]  # fmt: skip
    assert main(args) == 0
    full = read_replay_buffer(generated, keys=("state", "action", "img"))
    cut = read_replay_buffer(out, keys=("state", "action", "img"))
    info = replay_buffer_attrs(out)["gpi"]
    assert info["near_goal_steps"] == 0 and info["near_goal_reward"] == NEAR_GOAL_REWARD
    assert info["episode_seeds"] == replay_buffer_attrs(generated)["gpi"]["episode_seeds"]
    assert info["episode_seeds_cut"]  # these episodes came near the goal before success
    for seed, s, a, img, s0, a0, img0 in zip(
        info["episode_seeds"], cut.episodes("state"), cut.episodes("action"),
        cut.episodes("img"), full.episodes("state"), full.episodes("action"),
        full.episodes("img"),
    ):  # fmt: skip
        n = len(s)
        np.testing.assert_array_equal(s, s0[:n])  # a prefix: the approach is kept
        np.testing.assert_array_equal(a, a0[:n])
        np.testing.assert_array_equal(img, img0[:n])
        reward = pusht_coverage(s) / 0.95
        if seed in info["episode_seeds_cut"]:  # ends at its first state near the goal
            assert n < len(s0) and reward[-1] >= NEAR_GOAL_REWARD
            assert np.all(reward[:-1] < NEAR_GOAL_REWARD)
        else:
            assert n == len(s0)


def test_a_negative_near_goal_count_is_refused(tmp_path, capsys):
    args = ["data", "generate", "pusht", "--seeds", f"{FIRST}:{FIRST + 1}",
            "--near-goal-steps", "-1", "--out", str(tmp_path / "y.zarr"), "--quiet"]  # fmt: skip
    assert main(args) == 2
    assert "near_goal_steps" in capsys.readouterr().err
    assert not (tmp_path / "y.zarr").exists()


def test_a_generated_buffer_ships_as_the_episodes_file_the_reader_checks(generated, tmp_path):
    from gpi.data.replay import lowdim_sha256
    from gpi.tasks.pusht.generate import write_shipped_generated

    out = tmp_path / "shipped.npz"
    sha = write_shipped_generated(generated, out, "gpi data generate pusht --seeds X")
    states, actions = load_pusht_lowdim(out)
    s0, a0 = load_pusht_lowdim(generated)
    assert all(np.array_equal(x, y) for x, y in zip(states, s0))
    assert all(np.array_equal(x, y) for x, y in zip(actions, a0))
    assert sha == lowdim_sha256(np.concatenate(states), np.concatenate(actions))
    info = load_demos(out).info
    assert info["source"] == "gpi data generate pusht --seeds X"
    assert info["gpi"] == replay_buffer_attrs(generated)["gpi"] and "MIT" in info["license"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["shipped.npz"]  # no temp left
