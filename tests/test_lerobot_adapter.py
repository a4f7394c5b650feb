"""GPI on LeRobot's PushT batches, without LeRobot: the batches are made from
gym-pusht's own observations in the shapes and dtypes LeRobot's env wrapper
documents (`preprocess_observation`: agent_pos → observation.state float32 (B, 2),
environment_state → observation.environment_state float32 (B, 16), pixels →
observation.image float32 (B, 3, H, W) in [0, 1]). The plugin itself runs in
LeRobot's environment (`make lerobot-check`)."""

from __future__ import annotations

import numpy as np
import pytest

gym = pytest.importorskip("gymnasium")
pytest.importorskip("gym_pusht")

from gpi.tasks.pusht.lerobot import PushTFromLeRobot, block_pose_from_keypoints  # noqa: E402


def _batch(obs_type: str, seeds) -> tuple[dict, np.ndarray]:
    env = gym.make("gym_pusht/PushT-v0", obs_type=obs_type)
    rows, states = [], []
    for s in seeds:
        o, _ = env.reset(seed=s)
        u = env.unwrapped
        rows.append(o)
        states.append(np.r_[u.agent.position, u.block.position, u.block.angle])
    env.close()
    batch = {"observation.state": np.stack([o["agent_pos"] for o in rows]).astype(np.float32)}
    if obs_type == "environment_state_agent_pos":
        env_state = np.stack([o["environment_state"] for o in rows]).astype(np.float32)
        batch["observation.environment_state"] = env_state
    else:
        img = np.stack([o["pixels"] for o in rows]).astype(np.float32) / 255.0
        batch["observation.image"] = img.transpose(0, 3, 1, 2)
    return batch, np.asarray(states)


def _wrap(a):
    return (a + np.pi) % (2 * np.pi) - np.pi


def test_keypoints_give_the_block_pose_exactly():
    batch, states = _batch("environment_state_agent_pos", range(25))
    pose = block_pose_from_keypoints(batch["observation.environment_state"])
    np.testing.assert_allclose(pose[:, :2], states[:, 2:4], atol=2e-3)  # float32 keypoints
    np.testing.assert_allclose(_wrap(pose[:, 2] - states[:, 4]), 0.0, atol=2e-5)
    # in float64 the fit is exact
    env = gym.make("gym_pusht/PushT-v0", obs_type="environment_state_agent_pos")
    o, _ = env.reset(seed=7)
    b = env.unwrapped.block
    np.testing.assert_allclose(block_pose_from_keypoints(o["environment_state"])[:2],
                               np.asarray(b.position), atol=1e-9)  # fmt: skip
    env.close()


@pytest.mark.parametrize("obs_type", ["environment_state_agent_pos", "pixels_agent_pos"])
def test_the_state_policy_acts_on_lerobot_batches(obs_type):
    batch, states = _batch(obs_type, range(4))
    adapter = PushTFromLeRobot()
    x = adapter.state(batch)
    np.testing.assert_allclose(x[:, :2], states[:, :2], atol=1e-3)
    tol = 2e-3 if obs_type.startswith("environment") else 8.0  # px: the segment encoder
    np.testing.assert_allclose(x[:, 2:4], states[:, 2:4], atol=tol)
    a = adapter.act(batch)
    assert a.shape == (4, 2) and np.all(np.isfinite(a))
    # the same targets as the state policy on the env's own state (keypoints: exact pose)
    if obs_type.startswith("environment"):
        from gpi.tasks.pusht.controller import PushTController

        ref = PushTController(adapter.policy, adapter.config, n_envs=4)
        ref.reset()
        np.testing.assert_allclose(a, ref.act(states), atol=0.05)


def test_a_batch_without_the_block_is_refused():
    with pytest.raises(ValueError, match="environment_state or observation.image"):
        PushTFromLeRobot().state({"observation.state": np.zeros((1, 2), np.float32)})


def test_lerobot_protocol_plays_gym_pushts_own_reset():
    """Protocol "lerobot": seeds 1000..1049 and env.reset(seed=s), as lerobot-eval
    seeds gym-pusht (the "dp" rule passes Diffusion Policy's state instead)."""
    from gpi.tasks.pusht import PUSHT_PRESETS
    from gpi.tasks.pusht.protocols import PUSHT_PROTOCOLS as PROTOCOLS
    from gpi.tasks.pusht.runner import PushTEpisodeRunner

    p = PROTOCOLS["lerobot"]
    assert p.seeds == (1000, 1050) and p.reset == "env" and PROTOCOLS["dp"].reset == "dp"
    spec = {"config": PUSHT_PRESETS["tuned"].to_dict(), "reset": "env", "record": ["states"]}
    out = PushTEpisodeRunner(spec).run_batch([(1000, 0, None), (1001, 0, None)], max_steps=1)
    env = gym.make("gym_pusht/PushT-v0", obs_type="state")
    for episode, seed in zip(out["episodes"], (1000, 1001)):
        o, _ = env.reset(seed=seed)
        got = episode["_states"][0]
        np.testing.assert_allclose(got[:4], o[:4], atol=1e-9)
        assert _wrap(got[4] - o[4]) == pytest.approx(0.0, abs=1e-9)
    env.close()
    with pytest.raises(ValueError, match="reset"):
        PushTEpisodeRunner({**spec, "reset": "lerobot"})


def test_side_by_side_counts_the_same_outcomes(tmp_path):
    import json

    from gpi.bench.lerobot_check import compare, main
    from gpi.eval.report import lerobot_section

    info = {"per_task": [{"metrics": {"successes": [True, False, True],
                                      "max_rewards": [1.0, 0.9, 1.0]}}]}  # fmt: skip
    gpi_result = {"per_episode": [{"seed": 1000 + i, "success": s, "max_reward": r}
                                  for i, (s, r) in enumerate([(True, 1.0), (True, 1.0),
                                                              (True, 1.0)])]}  # fmt: skip
    r = compare(info, gpi_result)
    assert r["episodes"] == 3 and r["same_success"] == 2 and r["seeds"] == [1000, 1003]
    assert r["max_abs_reward_diff"] == pytest.approx(0.1)
    (tmp_path / "i.json").write_text(json.dumps(info))
    (tmp_path / "g.json").write_text(json.dumps(gpi_result))
    out = tmp_path / "check.json"
    assert main(["--pair", "state", str(tmp_path / "i.json"), str(tmp_path / "g.json"),
                 "--json", str(out)]) == 0  # fmt: skip
    assert "| state | 3 | 66.7 |" in lerobot_section(out)
